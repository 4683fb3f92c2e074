"""Limit checks: margins, violations named, setpoint jumps."""

from __future__ import annotations

import numpy as np
import pytest

from daq.errors import LimitViolation, TrajectoryError
from daq.limits import JointLimits, check_setpoints, check_trajectory
from daq.traj.fourier import FourierTrajectory
from daq.traj.quintic import PointToPoint


def _limits() -> JointLimits:
    return JointLimits(
        ("j1", "j2"),
        q_min=np.radians([-90.0, -10.0]),
        q_max=np.radians([90.0, 170.0]),
        dq_max=np.radians([100.0, 100.0]),
        ddq_max=np.radians([200.0, 200.0]),
    )


def test_margins_of_a_known_move() -> None:
    lim = _limits()
    move = PointToPoint(np.radians([0.0, 80.0]), np.radians([45.0, 80.0]), 2.0)
    rep = check_trajectory(move, lim)
    # quintic: peak velocity 15/8 * 45° / 2 s, peak acceleration 10/sqrt(3) * 45° / 4 s^2
    assert rep.velocity_margin[0] == pytest.approx(1 - 15 / 8 * 45 / 2 / 100, abs=1e-4)
    assert rep.acceleration_margin[0] == pytest.approx(1 - 10 / np.sqrt(3) * 45 / 4 / 200, abs=1e-3)
    assert rep.position_margin[0] == pytest.approx(45 / 90, abs=1e-9)
    assert rep.position_margin[1] == pytest.approx(1.0, abs=1e-9)
    assert rep.velocity_margin[1] == pytest.approx(1.0)
    assert rep.ok
    rep.raise_if_violated()
    assert "j1" in rep.table() and "OK" in rep.table()


def test_with_margin_is_consistent_with_report_margins() -> None:
    lim = _limits()
    m = lim.with_margin(0.2)
    np.testing.assert_allclose(np.degrees(m.q_min), [-72.0, 8.0])
    np.testing.assert_allclose(np.degrees(m.q_max), [72.0, 152.0])
    np.testing.assert_allclose(np.degrees(m.dq_max), [80.0, 80.0])
    move = PointToPoint(np.radians([0.0, 80.0]), np.radians([75.0, 80.0]), 10.0)
    rep = check_trajectory(move, lim, margin=0.2)
    assert not rep.ok  # 75° is beyond the shrunk 72°
    name, quantity, margin = rep.worst()
    assert (name, quantity) == ("j1", "position")
    assert margin == pytest.approx(15 / 90, abs=1e-6)
    assert check_trajectory(move, lim, margin=0.1).ok


def test_velocity_violation_is_refused_with_joint_quantity_value_and_limit() -> None:
    lim = _limits()
    fast = PointToPoint(np.radians([0.0, 80.0]), np.radians([0.0, 150.0]), 0.5)
    rep = check_trajectory(fast, lim)
    assert not rep.ok
    with pytest.raises(LimitViolation) as info:
        rep.raise_if_violated()
    msg = str(info.value)
    assert "j2" in msg and ("velocity" in msg or "acceleration" in msg)
    assert "100.00°/s" in msg or "200.00°/s²" in msg
    assert isinstance(info.value, TrajectoryError)


def test_acceleration_only_violation() -> None:
    lim = JointLimits(("j",), [-10.0], [10.0], [100.0], [1.0])
    wf = 2.0
    # ddq amplitude wf * 1 * b = 2 > 1, dq amplitude b = 1 < 100
    traj = FourierTrajectory(wf, [[0.0]], [[1.0]], [0.0])
    rep = check_trajectory(traj, lim)
    assert rep.worst()[1] == "acceleration"
    assert rep.acceleration_margin[0] == pytest.approx(-1.0, abs=1e-6)
    with pytest.raises(LimitViolation, match="acceleration"):
        rep.raise_if_violated()


def test_check_trajectory_samples_densely() -> None:
    # a narrow velocity peak between coarse samples must be seen
    lim = JointLimits(("j",), [-10.0], [10.0], [1.0], [1e6])
    traj = FourierTrajectory(2 * np.pi, [[0.0] * 49 + [1.02]], [[0.0] * 50], [0.0])
    assert not check_trajectory(traj, lim, rate_hz=10.0).ok


def test_check_setpoints_catches_a_jump() -> None:
    lim = _limits()
    dt = 0.005
    t = np.arange(400) * dt
    q = np.c_[0.2 * np.sin(t), np.full_like(t, 1.0)]
    check_setpoints(q, dt, lim)
    q[200, 0] += np.radians(2.0)  # 2° in 5 ms = 400°/s
    with pytest.raises(LimitViolation) as info:
        check_setpoints(q, dt, lim)
    assert "j1" in str(info.value)
    assert "velocity" in str(info.value) or "acceleration" in str(info.value)


def test_check_setpoints_position_and_nan() -> None:
    lim = _limits()
    q = np.tile(np.radians([0.0, 100.0]), (5, 1))
    q[:, 1] = np.radians(171.0)
    with pytest.raises(LimitViolation, match="j2 position"):
        check_setpoints(q, 0.01, lim)
    q[:, 1] = 1.0
    q[3, 0] = np.nan
    with pytest.raises(LimitViolation, match="not finite"):
        check_setpoints(q, 0.01, lim)
    with pytest.raises(LimitViolation):
        check_setpoints(np.zeros((5, 3)), 0.01, lim)


def test_bad_limits_are_refused() -> None:
    with pytest.raises(TrajectoryError):
        JointLimits(("a",), [1.0], [0.0], [1.0], [1.0])
    with pytest.raises(TrajectoryError):
        JointLimits(("a", "b"), [0.0], [1.0], [1.0], [1.0])
    with pytest.raises(TrajectoryError):
        _limits().with_margin(1.5)


def test_check_trajectory_samples_every_period_densely() -> None:
    # a velocity spike of the 60th harmonic of a 3-period series, checked at a low rate:
    # 2000 points in all would alias it, 2000 per period resolves it
    lim = JointLimits(("j",), [-10.0], [10.0], [1.0], [1e6])
    a = [[0.0] * 59 + [1.01]]
    traj = FourierTrajectory(2 * np.pi, a, [[0.0] * 60], [0.0], periods=3)
    rep = check_trajectory(traj, lim, rate_hz=1.0)
    assert not rep.ok
    assert rep.velocity_margin[0] == pytest.approx(-0.01, abs=2e-3)
    np.testing.assert_allclose(rep.q_lowest, -rep.q_highest, atol=1e-3)
