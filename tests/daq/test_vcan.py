"""daq record over a real SocketCAN interface (vcan0), skipped where there is none."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from daq.config import load_config
from daq.recorder import Recording, RecordRequest, prepare, sim_rest_pose
from daq.sim_serve import make_sim_cell
from drivers.spec import BusSpec

from .helpers import read_session_checked, session_meta

pytestmark = pytest.mark.vcan


def test_record_on_vcan0(cell_dir: Path, tmp_path: Path) -> None:
    if not os.path.exists("/sys/class/net/vcan0"):
        pytest.skip("no vcan0 interface here")
    cfg = load_config(cell_dir / "cell.toml", env={},
                      overrides={"bus.interface": "socketcan", "bus.channel": "vcan0",
                                 "cell.rate_hz": 200})
    plan = prepare(RecordRequest(config=cfg, traj="short", out=tmp_path / "v.parquet",
                                 rest_s=0.2))
    q0 = sim_rest_pose(plan.limits.with_margin(cfg.margin))
    with make_sim_cell(cfg, BusSpec("socketcan", "vcan0"), q0=q0):
        res = Recording(plan).run()
    assert res.ok, res.sentence()
    assert session_meta(res.out)["bus"]["channel"] == "vcan0"
    assert len(read_session_checked(res.out)) == res.rows
