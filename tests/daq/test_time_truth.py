"""Time truth of daq sessions: ``t`` is the drives' latch time, so a late master (an
injected ``master_stall``) changes neither the time base nor the identified parameters."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from daq.config import load_config
from daq.recorder import Recording, RecordRequest, prepare

pytest.importorskip("drivers.sim.cell")

RATE = 200.0
STALL = "master_stall:at=400:every=400:ms=50"  # 50 ms every 2 s at 200 Hz


def _excitation(period_s: float = 4.0):
    """A rest-to-rest 5-harmonic Fourier trajectory about the RH06 rest pose, seeded."""
    from daq.traj.fourier import FourierTrajectory

    from .conftest import Q0

    rng = np.random.default_rng(7)
    harmonics = np.arange(1, 6)
    a = rng.uniform(-1, 1, (6, 5)) * 0.15 / harmonics
    b = rng.uniform(-1, 1, (6, 5)) * 0.15 / harmonics
    a[:, -1] -= a.sum(axis=1)  # q(0) = q0: sum a = 0
    b[:, -1] -= (b * harmonics).sum(axis=1) / 5  # dq(0) = 0: sum l b = 0
    return FourierTrajectory(2 * np.pi / period_s, a, b, Q0)


def _record(cell_dir: Path, out: Path, inject: tuple[str, ...] = ()) -> Path:
    from daq.traj.io import save_trajectory

    save_trajectory(_excitation(), cell_dir / "excite.traj.json")
    cfg = load_config(cell_dir / "cell.toml", env={}, overrides={"cell.rate_hz": RATE})
    req = RecordRequest(config=cfg, traj="excite", out=out, sim=True, inject=inject,
                        periods=2, rest_s=0.2)
    res = Recording(prepare(req)).run()
    assert res.stop_reason == "completed", res.stop_detail
    return out


def _wls(session: Path, out_dir: Path, cell_dir: Path) -> dict:
    from ident.pipeline import run

    result = run(session, robot_urdf=cell_dir / "rh06.urdf", out_dir=out_dir,
                 methods=("wls",), progress=False, plots=False, phase="trajectory")
    return dict(result["methods"]["wls"])


def test_master_stall_changes_neither_t_nor_the_identified_parameters(
        cell_dir: Path, tmp_path: Path) -> None:
    quiet = _record(cell_dir, tmp_path / "quiet.parquet")
    stalled = _record(cell_dir, tmp_path / "stalled.parquet", (STALL,))
    meta = json.loads(pq.read_schema(stalled).metadata[b"dynid"])
    timing = meta["timing"]
    assert timing["t_source"] == "drive_latch"
    assert timing["skipped_sync_slots"] >= 3 * 9  # every stall skipped ~10 slots
    assert timing["stamp_jitter_s"]["max"] < 1e-6  # t sits on the drives' SYNC grid
    frame = pq.read_table(stalled).to_pandas()
    assert np.max(np.diff(frame["t_master"])) > 0.05  # the master really was late
    a = _wls(quiet, tmp_path / "r_quiet", cell_dir)
    b = _wls(stalled, tmp_path / "r_stalled", cell_dir)
    base_a, base_b = np.array(a["base"]), np.array(b["base"])
    std = np.hypot(np.array(a["base_std"]), np.array(b["base_std"]))
    assert np.all(std > 0)
    worst = np.max(np.abs(base_a - base_b) / std)
    assert worst < 1.0, worst  # within their standard deviations
    ratio = np.array(b["train_rms"]) / np.array(a["train_rms"])
    assert np.all(ratio < 1.2), ratio
