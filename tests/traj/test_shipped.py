"""The trajectories shipped in fixtures/rh06 resolve by name, pass Table 1, round-trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from daq.limits import JointLimits, check_trajectory
from daq.traj.cartesian import tracking_error
from daq.traj.fourier import FourierTrajectory
from daq.traj.io import load_trajectory, save_trajectory
from daq.traj.sampled import SampledTrajectory

from .conftest import FIXTURES

NAMES = ("fourier5", "fourier5_val", "line", "arc")


@pytest.mark.parametrize("name", NAMES)
def test_shipped_trajectory_passes_table1_and_round_trips(
    name: str, table1: JointLimits, tmp_path: Path
) -> None:
    traj = load_trajectory(name)  # default search folder: fixtures/rh06
    rep = check_trajectory(traj, table1, margin=0.05, rate_hz=1000.0)
    assert rep.ok, rep.table()
    _, dq, ddq = traj.sample(np.array([0.0, traj.duration]))
    assert np.abs(dq).max() < 1e-9 and np.abs(ddq).max() < 1e-6
    extra = {k: v for k, v in json.loads((FIXTURES / f"{name}.traj.json").read_text()).items()
             if k not in traj.to_dict()}
    out = tmp_path / f"{name}.traj.json"
    save_trajectory(traj, out, extra)
    back = load_trajectory(out)
    t = np.linspace(0, traj.duration, 313)
    for x, y in zip(traj.sample(t), back.sample(t), strict=True):
        np.testing.assert_array_equal(x, y)
    assert json.loads(out.read_text()) == json.loads((FIXTURES / f"{name}.traj.json").read_text())


def test_shipped_excitations_are_designed_fourier_series(robot) -> None:  # type: ignore[no-untyped-def]
    a = load_trajectory("fourier5")
    b = load_trajectory("fourier5_val")
    assert isinstance(a, FourierTrajectory) and isinstance(b, FourierTrajectory)
    assert a.order == 5 and a.period == pytest.approx(20.0)
    assert not np.allclose(a.a, b.a)
    meta = json.loads((FIXTURES / "fourier5.traj.json").read_text())
    assert meta["robot"]["urdf_sha256"] == robot.urdf_sha256
    assert meta["achieved"]["cond"] < 200.0
    assert meta["command"].startswith("daq traj design")


@pytest.mark.parametrize("name", ("line", "arc"))
def test_shipped_paths_follow_their_tool_path(name: str, robot) -> None:  # type: ignore[no-untyped-def]
    traj = load_trajectory(name)
    assert isinstance(traj, SampledTrajectory)
    pos_err, rot_err = tracking_error(robot, traj, rate_hz=500.0)
    assert pos_err < 1e-4 and rot_err < np.radians(0.01)
    assert traj.meta["path"]["kind"] == name
