"""result.json against dynid.result/1, read back from the file alone; broken results rejected."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ident.cli import main
from ident.errors import ResultError
from ident.estimators import GASettings
from ident.model.params import PARAM_NAMES, full_names
from ident.model.regressor import regressor
from ident.model.robot import load_robot
from ident.pipeline import run
from ident.result import (
    RESULT_FORMAT,
    parameter_vector,
    read_result,
    validate_result,
    write_result,
)
from tests.ident import simdata


@pytest.fixture(scope="module")
def produced(tmp_path_factory) -> tuple[Path, dict[str, Any]]:
    d = tmp_path_factory.mktemp("result")
    sim = simdata.sim_robot()
    train, _ = simdata.write(d / "train.parquet", sim, 31, duration=20.0, noise=0.01)
    val, _ = simdata.write(d / "val.parquet", sim, 32, duration=10.0, noise=0.01)
    run(train, out_dir=d / "out", validations=[("arc", val)],
        ga=GASettings(population=10, generations=4, seed=3), progress=False, plots=False)
    path = d / "out" / "result.json"
    return path, json.loads(path.read_text())


def test_required_fields_and_lengths(produced) -> None:
    path, res = produced
    assert res["format"] == RESULT_FORMAT
    joints = res["robot"]["joints"]
    n, rank = len(joints), res["base"]["rank"]
    assert len(res["robot"]["urdf_sha256"]) == 64
    for key in ("path", "sha256", "samples", "duration_s"):
        assert key in res["session"]
    for key in ("filter", "order", "cutoff_hz", "zero_phase", "derivative", "trim_s", "decimate"):
        assert key in res["preprocessing"]
    assert len(res["base"]["names"]) == rank and res["base"]["condition_number"] > 1
    assert set(res["methods"]) == {"ols", "wls", "wls-ga"}
    for rec in res["methods"].values():
        assert len(rec["parameters"]) == len(PARAM_NAMES) * n
        assert {(p["joint"], p["name"]) for p in rec["parameters"]} == {
            (j, nm) for j in joints for nm in PARAM_NAMES
        }
        assert len(rec["base"]) == len(rec["base_std"]) == rank
        assert len(rec["train_rms"]) == n and rec["seconds"] >= 0
    ga = res["methods"]["wls-ga"]["ga"]
    assert ga["population"] == 10 and ga["generations"] == 4 and ga["gene_bits"] == 17
    assert len(ga["best_fitness"]) == 5  # initial population + 4 generations
    assert np.all(np.diff(ga["best_fitness"]) >= 0)  # elitism
    rel = res["methods"]["ols"]["base_rel_std_pct"]
    assert len(rel) == rank and all(x is None or x >= 0 for x in rel)
    (v,) = res["validation"]
    assert v["label"] == "arc" and v["session"].endswith("val.parquet")
    for m in ("ols", "wls", "wls-ga"):
        assert len(v["rms"][m]) == n
    assert set(v["improvement_vs_wls_pct"]) == {"ols", "wls-ga"}
    validate_result(res, path)


def test_parameters_reproduce_the_base_solution_from_the_file_alone(produced) -> None:
    path, res = produced
    robot = load_robot(res["robot"]["urdf"], joints=res["robot"]["joints"])
    rng = np.random.default_rng(0)
    q = rng.uniform(robot.q_min, robot.q_max, size=(200, robot.n))
    dq = rng.uniform(-1, 1, size=(200, robot.n)) * robot.dq_max
    ddq = rng.uniform(-2, 2, size=(200, robot.n)) * robot.dq_max
    Y = regressor(robot, q, dq, ddq)
    names = full_names(res["robot"]["joints"])
    # the base names lead with the independent full parameter each base column is
    heads = [nm.split(" ")[0] for nm in res["base"]["names"]]
    assert heads == res["base"]["independent"]
    Yb = Y[..., [names.index(h) for h in heads]]
    for m in res["methods"]:
        P = parameter_vector(res, m, path)
        beta = np.asarray(res["methods"][m]["base"])
        lhs, rhs = Y @ P, Yb @ beta
        np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-9 * np.abs(rhs).max())


def test_parameter_vector_matches_by_name_not_position(produced) -> None:
    _, res = produced
    shuffled = copy.deepcopy(res)
    rng = np.random.default_rng(1)
    params = shuffled["methods"]["wls"]["parameters"]
    shuffled["methods"]["wls"]["parameters"] = [params[i] for i in rng.permutation(len(params))]
    np.testing.assert_array_equal(parameter_vector(shuffled, "wls"), parameter_vector(res, "wls"))


def test_write_then_read_round_trip(produced, tmp_path: Path) -> None:
    _, res = produced
    out = write_result(tmp_path / "copy.json", res)
    assert read_result(out) == res
    assert not list(tmp_path.glob(".*.tmp"))


def _broken(res: dict[str, Any], case: str) -> dict[str, Any] | str:
    r = copy.deepcopy(res)
    if case == "not-json":
        return "{ nope"
    if case == "format":
        r["format"] = "dynid.result/0"
    elif case == "missing-methods":
        del r["methods"]
    elif case == "train-rms-length":
        r["methods"]["wls"]["train_rms"] = r["methods"]["wls"]["train_rms"][:-1]
    elif case == "base-length":
        r["methods"]["ols"]["base"].append(1.0)
    elif case == "missing-parameter":
        r["methods"]["ols"]["parameters"].pop(7)
    elif case == "validation-rms-length":
        r["validation"][0]["rms"]["ols"] = [1.0]
    elif case == "ga-fields":
        del r["methods"]["wls-ga"]["ga"]["best_fitness"]
    elif case == "preprocessing":
        del r["preprocessing"]["cutoff_hz"]
    return r


BROKEN = {
    "not-json": "not valid JSON",
    "format": "dynid.result/0",
    "missing-methods": "methods",
    "train-rms-length": "methods.wls.train_rms",
    "base-length": "methods.ols.base",
    "missing-parameter": "lacks",
    "validation-rms-length": "validation[0].rms.ols",
    "ga-fields": "best_fitness",
    "preprocessing": "preprocessing.cutoff_hz",
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_result_is_rejected(case: str, produced, tmp_path: Path, capsys) -> None:
    _, res = produced
    broken = _broken(res, case)
    path = tmp_path / "result.json"
    path.write_text(broken if isinstance(broken, str) else json.dumps(broken))
    with pytest.raises(ResultError, match=BROKEN[case].replace("[", r"\[").replace("]", r"\]")):
        read_result(path)
    code = main(["show", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and str(path) in err
    assert "Traceback" not in err


def test_consistency_fields_are_checked_when_present() -> None:
    from ident.result import validate_result

    res = _minimal_result_for_consistency()
    validate_result(res)
    for field, value in (("physically_consistent", "yes"), ("inconsistent", [{"joint": 1}]),
                         ("base_rel_std_pct", [1.0])):
        bad = copy.deepcopy(res)
        bad["methods"]["wls"][field] = value
        with pytest.raises(ResultError, match=field):
            validate_result(bad)
    bad = copy.deepcopy(res)
    bad["methods"]["wls"]["physically_consistent"] = False
    with pytest.raises(ResultError, match="empty for an inconsistent"):
        validate_result(bad)


def _minimal_result_for_consistency() -> dict:
    params = [{"joint": "j1", "name": nm, "value": 0.0} for nm in PARAM_NAMES]
    return {
        "format": "dynid.result/1", "robot": {"joints": ["j1"]},
        "session": {"path": "s", "sha256": "x", "samples": 1, "duration_s": 1.0},
        "preprocessing": {"filter": "butterworth", "order": 4, "cutoff_hz": 1.0,
                          "zero_phase": True, "derivative": "d", "trim_s": 0.1, "decimate": 1},
        "base": {"rank": 2, "names": ["a", "b"], "condition_number": 1.0},
        "methods": {"wls": {"parameters": params, "base": [1.0, 2.0], "base_std": [0.1, 0.1],
                            "base_rel_std_pct": [10.0, None], "train_rms": [0.1],
                            "seconds": 0.1, "physically_consistent": True,
                            "inconsistent": []}},
        "validation": [],
    }
