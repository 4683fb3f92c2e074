"""Friction models: the sign functions, the extra columns, Stribeck recovery, standstill."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ident.cli import main
from ident.errors import ConfigError
from ident.estimators import GASettings
from ident.model.design import extended_parameters
from ident.model.friction import (
    HOLD_WINDOW_S,
    FrictionModel,
    coulomb_sign,
    parse_friction,
    position_held,
)
from ident.model.robot import load_robot
from ident.pipeline import run
from ident.session.files import write_session
from tests.ident import simdata

FS = np.array([4.0, 4.0, 2.0, 0.8, 0.6, 0.4])  # Stribeck static level above fc (N·m)
VS = 0.08  # Stribeck velocity of the simulation (rad/s)


def test_sign_kinds_and_standstill() -> None:
    dq = np.array([[-0.5, -0.0005, 0.0, 0.0005, 0.5]]).T
    thr = FrictionModel(sign="threshold", v0=0.001)
    np.testing.assert_array_equal(thr.coulomb_sign(dq)[:, 0], [-1, 0, 0, 0, 1])
    np.testing.assert_array_equal(thr.standstill(dq)[:, 0], [False, True, True, True, False])
    th = FrictionModel(sign="tanh", v0=0.01)
    np.testing.assert_allclose(th.coulomb_sign(dq)[:, 0], np.tanh(dq[:, 0] / 0.01))
    np.testing.assert_array_equal(FrictionModel().coulomb_sign(dq)[:, 0], [-1, -1, 0, 1, 1])


def test_standstill_needs_the_position_to_hold() -> None:
    """Trailing hold: a creeping position (one count every 0.05 s) is never held; a still
    one is held from HOLD_WINDOW_S after its last change on, and only there is the
    threshold sign 0."""
    rate = 200.0
    t = np.arange(400) / rate
    q = np.where(t < 1.0, np.floor(t / 0.05) * 1e-4, 0.002)  # creep, then hold from t=1
    held = position_held(t, q)
    assert not held[t < 1.0 + HOLD_WINDOW_S - 1e-9].any()
    assert held[t >= 1.0 + HOLD_WINDOW_S - 1e-9].all()
    dq = np.full(t.size, 1e-4)  # below v0 everywhere
    s = coulomb_sign(dq, "threshold", 0.001, held)
    np.testing.assert_array_equal(s, np.where(held, 0.0, 1.0))
    np.testing.assert_array_equal(coulomb_sign(dq, "threshold", 0.001), 0.0)  # no history


def test_columns_of_the_asymmetric_offset_stribeck_model() -> None:
    m = FrictionModel(sign="threshold", v0=0.001, offset=True, asymmetric=True, stribeck=True)
    assert m.extra_linear == ("fo", "fc_neg", "fs")
    assert m.extra == ("fo", "fc_pos", "fc_neg", "fs", "vs")
    dq = np.array([[0.2, -0.3], [0.0, 0.0005]])
    fc_col, ex = m.coulomb_columns(dq, np.array([0.1, 0.2]))
    np.testing.assert_array_equal(fc_col, [[1, 0], [0, 0]])
    np.testing.assert_array_equal(ex[..., 0], 1.0)
    np.testing.assert_array_equal(ex[..., 1], [[0, -1], [0, 0]])
    np.testing.assert_allclose(ex[0, :, 2], [np.exp(-4.0), -np.exp(-(1.5**2))])
    np.testing.assert_array_equal(ex[1, :, 2], 0.0)  # standstill: no Coulomb-family term


def test_parse_friction() -> None:
    m = parse_friction("threshold=0.002, offset, stribeck")
    assert (m.sign, m.v0, m.offset, m.stribeck, m.vs) == ("threshold", 0.002, True, True, None)
    assert parse_friction("tanh").v0 > 0
    assert parse_friction("stribeck=0.1").vs == 0.1
    for bad in ("bogus", "tanh=x", "tanh=-1", "offset=3"):
        with pytest.raises(ConfigError):
            parse_friction(bad)


def _stribeck_session(path: Path, sim: simdata.SimRobot, seed: int, duration: float,
                      *, rest_s: float = 0.0, quantum: float = 0.0,
                      fs: np.ndarray = FS) -> Path:
    """A Fourier session whose torque has a Stribeck term, optionally followed by a rest
    (joints standing still at the last pose; encoder-quantised q dithers after filtering)."""
    rate = 200.0
    traj = simdata.fourier(sim, seed)
    t = np.arange(round(duration * rate)) / rate
    q, dq, ddq = traj.sample(t)
    tau = simdata.torque(sim, q, dq, ddq)
    tau += fs * np.sign(dq) * np.exp(-((dq / VS) ** 2))
    if rest_s:
        tr = t[-1] + (1 + np.arange(round(rest_s * rate))) / rate
        # come to rest smoothly: hold the pose of the last zero crossing-free sample
        qr = np.repeat(q[-1:], tr.size, axis=0)
        z = np.zeros_like(qr)
        taur = simdata.torque(sim, qr, z, z)  # sign(0) = 0: no friction at rest
        t, q, tau = np.concatenate([t, tr]), np.vstack([q, qr]), np.vstack([tau, taur])
    if quantum:
        q = np.round(q / quantum) * quantum
    cols: dict[str, np.ndarray] = {"t": t}
    cols.update({f"q{i + 1}": q[:, i] for i in range(sim.n)})
    cols.update({f"tau{i + 1}": tau[:, i] for i in range(sim.n)})
    cols["valid"] = np.ones(t.size, dtype=bool)
    import pandas as pd

    write_session(path, pd.DataFrame(cols), simdata.meta_for(sim, traj, rate))
    return path


@pytest.fixture(scope="module")
def stribeck_runs(tmp_path_factory) -> dict[str, dict]:
    sim = simdata.sim_robot()
    d = tmp_path_factory.mktemp("stribeck")
    train = _stribeck_session(d / "train.parquet", sim, 3, 40.0)
    val = _stribeck_session(d / "val.parquet", sim, 8, 20.0)
    ga = GASettings(population=30, generations=30, seed=2)
    out = {}
    for name, fr in (("on", FrictionModel(stribeck=True)), ("off", FrictionModel())):
        out[name] = run(train, out_dir=d / name, validations=[("val", val)],
                        methods=("wls",), ga=ga, progress=False, plots=False, friction=fr)
    out["dir"] = {"path": d}
    return out


def test_stribeck_velocity_found_by_the_ga_stage_within_10pct(stribeck_runs) -> None:
    res = stribeck_runs["on"]
    rec = res["methods"]["wls"]
    assert rec["model"]["friction"] == "coulomb_viscous_stribeck"
    vs = {e["joint"]: e["value"] for e in rec["parameters"] if e["name"] == "vs"}
    fs = {e["joint"]: e["value"] for e in rec["parameters"] if e["name"] == "fs"}
    joints = res["robot"]["joints"]
    got_vs = np.array([vs[j] for j in joints])
    got_fs = np.array([fs[j] for j in joints])
    # joints whose Stribeck term is large against their torque: vs within 10 %
    for k in range(3):
        assert abs(got_vs[k] / VS - 1) < 0.10, (k, got_vs)
        assert abs(got_fs[k] / FS[k] - 1) < 0.10, (k, got_fs)


def test_stribeck_model_only_explains_the_data_when_the_option_is_on(stribeck_runs) -> None:
    on = np.asarray(stribeck_runs["on"]["validation"][0]["rms"]["wls"])
    off = np.asarray(stribeck_runs["off"]["validation"][0]["rms"]["wls"])
    assert "model" not in stribeck_runs["off"]["methods"]["wls"]
    assert np.all(on[:3] < 0.5 * off[:3]), (on, off)


def test_predict_evaluates_the_methods_friction_model(stribeck_runs, tmp_path, capsys) -> None:
    d = stribeck_runs["dir"]["path"]
    res_path = d / "on" / "result.json"
    out = tmp_path / "pred.csv"
    assert main(["predict", str(res_path), str(d / "val.parquet"), "--method", "wls",
                 "--out", str(out)]) == 0
    import pandas as pd

    frame = pd.read_csv(out)
    rms = [float(np.sqrt(np.mean((frame[f"tau{k}"] - frame[f"tau{k}_pred"]) ** 2)))
           for k in range(1, 7)]
    ref = stribeck_runs["on"]["validation"][0]["rms"]["wls"]
    np.testing.assert_allclose(rms, ref, rtol=1e-9)
    fr, p, vs = extended_parameters(json.loads(res_path.read_text()), "wls", res_path)
    assert fr.stribeck and vs is not None and p.size == 6 * 14


def test_standstill_aware_sign_stops_the_coulomb_dither_at_rest(tmp_path) -> None:
    """At rest the true friction is 0; the filtered velocity of a quantised encoder dithers
    around 0 and sign(dq) puts ±fc there; the threshold sign does not."""
    sim = simdata.sim_robot()
    train = simdata.write(tmp_path / "train.parquet", sim, 4, duration=30.0)[0]
    rest = _stribeck_session(tmp_path / "rest.parquet", sim, 5, 15.0, rest_s=8.0,
                             quantum=2 * np.pi / 2**20, fs=np.zeros(6))
    rms = {}
    for name, fr in (("sign", FrictionModel()),
                     ("threshold", FrictionModel(sign="threshold", v0=0.001))):
        res = run(train, out_dir=tmp_path / name, validations=[("rest", rest)],
                  methods=("wls",), progress=False, plots=False, friction=fr)
        rms[name] = np.asarray(res["validation"][0]["rms"]["wls"])
    assert rms["threshold"][0] < 0.7 * rms["sign"][0], rms


def _approach_session(path: Path, sim: simdata.SimRobot, seed: int) -> Path:
    """The README main job's shape: at rest, a slow quintic approach to the start pose,
    the Fourier excitation (from rest), at rest again; quantised q, noisy torque.

    The approach's ends creep (``dq ~ t²``): for about a second each joint moves slower than
    1e-3 rad/s, and carries its full Coulomb torque ``fc·sign(dq)`` all the while."""
    rate = 200.0
    base = simdata.fourier(sim, seed)
    a = base.a.copy()
    a[0] -= a.sum(axis=0)  # dq(0) = 0: the excitation starts (and ends) at rest
    traj = simdata.Fourier(base.w, base.q0, a, base.b)
    q_start = traj.sample(np.zeros(1))[0][0]
    q_from = q_start - np.deg2rad([10.0, -5.0, 8.0, -10.0, 5.0, 12.0])
    rest, approach, excite = 1.5, 15.0, 20.0
    t = np.arange(round((2 * rest + approach + excite) * rate)) / rate
    q, dq, ddq = (np.zeros((t.size, sim.n)) for _ in range(3))
    x = np.clip((t - rest) / approach, 0.0, 1.0)[:, None]
    d = q_start - q_from
    q[:] = q_from + d * (10 * x**3 - 15 * x**4 + 6 * x**5)
    moving = ((t > rest) & (t < rest + approach))[:, None]
    dq[:] = np.where(moving, d * (30 * x**2 - 60 * x**3 + 30 * x**4) / approach, 0.0)
    ddq[:] = np.where(moving, d * (60 * x - 180 * x**2 + 120 * x**3) / approach**2, 0.0)
    on = (t >= rest + approach) & (t < rest + approach + excite)
    q[on], dq[on], ddq[on] = traj.sample(t[on] - rest - approach)
    after = t >= rest + approach + excite
    q[after] = traj.sample(np.array([excite]))[0][0]
    dq[after] = ddq[after] = 0.0
    tau = simdata.torque(sim, q, dq, ddq)  # sign(0) = 0: no friction at rest
    rng = np.random.default_rng(seed)
    tau += 0.01 * np.std(tau, axis=0) * rng.standard_normal(tau.shape)
    quantum = 2 * np.pi / 2**17
    q = np.round(q / quantum) * quantum
    cols: dict[str, np.ndarray] = {"t": t}
    cols.update({f"q{i + 1}": q[:, i] for i in range(sim.n)})
    cols.update({f"tau{i + 1}": tau[:, i] for i in range(sim.n)})
    cols["valid"] = np.ones(t.size, dtype=bool)
    import pandas as pd

    write_session(path, pd.DataFrame(cols), simdata.meta_for(sim, traj, rate))
    return path


def test_standstill_aware_sign_fits_a_slow_approach_as_well_as_sign(tmp_path) -> None:
    """A joint creeping slower than v0 is still moving: only a joint whose position has held
    is at standstill. (Zeroing the Coulomb column wherever |dq| < v0 left the creeping ends
    of the approach unexplained: training RMS several times sign's on the big joints.)"""
    sim = simdata.sim_robot()
    train = _approach_session(tmp_path / "approach.parquet", sim, 6)
    rms = {}
    for name, fr in (("sign", FrictionModel()),
                     ("threshold", FrictionModel(sign="threshold", v0=0.001))):
        res = run(train, out_dir=tmp_path / name, methods=("wls",), progress=False,
                  plots=False, friction=fr)
        rms[name] = np.asarray(res["methods"]["wls"]["train_rms"])
    assert np.all(rms["threshold"] <= 1.03 * rms["sign"]), rms


def test_threshold_columns_do_not_depend_on_the_block_size(tmp_path) -> None:
    """The hold test looks back 0.3 s; a recording that starts at rest is held from its
    first sample, so blocks give the whole-session columns (sign(dq) of round-off does
    not: that is why the standstill needs the position)."""
    from ident.api import friction_settings
    from ident.prep.preprocess import preprocess
    from ident.session.files import read_session

    sim = simdata.sim_robot()
    path = _approach_session(tmp_path / "approach.parquet", sim, 6)
    session = read_session(path, load_robot())
    settings = friction_settings(None, FrictionModel(sign="threshold", v0=0.001))
    whole, blocks = preprocess(session, settings), preprocess(session, settings, chunk=300)
    np.testing.assert_allclose(blocks.coulomb, whole.coulomb, atol=1e-6)
    at_rest = whole.t < 1.1  # the first rest, after the trim and before the filter sees the move
    assert at_rest.any() and np.all(np.abs(whole.coulomb[at_rest]) < 1e-3)
