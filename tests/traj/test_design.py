"""Excitation design: deterministic, at rest, feasible, better than its start."""

from __future__ import annotations

import numpy as np
import pytest

from daq.errors import TrajectoryError
from daq.limits import JointLimits, check_trajectory
from daq.traj.design import DesignProblem, design_excitation


@pytest.fixture(scope="module")
def reduce(robot):  # type: ignore[no-untyped-def]
    from ident.model.base import compute_base

    return compute_base(robot).reduce


def _problem(robot, limits, reduce, **kw) -> DesignProblem:  # type: ignore[no-untyped-def]
    opts = {"order": 5, "margin": 0.1, "n_obj": 24, "n_con": 40, "n_ws": 60, "reduce": reduce}
    opts.update(kw)
    return DesignProblem(robot, limits, **opts)


def test_design_is_deterministic_and_improves(robot, table1: JointLimits, reduce) -> None:  # type: ignore[no-untyped-def]
    runs = []
    for _ in range(2):
        prob = _problem(robot, table1, reduce)
        runs.append(design_excitation(prob, starts=1, seed=7, maxiter=15, rate_hz=100.0))
    a, b = (r.trajectory for r in runs)
    np.testing.assert_array_equal(a.a, b.a)
    np.testing.assert_array_equal(a.b, b.b)
    np.testing.assert_array_equal(a.q0, b.q0)
    res = runs[0]
    assert res.final_values[0] < res.start_values[0] - 0.1  # log cond went down
    other = design_excitation(_problem(robot, table1, reduce), starts=1, seed=8, maxiter=2,
                              rate_hz=100.0)
    assert not np.array_equal(other.trajectory.a, a.a)


def test_designed_trajectory_is_at_rest_and_within_limits(  # type: ignore[no-untyped-def]
    robot, table1: JointLimits, reduce
) -> None:
    prob = _problem(robot, table1, reduce, floor=0.3)
    res = design_excitation(prob, starts=1, seed=3, maxiter=8, periods=2, rate_hz=200.0)
    traj = res.trajectory
    assert traj.periods == 2
    _, dq, ddq = traj.sample(np.array([0.0, traj.period, traj.duration]))
    assert np.abs(dq).max() < 1e-9 and np.abs(ddq).max() < 1e-9
    assert check_trajectory(traj, table1, margin=0.1, rate_hz=200.0).ok
    t = traj.times(50.0)
    tool = prob.tool_positions(traj.sample(t)[0])
    assert tool[:, 2].min() >= 0.3
    assert np.hypot(tool[:, 0], tool[:, 1]).min() >= 0.3
    assert np.isfinite(res.design_grid.cond) and res.design_grid.cond >= 1.0
    assert res.dense.cond == pytest.approx(res.design_grid.cond, rel=0.5)


def test_logdet_criterion_runs(robot, table1: JointLimits, reduce) -> None:  # type: ignore[no-untyped-def]
    prob = _problem(robot, table1, reduce, criterion="logdet")
    res = design_excitation(prob, starts=1, seed=0, maxiter=4, rate_hz=100.0)
    assert res.final_values[0] <= res.start_values[0] + 1e-9
    assert res.report()["criterion"] == "logdet"


def test_workspace_jacobian_matches_finite_differences(robot, table1: JointLimits, reduce) -> None:  # type: ignore[no-untyped-def]
    prob = _problem(robot, table1, reduce, n_ws=8, workspace_buffer=0.0)
    x = prob.random_start(np.random.default_rng(1))
    jac = prob.workspace_jac(x)
    assert jac.shape == (16, prob.nvar)  # floor and keep-out rows
    h = 1e-6
    for i in (0, 3, 10, 30):
        e = np.zeros_like(x)
        e[i] = h
        fd = (prob.workspace_fun(x + e) - prob.workspace_fun(x - e)) / (2 * h)
        np.testing.assert_allclose(jac[:, i], fd, atol=1e-6)


def test_impossible_floor_is_refused(robot, table1: JointLimits, reduce) -> None:  # type: ignore[no-untyped-def]
    prob = _problem(robot, table1, reduce, floor=5.0)
    with pytest.raises(TrajectoryError, match="no feasible"):
        design_excitation(prob, starts=1, seed=0, maxiter=2)


def test_bad_criterion(robot, table1: JointLimits, reduce) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(TrajectoryError, match="criterion"):
        _problem(robot, table1, reduce, criterion="trace")


def test_design_works_for_another_joint_count() -> None:
    # not the fixture's six joints: the first three of the RH06, wrist locked
    from daq.limits import limits_for
    from ident.model.robot import load_robot

    from .conftest import FIXTURES

    small = load_robot(FIXTURES / "rh06.urdf", joints=["joint1", "joint2", "joint3"],
                       locked_q={"joint5": 0.7})
    lim = limits_for(small, np.radians([135.0, 135.0, 200.0]))
    prob = DesignProblem(small, lim, order=4, n_obj=20, n_con=30, margin=0.1)
    assert prob.nvar == 3 * 7
    res = design_excitation(prob, starts=1, seed=0, maxiter=5, rate_hz=100.0)
    traj = res.trajectory
    assert traj.n_joints == 3 and traj.order == 4
    assert check_trajectory(traj, lim, margin=0.1).ok
    _, dq, ddq = traj.sample(np.array([0.0, traj.duration]))
    assert np.abs(dq).max() < 1e-9 and np.abs(ddq).max() < 1e-9
