"""A worker killed, a run killed, a bad session: nothing partial, nothing twice, the rest done."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from ident.cli import main as ident_main

from .conftest import copy_sessions

N = 8


def _results(out: Path) -> set[str]:
    return {f.stem for f in (out / "results").glob("*.json")} if (out / "results").is_dir() \
        else set()


def _check_results(out: Path) -> None:
    from ident.result import read_result

    for f in (out / "results").glob("*.json"):
        assert read_result(f)["fleet"]["key"] == f.stem


def test_worker_killed_mid_run_loses_nothing_and_writes_nothing_twice(
        sim_sessions: Path, cluster, tmp_path: Path) -> None:
    from ident.fleet.keys import expand
    from ident.fleet.run import run_fleet
    from ident.fleet.settings import FleetSettings

    sessions = copy_sessions(sim_sessions, tmp_path / "s", N)
    killed: list[int] = []

    def kill_one(rec: dict) -> None:
        if not killed:  # both workers are busy with the next sessions now
            pid = next(p for p in cluster.worker_pids().values() if p != rec["pid"])
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    out = tmp_path / "FLEET"
    run = run_fleet(expand(sessions), out, FleetSettings(), cluster, on_record=kill_one)
    assert killed
    assert run.identified == N and not run.failures and run.refused == 0
    assert len(_results(out)) == N and not list(out.rglob("*.tmp"))
    _check_results(out)
    assert len(pd.read_parquet(out / "fleet.parquet")) == N


def test_killed_run_resumes_with_only_the_missing_sessions(
        sim_sessions: Path, cluster, tmp_path: Path) -> None:
    from ident.fleet.keys import expand
    from ident.fleet.run import run_fleet
    from ident.fleet.settings import FleetSettings

    sessions = copy_sessions(sim_sessions, tmp_path / "s", N)
    out = tmp_path / "FLEET"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ident.cli", "fleet", "run", str(tmp_path / "s"), "--out",
         str(out), "--serial", "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while len(_results(out)) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
        err = proc.stderr.read() if proc.stderr else b""
    before = _results(out)
    assert 2 <= len(before) < N, err
    _check_results(out)  # whatever is there is whole
    run = run_fleet(expand(sessions), out, FleetSettings(), cluster)
    assert run.skipped == len(before) and run.identified == N - len(before)
    assert not set(run.written) & before and run.refused == 0
    assert len(_results(out)) == N and not list(out.rglob("*.tmp"))


def _bad_files(folder: Path, good: Path) -> list[Path]:
    garbage = folder / "garbage.parquet"
    garbage.write_bytes(b"this is not a parquet file\n" * 10)
    frame = pd.read_parquet(good).drop(columns=["tau3"])
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = table.replace_schema_metadata(pq.read_schema(good).metadata)
    no_tau = folder / "no_tau3.parquet"
    pq.write_table(table, no_tau)
    return [garbage, no_tau]


def test_a_bad_session_is_one_sentence_and_stops_no_other(
        sim_sessions: Path, cluster, tmp_path: Path) -> None:
    from ident.fleet.keys import expand
    from ident.fleet.run import run_fleet
    from ident.fleet.settings import FleetSettings
    from ident.fleet.store import FleetStore

    good = copy_sessions(sim_sessions, tmp_path / "s", 3)
    bad = _bad_files(tmp_path / "s", good[0])
    out = tmp_path / "FLEET"
    run = run_fleet(expand([tmp_path / "s"]), out, FleetSettings(), cluster)
    assert run.identified == 3 and len(run.failures) == 2
    for f in run.failures:
        assert f["kind"] == "input" and f["sentence"].count(".") >= 1
        assert "\n" not in f["sentence"] and "Traceback" not in f["sentence"]
    by_file = {Path(f["session"]).name: f["sentence"] for f in run.failures}
    assert set(by_file) == {p.name for p in bad}
    assert "tau3" in by_file["no_tau3.parquet"]
    assert len(list(FleetStore(out).iter_failures())) == 2
    assert len(pd.read_parquet(out / "fleet.parquet")) == 3


def test_cli_reports_each_bad_session_and_exits_2(sim_sessions: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    good = copy_sessions(sim_sessions, tmp_path / "s", 1)
    _bad_files(tmp_path / "s", good[0])
    out = tmp_path / "FLEET"
    assert ident_main(["fleet", "run", str(tmp_path / "s"), "--out", str(out), "--serial"]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("ident fleet: ") for line in lines)
    assert "3 session(s): 1 identified, 0 already" in cap.out
    # the rerun tries the bad ones again, the good one is not redone
    assert ident_main(["fleet", "run", str(tmp_path / "s"), "--out", str(out), "--serial",
                       "--json"]) == 2
    assert '"identified": 0' in capsys.readouterr().out
