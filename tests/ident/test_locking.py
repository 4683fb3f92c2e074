"""Issue 9: a session naming fewer joints than the model is refused unless the missing
joints are locked explicitly (``--lock``, ``locked=``); the locked values are recorded
in result.json and ``ident predict`` uses the same."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from ident.cli import main
from tests.ident import simdata

FIVE = [f"joint{i}" for i in range(1, 6)]


@pytest.fixture(scope="module")
def five(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("five")
    sim = simdata.sim_robot(joints=FIVE)  # joint6 held at 0 by the simulation
    path, _ = simdata.write(d / "five.parquet", sim, 7, duration=12.0)
    return path


def _err_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_missing_joint_refused_with_the_flag_named(five: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "o"
    code = main(["run", str(five), "--out", str(out), "--methods", "ols", "--quiet"])
    assert code == 2
    line = _err_line(capsys)
    assert "joint6" in line and "--lock joint6=" in line
    assert not (out / "result.json").exists()


def test_explicit_lock_is_recorded_and_reused_by_predict(five: Path, tmp_path: Path,
                                                         capsys) -> None:
    out = tmp_path / "o"
    code = main(["run", str(five), "--out", str(out), "--methods", "ols", "--quiet",
                 "--no-plots", "--lock", "joint6=0.3"])
    assert code == 0, capsys.readouterr().err
    result = json.loads((out / "result.json").read_text())
    assert result["robot"]["joints"] == FIVE
    assert result["robot"]["locked"] == {"joint6": 0.3}  # RESULT_FORMAT: robot.locked
    # a reader predicting torque locks the same joint at the same value
    from ident import load_model
    from ident.result import locked_of

    assert dict(load_model(out / "result.json", "ols").robot.locked) == {"joint6": 0.3}
    assert locked_of({"robot": {"locked": [["joint6", 0.3]]}}) == {"joint6": 0.3}  # older files
    pred = tmp_path / "p.parquet"
    assert main(["predict", str(out / "result.json"), str(five), "--method", "ols",
                 "--out", str(pred)]) == 0
    assert len(pd.read_parquet(pred)) > 0
    capsys.readouterr()
    code = main(["predict", str(out / "result.json"), str(five), "--method", "ols",
                 "--out", str(tmp_path / "q.parquet"), "--lock", "joint6=0.1"])
    assert code == 2
    assert "locked at 0.3" in _err_line(capsys)


@pytest.mark.parametrize("flag", ["joint6", "joint6=nan", "=0.3", "joint6=inf"])
def test_bad_lock_flags_are_one_sentence(five: Path, tmp_path: Path, capsys, flag: str) -> None:
    code = main(["run", str(five), "--out", str(tmp_path / "o"), "--lock", flag])
    assert code == 2
    assert "--lock" in _err_line(capsys)


def test_python_api_locked_argument(five: Path, tmp_path: Path) -> None:
    from ident.errors import ModelError
    from ident.pipeline import run

    with pytest.raises(ModelError, match="joint6"):
        run(five, out_dir=tmp_path / "a", methods=("ols",), progress=False, plots=False)
    res = run(five, out_dir=tmp_path / "b", methods=("ols",), progress=False, plots=False,
              locked={"joint6": 0.0})
    assert res["robot"]["locked"] == {"joint6": 0.0}
