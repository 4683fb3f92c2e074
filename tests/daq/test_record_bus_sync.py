"""``daq record --sync-producer bus``: the SYNC from the bus's periodic sender, the loop
locked to its echo (drivers.cycle.echo_loop), end to end against the simulated cell."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from daq.cli import main
from daq.config import load_config
from daq.errors import ConfigError
from daq.recorder import truth_path

from .helpers import read_session_checked, session_meta
from .test_record_sim import _align_truth

pytest.importorskip("drivers.cell.drive_cell")
pytest.importorskip("drivers.sim.cell")

RATE = 200.0


def test_record_sim_with_the_sync_from_the_bus_and_a_late_master(cell_dir: Path,
                                                                   tmp_path: Path,
                                                                   capsys) -> None:
    """A 50 ms master stall (10 SYNC periods) in the trajectory: the session is
    contract-valid, one row per SYNC (``cycle`` without gaps), the rows of the stall carry
    the held setpoint, and the positions still match the simulator's truth SYNC by SYNC."""
    out = tmp_path / "s.parquet"
    dump = tmp_path / "bus.log"
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"), "--sim",
                 "--rate", str(RATE), "--rest", "0.3", "--out", str(out), "--no-progress",
                 "--sync-producer", "bus", "--candump", str(dump),
                 "--inject", "master_stall:at=300:every=0:ms=50"])
    assert code == 0, capsys.readouterr().err
    frame = read_session_checked(out)
    meta = session_meta(out)
    assert meta["stop_reason"] == "completed"  # no refused setpoint, no following error
    timing = meta["timing"]
    assert timing["sync_producer"] == "bus" and timing["t_source"] == "drive_latch"
    held = timing["held_setpoints"]
    assert held >= 8
    cycle = frame["cycle"].to_numpy()
    assert cycle[0] == 0 and np.all(np.diff(cycle) == 1)
    # every setpoint in its own row(s); a row where only some drives had the next one
    # yet counts as held too (its RPDOs straddled the SYNC)
    assert meta["n_cycles_planned"] + 8 <= len(frame) <= meta["n_cycles_planned"] + held
    assert meta["lost_cycles"] == 0  # every SYNC has its row
    q_cmd = frame[[f"q_cmd{i}" for i in range(1, 7)]].to_numpy()
    step = np.abs(np.diff(q_cmd, axis=0)).max(axis=1)
    # the stall: a stretch of rows holding the setpoint in the middle of the motion
    still = np.flatnonzero(step == 0.0)
    in_motion = still[(still > 250) & (still < 400)]
    assert len(in_motion) >= 8
    assert set(meta["phases"]) == {"approach", "trajectory", "rest"}
    truth = json.loads(truth_path(out).read_text())
    _align_truth(frame, truth)  # row k is the simulator's SYNC k + 1
    # the periodic SYNC frames are in the CAN log too (from their echoes)
    syncs = sum(1 for line in dump.read_text().splitlines() if " 080#" in line)
    assert syncs >= len(frame)


def test_sync_producer_setting_file_env_flag(cell_dir: Path) -> None:
    path = cell_dir / "cell.toml"
    assert load_config(path, env={}).sync_producer == "loop"
    assert load_config(path, env={"DYNID_SYNC_PRODUCER": "bus"}).sync_producer == "bus"
    flag = {"cell.sync_producer": "loop"}
    assert load_config(path, env={"DYNID_SYNC_PRODUCER": "bus"},
                       overrides=flag).sync_producer == "loop"
    text = path.read_text().replace("[cell]\n", "[cell]\nsync_producer = \"BUS\"\n", 1)
    path.write_text(text)
    assert load_config(path, env={}).sync_producer == "bus"
    with pytest.raises(ConfigError, match=r"cell.sync_producer' must be 'loop' or 'bus'"):
        load_config(path, env={"DYNID_SYNC_PRODUCER": "kernel"})


def test_record_refuses_the_bus_sync_on_a_bus_without_echo(cell_dir: Path, tmp_path: Path,
                                                            capsys) -> None:
    """slcan cannot echo the master's frames: one sentence, exit 2, nothing left behind."""
    out = tmp_path / "s.parquet"
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                 "--interface", "slcan", "--channel", "socket://127.0.0.1:9",
                 "--sync-producer", "bus", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "sync_producer 'bus' needs the echo" in err and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob("s.parquet*"))
