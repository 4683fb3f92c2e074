"""``--json`` of ``daq traj check`` on a violation and of the ``daq record`` summary: the
figures of the table / closing sentence, parsed back and compared with the session."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from daq.cli import main

from .helpers import session_meta


def test_traj_check_json_on_a_violation_still_exits_2(cell_dir: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["traj", "check", "wild", "--config", str(cell_dir / "cell.toml"), "--json"])
    captured = capsys.readouterr()
    assert code == 2
    data = json.loads(captured.out)
    assert data["ok"] is False and data["worst"]["margin_pct"] < 0
    assert captured.err.count("\n") == 1 and "wild" in captured.err


def test_record_json_summary_matches_the_session(cell_dir: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s.parquet"
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"), "--sim",
                 "--rate", "100", "--rest", "0.2", "--out", str(out), "--json", "-q"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    data = json.loads(captured.out)  # stdout holds the JSON and nothing else
    meta = session_meta(out)
    assert data["ok"] is True and data["out"] == str(out)
    assert data["samples"] == pq.ParquetFile(out).metadata.num_rows > 0
    assert data["stop_reason"] == meta["stop_reason"] == "completed"
    # the recorder counts both missing cycles and SYNC slots the master skipped
    # cycle is the SYNC grid's slot: its gaps are the cycles lost and the slots skipped
    assert data["lost_cycles"] == meta["lost_cycles"] >= meta["skipped_sync_slots"]
    assert data["invalid_rows"] == meta["invalid_rows"]
    assert data["sentence"] == f"{out}: {data['samples']} samples recorded."
