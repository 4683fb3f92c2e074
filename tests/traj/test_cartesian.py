"""Tool line and arc: IK result is really a line / an arc, refusals are clear."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from daq.errors import LimitViolation, TrajectoryError
from daq.limits import JointLimits
from daq.traj.cartesian import (
    ArcPath,
    IKSolver,
    LinePath,
    PathTiming,
    cartesian_trajectory,
    tracking_error,
)

SEED = np.radians([0.0, -80.0, -20.0, 0.0, 45.0, 0.0])


def _tool(robot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    solver = IKSolver(robot.model, robot.tcp_frame)
    poses = [solver.forward(qk) for qk in q]
    return np.array([m.translation for m in poses]), np.array([m.rotation for m in poses])


def test_home_pose_matches_the_fixture_readme(robot) -> None:  # type: ignore[no-untyped-def]
    pos, _ = _tool(robot, np.radians([[0.0, -90.0, 0.0, 0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(pos[0], [1.15, 0.0, 1.22], atol=1e-3)


def test_ik_solves_a_random_reachable_pose(robot) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(5)
    solver = IKSolver(robot.model, robot.tcp_frame)
    for _ in range(5):
        q_true = SEED + rng.uniform(-0.3, 0.3, 6)
        target = solver.forward(q_true)
        q = solver.solve(target, SEED)
        assert q is not None
        m = solver.forward(q)
        assert np.linalg.norm(m.translation - target.translation) < 1e-8
        assert np.linalg.norm(pin.log3(m.rotation.T @ target.rotation)) < 1e-8


def test_line_is_a_line(robot, table1: JointLimits) -> None:  # type: ignore[no-untyped-def]
    start = _tool(robot, SEED[None])[0][0]
    end = start + np.array([-0.1, 0.3, -0.15])
    traj = cartesian_trajectory(robot, LinePath(start, end), SEED, table1, speed=0.4, accel=2.0)
    np.testing.assert_allclose(traj.start_pose, SEED, atol=1e-9)
    t = np.linspace(0, traj.duration, 777)  # between the knots too
    pos, rot = _tool(robot, traj.sample(t)[0])
    u = (end - start) / np.linalg.norm(end - start)
    rel = pos - start
    along = rel @ u
    off_line = np.linalg.norm(rel - np.outer(along, u), axis=1)
    assert off_line.max() < 1e-4  # 0.1 mm
    assert along.min() > -1e-4 and along.max() < np.linalg.norm(end - start) + 1e-4
    r0 = rot[0]
    ang = [np.linalg.norm(pin.log3(r0.T @ r)) for r in rot]
    assert max(ang) < np.radians(0.01)
    np.testing.assert_allclose(pos[-1], end, atol=1e-4)
    # rest at both ends
    _, dq, ddq = traj.sample(np.array([0.0, traj.duration]))
    assert np.abs(dq).max() < 1e-9 and np.abs(ddq).max() < 1e-6
    pe, re = tracking_error(robot, traj)
    assert pe < 1e-4 and re < np.radians(0.01)


def test_arc_is_an_arc(robot, table1: JointLimits) -> None:  # type: ignore[no-untyped-def]
    start = _tool(robot, SEED[None])[0][0]
    centre = start + np.array([-0.15, 0.0, 0.0])
    path = ArcPath(centre, [0.0, 0.0, 1.0], start, np.radians(200.0))
    traj = cartesian_trajectory(robot, path, SEED, table1, speed=0.3, accel=1.0, legs=2)
    t = np.linspace(0, traj.duration, 1001)
    pos, rot = _tool(robot, traj.sample(t)[0])
    radius = np.linalg.norm(pos[:, :2] - centre[:2], axis=1)
    assert np.abs(radius - 0.15).max() < 1e-4
    assert np.abs(pos[:, 2] - centre[2]).max() < 1e-4
    ang = [np.linalg.norm(pin.log3(rot[0].T @ r)) for r in rot]
    assert max(ang) < np.radians(0.01)
    # the arc really sweeps 200°: the farthest point is opposite the start
    assert np.linalg.norm(pos - start, axis=1).max() == pytest.approx(0.30, abs=1e-3)
    # two legs: back at the start
    np.testing.assert_allclose(pos[-1], start, atol=1e-4)


def test_arc_through_three_points() -> None:
    c = np.array([0.5, 0.1, 0.8])
    pts = [c + 0.2 * np.array([np.cos(a), 0.0, np.sin(a)]) for a in (0.0, 1.0, 2.5)]
    arc = ArcPath.through(*pts)
    np.testing.assert_allclose(arc.centre, c, atol=1e-12)
    assert arc.radius == pytest.approx(0.2)
    assert abs(arc.angle) == pytest.approx(2.5)
    np.testing.assert_allclose(arc.position(np.array([1.0]))[0], pts[2], atol=1e-12)
    with pytest.raises(TrajectoryError, match="one line"):
        ArcPath.through([0, 0, 0], [1, 0, 0], [2, 0, 0])


def test_path_outside_the_workspace_is_refused(robot, table1: JointLimits) -> None:  # type: ignore[no-untyped-def]
    start = _tool(robot, SEED[None])[0][0]
    far = LinePath(start, start + np.array([1.5, 0.0, 0.0]))  # beyond the 1.4 m reach
    with pytest.raises(TrajectoryError, match=r"leaves the workspace|singularity"):
        cartesian_trajectory(robot, far, SEED, table1, speed=0.5, accel=2.0, rate_hz=50.0)


def test_too_fast_path_is_refused_by_the_limits(robot, table1: JointLimits) -> None:  # type: ignore[no-untyped-def]
    start = _tool(robot, SEED[None])[0][0]
    line = LinePath(start, start + np.array([0.0, 0.5, 0.0]))
    timing = PathTiming(0.4, 1)  # 0.5 m in 0.4 s
    with pytest.raises(LimitViolation) as info:
        cartesian_trajectory(robot, line, SEED, table1, timing=timing)
    msg = str(info.value)
    assert "joint" in msg and ("velocity" in msg or "acceleration" in msg)


def test_path_through_the_wrist_singularity_is_refused(robot, table1: JointLimits) -> None:  # type: ignore[no-untyped-def]
    seed = np.radians([0.0, -80.0, -20.0, 0.0, 1.0, 0.0])  # q5 = 1°: wrist nearly straight
    start = _tool(robot, seed[None])[0][0]
    line = LinePath(start, start + np.array([0.0, 0.05, 0.0]))
    with pytest.raises(TrajectoryError, match="singularity"):
        cartesian_trajectory(robot, line, seed, table1, speed=0.05, accel=0.5)
