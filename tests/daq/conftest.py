"""Fixtures of the daq tests: a private copy of the RH06 cell with short trajectories."""

from __future__ import annotations

import itertools
import shutil
from pathlib import Path

import numpy as np
import pytest

from .helpers import FIXTURES

_channels = itertools.count()

#: near the middle of every RH06 joint range, where a simulated robot starts
#: (daq.recorder.sim_rest_pose), so the approach is short
Q0 = np.array([0.0, -1.5708, -0.6109, 0.0, 0.0, 0.0])


def short_fourier(scale: float = 1.0, period_s: float = 2.0):
    """A rest-to-rest 2-harmonic Fourier trajectory about ``Q0`` (sum a = 0, sum l b = 0)."""
    from daq.traj.fourier import FourierTrajectory

    wf = 2 * np.pi / period_s
    a = scale * np.tile([0.2, -0.2], (6, 1))
    b = scale * np.tile([0.1, -0.05], (6, 1))
    return FourierTrajectory(wf, a, b, Q0)


@pytest.fixture()
def cell_dir(tmp_path: Path, monkeypatch) -> Path:
    """tmp folder with cell.toml (virtual channel unique per test), URDF, EDS, truth, and
    trajectories ``short`` (2 s) and ``wild`` (beyond the velocity limits)."""
    from daq.traj.io import save_trajectory

    d = tmp_path / "cell"
    d.mkdir()
    for f in FIXTURES.iterdir():
        if f.is_file():
            shutil.copy(f, d / f.name)
    if not (d / "true_params.toml").exists():  # until the fixture lands: some friction
        (d / "true_params.toml").write_text(
            "".join(f"[joints.joint{i}]\nIm = 0.05\nfc = 1.0\nfv = 0.5\n" for i in range(1, 7))
        )
    text = (FIXTURES / "cell.toml").read_text()
    text = text.replace('channel = "dynid-cell"', f'channel = "dynid-test-{next(_channels)}"')
    # patient drives and master: a loaded test machine's pauses are no lost heartbeat (the
    # tests of a lost one stop the heartbeat outright)
    text = text.replace("heartbeat_timeout_ms = 200", "heartbeat_timeout_ms = 1500")
    text = text.replace("consumer_time_ms = 250", "consumer_time_ms = 2000")
    (d / "cell.toml").write_text(text)
    # a drive silent for 10 cycles (50 ms at 200 Hz) ends a run on the cell PC; a loaded
    # test machine starves the simulator that long, so in-process recordings here allow 60
    from drivers.cycle.loop import SyncLoop

    monkeypatch.setattr(SyncLoop, "MAX_MISSING_CYCLES", 60)
    save_trajectory(short_fourier(), d / "short.traj.json")
    save_trajectory(short_fourier(scale=40.0), d / "wild.traj.json")
    return d
