"""``--friction auto``: the model chosen per joint by cross-validation, terms the data cannot
determine held with a warning naming them, never a refused run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ident.cli import main
from ident.estimators.friction_auto import AutoFriction
from ident.model.friction import FrictionModel
from ident.pipeline import run
from tests.ident import simdata
from tests.ident.test_friction import FS, _stribeck_session


@pytest.fixture(scope="module")
def sessions(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("auto")
    sim = simdata.sim_robot()
    plain, _ = simdata.write(d / "plain.parquet", sim, 3, duration=40.0, noise=0.01)
    strib = _stribeck_session(d / "strib.parquet", sim, 3, 40.0)
    return {"dir": d, "plain": plain, "strib": strib}


def _terms(result: dict) -> list[list[str]]:
    return [j["terms"] for j in result["friction_selection"]["joints"]]


def test_auto_picks_stribeck_where_the_simulator_has_it(sessions) -> None:
    res = run(sessions["strib"], out_dir=sessions["dir"] / "o_strib", methods=("wls",),
              progress=False, plots=False, friction=AutoFriction())
    terms = _terms(res)
    big = FS[:3]  # joints whose Stribeck level is large against their torque
    assert all(any(t.startswith("stribeck") for t in terms[k]) for k in range(big.size)), terms
    model = res["methods"]["wls"]["model"]
    assert model["friction"].endswith("stribeck")
    # the chosen velocity is the grid's nearest to the simulator's 0.08 rad/s
    vs = [j["vs"] for j in res["friction_selection"]["joints"][:3]]
    assert all(0.04 <= v <= 0.16 for v in vs), vs
    assert res["friction_selection"]["joints"][0]["runners_up"]


def test_auto_picks_plain_coulomb_viscous_where_the_simulator_has_no_more(sessions) -> None:
    res = run(sessions["plain"], out_dir=sessions["dir"] / "o_plain", methods=("wls",),
              progress=False, plots=False, friction=AutoFriction())
    assert _terms(res) == [["coulomb", "viscous"]] * 6
    assert res["friction_selection"]["coulomb_sign"] in ("sign", "threshold", "tanh")


def test_a_term_the_data_cannot_determine_is_held_with_a_warning(sessions, capsys) -> None:
    """No standstill: offset and direction-dependent Coulomb levels span the same constant;
    the run identifies the rest and names what it held (it used to refuse the whole run)."""
    out = sessions["dir"] / "o_und"
    code = main(["run", str(sessions["plain"]), "--out", str(out), "--methods", "ols,wls",
                 "--friction", "sign,offset,asymmetric", "--no-plots"])
    err = capsys.readouterr().err
    assert code == 0, err
    result = json.loads((out / "result.json").read_text())
    held = result["methods"]["wls"]["held"]
    assert held and all(h.endswith((".fo", ".fc_neg")) for h in held), held
    assert any("do not determine" in w and held[0] in w for w in result["warnings"])
    assert "do not determine" in err
    rms = np.asarray(result["methods"]["wls"]["train_rms"])
    plain = run(sessions["plain"], out_dir=sessions["dir"] / "o_und_plain", methods=("wls",),
                progress=False, plots=False, friction=FrictionModel())
    assert np.all(rms <= 1.01 * np.asarray(plain["methods"]["wls"]["train_rms"]))


def test_auto_tells_an_offset_from_direction_dependent_levels_at_standstill(tmp_path) -> None:
    """Offset and direction-dependent Coulomb levels span the same constant while a joint
    moves; only the standstills tell them apart. Two rests in periods 2 and 6 of a 10 s
    excitation (the same fold, were folds dealt by period): the interleaved blocks put
    some of each rest in every training set, and auto keeps both terms where the
    simulator has both: the model at the true states is right at rest too (without the
    offset it is off by the offset there, and the rigid-body estimates with it)."""
    import pandas as pd

    from ident.session.files import write_session

    sim = simdata.sim_robot()
    rate, duration = 200.0, 80.0
    traj = simdata.fourier(sim, 5)
    t = np.arange(round(duration * rate)) / rate
    q, dq, ddq = simdata.with_rests(t, traj, [(25.0, 3.0), (65.0, 3.0)])
    assert np.all(dq[(t >= 25.5) & (t < 27.5)] == 0.0)
    fo = np.array([3.0, -4.0, 2.0, 0.5, 0.3, 0.2])
    half_diff = np.array([2.0, 2.5, 1.5, 0.3, 0.2, 0.1])  # (fc_pos - fc_neg) / 2
    tau = simdata.torque(sim, q, dq, ddq) + fo + half_diff * np.abs(np.sign(dq))
    rng = np.random.default_rng(8)
    tau += 0.01 * np.sqrt(np.mean(tau**2, axis=0)) * rng.normal(size=tau.shape)
    cols: dict[str, np.ndarray] = {"t": t}
    cols.update({f"q{i + 1}": q[:, i] for i in range(sim.n)})
    cols.update({f"tau{i + 1}": tau[:, i] for i in range(sim.n)})
    cols["valid"] = np.ones(t.size, dtype=bool)
    path = tmp_path / "rests.parquet"
    write_session(path, pd.DataFrame(cols), simdata.meta_for(sim, traj, rate))
    res = run(path, out_dir=tmp_path / "o", methods=("wls",), progress=False, plots=False,
              friction=AutoFriction())
    assert "interleaved blocks" in res["friction_selection"]["criterion"]
    terms = _terms(res)
    for j in (0, 2):  # (joint 2's rigid-body columns span a constant at these two poses)
        assert "offset" in terms[j] and "asymmetric" in terms[j], terms
    import ident

    model = ident.load_model(tmp_path / "o" / "result.json", "wls")
    truth = simdata.torque(sim, q, dq, ddq) + fo + half_diff * np.abs(np.sign(dq))
    rest = np.all(dq == 0.0, axis=1)
    err = np.abs(np.mean(model.tau(q[rest], dq[rest], ddq[rest]) - truth[rest], axis=0))
    assert np.all(err < 0.1 * np.abs(fo)), err
