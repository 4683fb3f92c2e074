"""Fourier series: analytic derivatives, rest conditions, periodicity."""

from __future__ import annotations

import numpy as np
import pytest

from daq.errors import TrajectoryError
from daq.traj.fourier import FourierTrajectory, rest_basis, rest_residual


def _random_rest_traj(rng: np.random.Generator, n: int = 6, order: int = 5) -> FourierTrajectory:
    na, nb = rest_basis(order)
    a = rng.normal(size=(n, order - 1)) @ na.T * 0.3
    b = rng.normal(size=(n, order - 1)) @ nb.T * 0.3
    return FourierTrajectory(2 * np.pi * 0.05, a, b, rng.normal(size=n))


def test_derivatives_match_finite_differences() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(3, 5)), rng.normal(size=(3, 5))
    traj = FourierTrajectory(0.7, a, b, [0.1, -0.2, 0.3])
    t = np.linspace(0.5, 8.0, 40)
    h = 1e-5
    _, dq, ddq = traj.sample(t)
    qp, dqp, _ = traj.sample(t + h)
    qm, dqm, _ = traj.sample(t - h)
    np.testing.assert_allclose(dq, (qp - qm) / (2 * h), atol=1e-7, rtol=1e-7)
    np.testing.assert_allclose(ddq, (dqp - dqm) / (2 * h), atol=1e-6, rtol=1e-6)
    # and the formula itself, for one joint and one time, by hand
    wf, a, b = traj.wf, traj.a[1], traj.b[1]
    tt = 1.3
    harm = np.arange(1, 6)
    w = wf * harm
    expect = -0.2 + np.sum(a / w * np.sin(w * tt) - b / w * np.cos(w * tt))
    assert traj.sample(np.array([tt]))[0][0, 1] == pytest.approx(expect, abs=1e-12)


def test_rest_basis_gives_rest_to_1e9_at_both_ends() -> None:
    rng = np.random.default_rng(2)
    for _ in range(5):
        traj = _random_rest_traj(rng).with_periods(2)
        _, dq, ddq = traj.sample(np.array([0.0, traj.period, traj.duration]))
        assert np.max(np.abs(dq)) < 1e-9
        assert np.max(np.abs(ddq)) < 1e-9
        r0, r1 = rest_residual(traj.a, traj.b, traj.wf)
        assert np.max(np.abs(r0)) < 1e-12 and np.max(np.abs(r1)) < 1e-12


def test_random_coefficients_are_not_at_rest() -> None:
    rng = np.random.default_rng(3)
    traj = FourierTrajectory(0.3, rng.normal(size=(2, 5)), rng.normal(size=(2, 5)), [0.0, 0.0])
    _, dq, _ = traj.sample(np.array([0.0]))
    assert np.max(np.abs(dq)) > 1e-3


def test_period_and_duration() -> None:
    traj = FourierTrajectory(2 * np.pi * 0.05, np.zeros((1, 5)), np.zeros((1, 5)), [0.0], periods=3)
    assert traj.period == pytest.approx(20.0)
    assert traj.duration == pytest.approx(60.0)
    rng = np.random.default_rng(4)
    tr = _random_rest_traj(rng)
    q_a = tr.with_periods(2).sample(np.array([1.0, 3.0]))[0]
    q_b = tr.with_periods(2).sample(np.array([1.0 + tr.period, 3.0 + tr.period]))[0]
    np.testing.assert_allclose(q_a, q_b, atol=1e-12)


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(TrajectoryError):
        FourierTrajectory(0.3, np.zeros((2, 5)), np.zeros((2, 4)), [0.0, 0.0])
    with pytest.raises(TrajectoryError):
        FourierTrajectory(-1.0, np.zeros((1, 5)), np.zeros((1, 5)), [0.0])
    with pytest.raises(TrajectoryError):
        FourierTrajectory(0.3, np.zeros((1, 5)), np.zeros((1, 5)), [0.0], periods=0)
