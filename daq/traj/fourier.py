"""Finite Fourier series excitation trajectories (Swevers; the paper's fifth order).

For joint i and harmonics l = 1..L with base angular frequency ``wf`` (rad/s)::

    q_i(t)   = q0_i + sum_l [ a_il/(wf l) sin(wf l t) - b_il/(wf l) cos(wf l t) ]
    dq_i(t)  =        sum_l [ a_il cos(wf l t) + b_il sin(wf l t) ]
    ddq_i(t) =        sum_l wf l [ -a_il sin(wf l t) + b_il cos(wf l t) ]

The series is periodic with ``T = 2 pi / wf``; it is at rest (``dq = ddq = 0``)
at ``t = 0`` and at every multiple of ``T`` exactly when, for every joint,
``sum_l a_il = 0`` and ``sum_l l b_il = 0``. :func:`rest_basis` gives orthonormal
bases of these null spaces so that an optimiser can enforce rest exactly.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import null_space

from daq.errors import TrajectoryError
from daq.traj.base import FORMAT, Trajectory, as_times

__all__ = ["FourierTrajectory", "fourier_basis", "rest_basis", "rest_residual"]


def fourier_basis(
    t: np.ndarray, wf: float, order: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matrices ``Bq, Bdq, Bddq`` (N, 2L) with ``q_i(t) - q0_i = Bq @ [a_i, b_i]`` etc.

    ``t`` (N,) s, ``wf`` rad/s, ``order`` L; the coefficient vector of joint i is
    ``[a_i1..a_iL, b_i1..b_iL]``.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    harm = np.arange(1, order + 1, dtype=float)
    w = wf * harm  # (L,)
    ang = np.outer(t, w)  # (N, L)
    s, c = np.sin(ang), np.cos(ang)
    bq = np.hstack([s / w, -c / w])
    bdq = np.hstack([c, s])
    bddq = np.hstack([-s * w, c * w])
    return bq, bdq, bddq


def rest_basis(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases ``(Na, Nb)`` each (L, L-1) of the rest conditions.

    ``a = Na @ alpha`` satisfies ``sum_l a_l = 0`` (dq(0) = 0) and ``b = Nb @ beta``
    satisfies ``sum_l l b_l = 0`` (ddq(0) = 0) for any ``alpha, beta`` (L-1,).
    """
    if order < 2:
        raise TrajectoryError(f"a rest-to-rest Fourier series needs order >= 2, got {order}.")
    harm = np.arange(1, order + 1, dtype=float)
    na = null_space(np.ones((1, order)))
    nb = null_space(harm[None, :])
    return na, nb


def rest_residual(a: np.ndarray, b: np.ndarray, wf: float) -> tuple[np.ndarray, np.ndarray]:
    """``(dq(0), ddq(0))`` (n,) of coefficients ``a, b`` (n, L): zero for a rest-to-rest series."""
    harm = np.arange(1, a.shape[1] + 1, dtype=float)
    return a.sum(axis=1), wf * (b * harm).sum(axis=1)


class FourierTrajectory(Trajectory):
    """``FourierTrajectory(wf, a (n, L), b (n, L), q0 (n,), periods=1)``; see the module doc."""

    kind = "fourier"

    def __init__(
        self,
        wf: float,
        a: np.ndarray,
        b: np.ndarray,
        q0: np.ndarray,
        periods: int = 1,
    ) -> None:
        a = np.array(a, dtype=float)
        b = np.array(b, dtype=float)
        q0 = np.array(q0, dtype=float).reshape(-1)
        if not (np.isfinite(wf) and wf > 0):
            raise TrajectoryError(f"Fourier base angular frequency must be positive, got {wf}.")
        if a.ndim != 2 or a.shape != b.shape or a.shape[0] != q0.size:
            raise TrajectoryError(
                f"Fourier coefficients a {a.shape}, b {b.shape} and offsets q0 {q0.shape} "
                "do not agree (expected a, b (n, L) and q0 (n,))."
            )
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.isfinite(q0))):
            raise TrajectoryError("Fourier coefficients and offsets must be finite.")
        if int(periods) != periods or periods < 1:
            raise TrajectoryError(f"number of periods must be a positive integer, got {periods}.")
        for arr in (a, b, q0):
            arr.setflags(write=False)
        self.wf = float(wf)
        self.a, self.b, self.q0 = a, b, q0
        self.periods = int(periods)

    @property
    def order(self) -> int:
        return int(self.a.shape[1])

    @property
    def period(self) -> float:
        """One period ``2 pi / wf`` in s."""
        return 2.0 * np.pi / self.wf

    @property
    def duration(self) -> float:
        return self.periods * self.period

    @property
    def n_joints(self) -> int:
        return int(self.q0.size)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tt = as_times(t, self.duration)
        bq, bdq, bddq = fourier_basis(tt, self.wf, self.order)
        coef = np.hstack([self.a, self.b]).T  # (2L, n)
        return self.q0 + bq @ coef, bdq @ coef, bddq @ coef

    def scaled(self, factor: float) -> FourierTrajectory:
        """Same offsets, coefficients times ``factor``: positions about ``q0``, dq and ddq scale."""
        return FourierTrajectory(self.wf, self.a * factor, self.b * factor, self.q0, self.periods)

    def with_periods(self, periods: int) -> FourierTrajectory:
        return FourierTrajectory(self.wf, self.a, self.b, self.q0, periods)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "kind": self.kind,
            "order": self.order,
            "wf": self.wf,
            "freq_hz": self.wf / (2.0 * np.pi),
            "periods": self.periods,
            "a": self.a.tolist(),
            "b": self.b.tolist(),
            "q0": self.q0.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FourierTrajectory:
        traj = cls(float(d["wf"]), d["a"], d["b"], d["q0"], int(d.get("periods", 1)))
        if "order" in d and int(d["order"]) != traj.order:
            raise TrajectoryError(
                f"Fourier 'order' is {d['order']} but the coefficients have {traj.order} harmonics."
            )
        return traj
