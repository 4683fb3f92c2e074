"""``--friction auto``: the model chosen per joint by cross-validation, terms the data cannot
determine held with a warning naming them, never a refused run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ident.cli import main
from ident.friction_auto import AutoFriction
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
