"""result.json against the JSON Schema shipped beside the contract (docs/result.schema.json,
installed as package data ident/result.schema.json)."""

from __future__ import annotations

import copy
import json
import tomllib
from fnmatch import fnmatch
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from ident.errors import ResultError
from ident.model.params import PARAM_NAMES
from ident.result import PREPROCESSING_KEYS, SCHEMA_RESOURCE, result_schema, validate_result

ROOT = Path(__file__).resolve().parents[2]


def _result(n_joints: int = 2, rank: int = 3) -> dict[str, Any]:
    joints = [f"j{k + 1}" for k in range(n_joints)]
    params = [{"joint": j, "name": nm, "value": 0.5} for j in joints for nm in PARAM_NAMES]

    def method() -> dict[str, Any]:
        return {"parameters": copy.deepcopy(params), "base": [1.0] * rank,
                "base_std": [0.1] * rank, "train_rms": [0.2] * n_joints, "seconds": 0.01}

    ga = {"population": 10, "gene_bits": 17, "crossover": 0.6, "mutation": 0.02,
          "generations": 4, "seed": 0, "best_fitness": [1.0, 2.0]}
    return {
        "format": "dynid.result/1", "tool_version": "0.1.0",
        "robot": {"name": "r", "urdf_sha256": "0" * 64, "joints": joints},
        "session": {"path": "s.parquet", "sha256": "ab", "samples": 1000, "duration_s": 10.0},
        "preprocessing": {"filter": "butterworth", "order": 4, "cutoff_hz": 2.0,
                          "zero_phase": True, "derivative": "d", "trim_s": 0.5, "decimate": 2},
        "base": {"rank": rank, "names": [f"b{k}" for k in range(rank)],
                 "condition_number": 12.0},
        "methods": {"ols": method(), "wls": method(), "wls-ga": {**method(), "ga": ga}},
        "validation": [{"session": "v.parquet", "label": "line",
                        "rms": {"ols": [0.1] * n_joints, "wls": [0.1] * n_joints},
                        "improvement_vs_wls_pct": {"ols": [0.0] * n_joints}}],
    }


def test_schema_ships_in_the_package_and_equals_the_docs_copy() -> None:
    shipped = resources.files("ident").joinpath(SCHEMA_RESOURCE).read_text(encoding="utf-8")
    docs = (ROOT / "docs" / "result.schema.json").read_text(encoding="utf-8")
    assert json.loads(shipped) == json.loads(docs) == result_schema()
    jsonschema.Draft202012Validator.check_schema(result_schema())
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["ident"]  # fmt: skip
    assert any(fnmatch(SCHEMA_RESOURCE, g) for g in globs), "schema not in the wheel"
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert any(d.startswith("jsonschema") for d in deps)


def test_schema_follows_the_contract_fields() -> None:
    s = result_schema()
    assert set(s["required"]) == {"format", "robot", "session", "preprocessing", "base",
                                  "methods", "validation"}
    assert tuple(s["properties"]["preprocessing"]["required"]) == PREPROCESSING_KEYS
    method = s["$defs"]["method"]["properties"]
    for optional in ("model", "physically_consistent", "inconsistent", "base_rel_std_pct"):
        assert optional in method and optional not in s["$defs"]["method"]["required"]


def test_a_good_result_passes_both_the_schema_and_the_semantic_checks() -> None:
    res = _result()
    jsonschema.validate(res, result_schema())  # any reader can use the schema alone
    validate_result(res)


def test_extra_fields_are_allowed_everywhere_and_v1_additions_optional() -> None:
    res = _result()
    res["extra"] = {"anything": 1}
    res["robot"]["extra"] = [1]
    res["methods"]["wls"].update(model={"friction": "coulomb_viscous", "extra": []},
                                 physically_consistent=False,
                                 inconsistent=[{"joint": "j1", "what": "negative fv",
                                                "note": "extra"}],
                                 base_rel_std_pct=[1.0, None, 3.0], mine="x")
    res["methods"]["ols"]["parameters"][0]["unit"] = "kg"
    res["validation"][0]["extra"] = True
    validate_result(res)


def _broken(edit: Any) -> dict[str, Any]:
    res = _result()
    edit(res)
    return res


