"""``ident fleet run`` end to end on a local cluster: every session once, reruns skip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from .conftest import DAYS, ROBOTS


def test_every_session_has_one_valid_result(identified, sim_sessions: Path) -> None:
    from ident.fleet.store import FleetStore
    from ident.result import read_result

    out, run = identified
    n = ROBOTS * DAYS
    assert run.sessions == n and run.identified == n and not run.failures
    assert run.runner.startswith("dask (local cluster, 2 worker")
    files = sorted((out / "results").glob("*.json"))
    assert len(files) == n and not list(out.rglob("*.tmp"))
    for f in files:
        res = read_result(f)
        assert f.stem == res["fleet"]["key"]
        assert f.stem.startswith(res["session"]["sha256"] + "-")
    assert FleetStore(out).done_keys() == {f.stem for f in files}
    assert len(run.worker_memory_mb) == 2


def test_table_holds_identity_time_and_key_figures(identified, sim_sessions: Path) -> None:
    out, _ = identified
    table = pd.read_parquet(out / "fleet.parquet")
    assert len(table) == ROBOTS * DAYS and set(table["method"]) == {"wls"}
    assert sorted(set(table["robot_id"])) == [f"RH06-{r:04d}" for r in range(1, ROBOTS + 1)]
    assert set(table["robot_cell"]) == {f"cell-{r:02d}" for r in range(1, ROBOTS + 1)}
    assert str(table["time"].dtype).startswith("datetime64") and set(table["time_source"]) == {
        "created"}
    for col in ("fc.joint2", "fc_std.joint2", "fv.joint6", "Im.joint3", "Im_std.joint3",
                "train_rms.joint1", "base", "base_std", "base_names", "warnings",
                "condition_number"):
        assert col in table.columns, col
    assert table["Im_std.joint1"].isna().all()  # joint 1's Im only in a combination
    assert (table["fc_std.joint2"] > 0).all()
    # the estimates are the robot's own truth: robot 1 (steady), friction of every joint
    truth = json.loads((sim_sessions / "fleet_truth.json").read_text())["robots"][0]["truth"]
    r1 = table[table["robot_id"] == "RH06-0001"]
    for j in ("joint1", "joint2", "joint3"):
        for term in ("fc", "fv"):
            est = r1[f"{term}.{j}"].to_numpy()
            assert np.median(est) == pytest.approx(truth[j][term], rel=0.03), (j, term)
    assert r1["Im.joint3"].median() == pytest.approx(truth["joint3"]["Im"], rel=0.05)


def test_rerun_identifies_nothing_new(identified, sim_sessions: Path, cluster) -> None:
    from ident.fleet.keys import expand
    from ident.fleet.run import run_fleet
    from ident.fleet.settings import FleetSettings

    out, _ = identified
    before = {f.name: f.stat().st_mtime_ns for f in (out / "results").iterdir()}
    again = run_fleet(expand([sim_sessions]), out, FleetSettings(), cluster)
    assert again.identified == 0 and again.skipped == ROBOTS * DAYS and not again.failures
    assert {f.name: f.stat().st_mtime_ns for f in (out / "results").iterdir()} == before


def test_other_settings_are_other_results(sim_sessions: Path, tmp_path: Path) -> None:
    from ident.fleet.keys import expand
    from ident.fleet.run import run_fleet
    from ident.fleet.runners import SerialRunner
    from ident.fleet.settings import FleetSettings

    one = expand([sim_sessions / "RH06-0001"])[:1]
    with SerialRunner() as serial:
        first = run_fleet(one, tmp_path, FleetSettings(), serial)
        other = run_fleet(one, tmp_path, FleetSettings(friction="sign"), serial)
        same = run_fleet(one, tmp_path, FleetSettings(friction="sign"), serial)
    assert first.identified == other.identified == 1 and same.skipped == 1
    (a,), (b,) = first.written, other.written
    assert a.split("-")[0] == b.split("-")[0] and a != b
    assert len(list((tmp_path / "settings").glob("*.json"))) == 2
    assert len(pd.read_parquet(tmp_path / "fleet.parquet")) == 2
    (tmp_path / "fleet.parquet").unlink()  # a lost table is rebuilt from the results
    with SerialRunner() as serial:
        assert run_fleet(one, tmp_path, FleetSettings(), serial).skipped == 1
    table = pd.read_parquet(tmp_path / "fleet.parquet")
    assert sorted(table["key"]) == sorted([a, b])
