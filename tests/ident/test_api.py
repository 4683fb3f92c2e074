"""The array API: ident.identify, ident.model.load / DynamicModel, lazy re-exports."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import ident
from ident.errors import SessionError
from ident.model.dynamic import DynamicModel, load
from ident.model.friction import FrictionModel
from ident.model.params import model_parameters
from ident.model.robot import load_robot
from ident.pipeline import run
from tests.ident import simdata


def test_import_ident_stays_light_and_reexports_lazily() -> None:
    code = ("import sys, ident; heavy = [m for m in ('pinocchio', 'pandas', 'matplotlib', "
            "'cvxpy', 'scipy') if m in sys.modules]; assert not heavy, heavy; "
            "assert callable(ident.identify) and ident.DynamicModel.__name__ == 'DynamicModel'; "
            "assert 'ident.api' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
    with pytest.raises(AttributeError):
        _ = ident.no_such_name


@pytest.fixture(scope="module")
def arrays():
    sim = simdata.sim_robot()
    traj = simdata.fourier(sim, 1)
    t = simdata.sample_times(30.0, 200.0)
    frame, _ = simdata.make_frame(sim, traj, t, noise=0.01, seed=1)
    q = frame[[f"q{i}" for i in range(1, 7)]].to_numpy()
    tau = frame[[f"tau{i}" for i in range(1, 7)]].to_numpy()
    return {"sim": sim, "traj": traj, "t": t, "q": q, "tau": tau, "frame": frame}


def test_identify_on_arrays_equals_ident_run_on_the_same_file(arrays, tmp_path) -> None:
    from ident.session.files import write_session

    sim = arrays["sim"]
    path = tmp_path / "s.parquet"
    write_session(path, arrays["frame"], simdata.meta_for(sim, arrays["traj"], 200.0))
    res_file = run(path, out_dir=tmp_path / "o", methods=("ols", "wls"), progress=False,
                   plots=False)
    robot = load_robot()
    from ident.config import PreprocessSettings

    cutoff = res_file["preprocessing"]["cutoff_hz"]
    res = ident.identify(robot, arrays["t"], arrays["q"], arrays["tau"], rate_hz=200.0,
                         settings=PreprocessSettings(cutoff_hz=cutoff))
    assert set(res.methods) == {"ols", "wls"}
    for m in ("ols", "wls"):
        np.testing.assert_allclose(res.base_estimate(m), res_file["methods"][m]["base"],
                                   rtol=1e-10, atol=1e-10)
        assert res.methods[m]["train_rms"] == pytest.approx(res_file["methods"][m]["train_rms"],
                                                            rel=1e-9)
    assert res.samples == res_file["preprocessing"]["samples_used"]


def test_identify_rejects_bad_arrays_with_one_sentence(arrays) -> None:
    robot = load_robot()
    with pytest.raises(SessionError, match="tau must have shape"):
        ident.identify(robot, arrays["t"], arrays["q"], arrays["tau"][:, :5])
    with pytest.raises(SessionError, match="increase"):
        ident.identify(robot, arrays["t"][::-1], arrays["q"], arrays["tau"])


def test_dynamic_model_of_the_true_parameters_is_the_simulation(arrays) -> None:
    """Oracle: the sim's torque (pinocchio rnea + its own friction) from the true vector."""
    sim, robot = arrays["sim"], load_robot()
    p = model_parameters(robot, im=sim.im, fc=sim.fc, fv=sim.fv)
    model = DynamicModel(robot, FrictionModel(), p, None, "truth")
    rng = np.random.default_rng(5)
    from ident.model.base import random_states

    q, dq, ddq = random_states(robot, rng, 200)
    np.testing.assert_allclose(model.tau(q, dq, ddq), simdata.torque(sim, q, dq, ddq),
                               rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(model.tau(q[3], dq[3], ddq[3]), simdata.torque(
        sim, q[3:4], dq[3:4], ddq[3:4])[0], rtol=1e-12, atol=1e-10)


def test_model_load_gives_the_identified_feed_forward(arrays, tmp_path) -> None:
    from ident.session.files import write_session

    sim = arrays["sim"]
    path = tmp_path / "s.parquet"
    write_session(path, arrays["frame"], simdata.meta_for(sim, arrays["traj"], 200.0))
    run(path, out_dir=tmp_path / "o", methods=("wls", "pc-wls"), progress=False, plots=False,
        friction=FrictionModel(sign="threshold", v0=0.001, offset=True))
    model = load(tmp_path / "o" / "result.json")
    assert model.method == "pc-wls" and model.physically_consistent
    assert model.friction.offset and model.friction.sign == "threshold"
    t = np.linspace(2, 18, 400)
    q, dq, ddq = arrays["traj"].sample(t)
    truth = simdata.torque(sim, q, dq, ddq)
    err = np.sqrt(np.mean((model.tau(q, dq, ddq) - truth) ** 2, axis=0))
    assert np.all(err < 0.05 * np.sqrt(np.mean(truth**2, axis=0))), err
    w = load(tmp_path / "o" / "result.json", "wls")
    assert w.method == "wls"