SCHEMA_CASES = {
    "session.samples is 1000.0, not an integer": lambda r: r["session"].update(samples=1000.0),
    "session.path is 3, not a string": lambda r: r["session"].update(path=3),
    "robot.joints is missing": lambda r: r["robot"].pop("joints"),
    "robot.joints is empty": lambda r: r["robot"].update(joints=[]),
    "robot.joints[1] is 2, not a string": lambda r: r["robot"].update(joints=["j1", 2]),
    "base.rank is below 1": lambda r: r["base"].update(rank=0),
    "methods is empty": lambda r: r.update(methods={}),
    "methods.wls.parameters[3].value is '1', not a number":
        lambda r: r["methods"]["wls"]["parameters"][3].update(value="1"),
    "methods.ols.parameters[0].joint is missing":
        lambda r: r["methods"]["ols"]["parameters"][0].pop("joint"),
    "methods.wls.seconds is missing": lambda r: r["methods"]["wls"].pop("seconds"),
    "methods.wls-ga.ga is missing": lambda r: r["methods"]["wls-ga"].pop("ga"),
    "methods.wls-ga.ga.seed is missing": lambda r: r["methods"]["wls-ga"]["ga"].pop("seed"),
    "methods.wls.physically_consistent is 'yes', not true or false":
        lambda r: r["methods"]["wls"].update(physically_consistent="yes"),
    "methods.wls.inconsistent[0].what is missing":
        lambda r: r["methods"]["wls"].update(inconsistent=[{"joint": "j1"}]),
    "methods.wls.model is 'tanh', not an object":
        lambda r: r["methods"]["wls"].update(model="tanh"),
    "methods.wls.base_rel_std_pct[1] is 'x', not a number or null":
        lambda r: r["methods"]["wls"].update(base_rel_std_pct=[1.0, "x", 2.0]),
    "validation[0].rms.wls[0] is 'a', not a number":
        lambda r: r["validation"][0]["rms"].update(wls=["a", 1.0]),
    "validation[0].label is missing": lambda r: r["validation"][0].pop("label"),
    "validation is not a list": lambda r: r.update(validation={}),
}


@pytest.mark.parametrize("sentence", list(SCHEMA_CASES))
def test_schema_errors_name_the_file_and_the_field_in_one_sentence(sentence: str) -> None:
    res = _broken(SCHEMA_CASES[sentence])
    if "integer" not in sentence:  # JSON Schema's integer takes 1000.0; ours a JSON integer
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(res, result_schema())
    with pytest.raises(ResultError) as err:
        validate_result(res, "out/result.json")
    assert str(err.value) == f"out/result.json: {sentence}."


SEMANTIC_CASES = {  # valid for the schema, refused by what it cannot express
    "methods.wls.train_rms has 1 entries, expected 2":
        lambda r: r["methods"]["wls"].update(train_rms=[0.1]),
    "methods.ols.base has 4 entries, expected 3": lambda r: r["methods"]["ols"]["base"].append(1),
    "base.names is not a list of 3 names": lambda r: r["base"]["names"].pop(),
    "validation[0].rms.ols has 3 entries, expected 2":
        lambda r: r["validation"][0]["rms"].update(ols=[1.0, 1.0, 1.0]),
    "methods.wls.base_rel_std_pct is not a list of 3 finite numbers (or null)":
        lambda r: r["methods"]["wls"].update(base_rel_std_pct=[1.0]),
    "methods.wls.inconsistent is empty for an inconsistent method":
        lambda r: r["methods"]["wls"].update(physically_consistent=False),
    "methods.Wls is not a lower-case method name":
        lambda r: r["methods"].update(Wls=r["methods"]["wls"]),
    "methods.ols.parameters lacks j2 fv": lambda r: r["methods"]["ols"]["parameters"].pop(),
    "session.duration_s is not a finite number":
        lambda r: r["session"].update(duration_s=float("inf")),
    "methods.wls.base is not a list of finite numbers":
        lambda r: r["methods"]["wls"]["base"].__setitem__(0, float("nan")),
}


@pytest.mark.parametrize("sentence", list(SEMANTIC_CASES))
def test_semantic_checks_beyond_the_schema(sentence: str) -> None:
    res = _broken(SEMANTIC_CASES[sentence])
    jsonschema.validate(res, result_schema())  # the schema cannot see these
    with pytest.raises(ResultError) as err:
        validate_result(res, "r.json")
    assert str(err.value) == f"r.json: {sentence}."
