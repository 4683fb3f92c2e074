"""Streaming least-squares data: per-joint QR factors whose size does not grow with the session.

For joint ``j`` with base regressor rows ``Phi_j`` (``rows_j × r``) and measured
torques ``y_j``, :class:`LSQBuilder` keeps the economic QR factor ``R_j`` (``r × r``,
upper triangular), ``z_j = Q_j^T y_j`` and the residual ``rss0_j`` no ``beta`` can
explain, so that for every ``beta``::

    ||y_j - Phi_j beta||^2 == ||z_j - R_j beta||^2 + rss0_j

Chunks are merged by re-factoring ``[R_j; Phi_chunk]`` (TSQR), so memory is
``O(n r^2)`` whatever the session length. Rows where the torque or any regressor
entry of that joint is not finite (invalid samples) are skipped for that joint
only; ``rows`` counts the rows used per joint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg


@dataclass(frozen=True)
class JointLSQ:
    """Sufficient statistics of the per-joint least-squares problems.

    Attributes:
        R: ``(n, r, r)`` upper-triangular factor of each joint's base regressor rows.
        z: ``(n, r)`` ``Q_j^T y_j`` (N·m).
        rss0: ``(n,)`` residual sum of squares outside the column space (N·m)².
        rows: ``(n,)`` number of samples used per joint.
    """

    R: np.ndarray
    z: np.ndarray
    rss0: np.ndarray
    rows: np.ndarray

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.R.shape[0])

    @property
    def r(self) -> int:
        """Number of base parameters."""
        return int(self.R.shape[1])

    def residual_ss(self, beta: np.ndarray) -> np.ndarray:
        """``||y_j - Phi_j beta||^2`` per joint: ``beta (r,) -> (n,)``, ``(P, r) -> (P, n)``."""
        b = np.asarray(beta, dtype=float)
        if b.shape[-1] != self.r or b.ndim not in (1, 2):
            raise ValueError(f"beta must be (r,) or (P, r) with r={self.r}, got {b.shape}")
        bt = b.reshape(-1, self.r).T  # (r, P)
        d = self.z[:, :, None] - self.R @ bt  # (n, r, P): z_j - R_j b_p
        ss = np.einsum("jap,jap->pj", d, d) + self.rss0  # (P, n)
        return ss[0] if b.ndim == 1 else ss

    def stacked(self, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(A, b)`` with ``A = [w_j R_j]`` ``(n r, r)`` and ``b = [w_j z_j]`` ``(n r,)``.

        ``sum_j w_j^2 ||y_j - Phi_j beta||^2 == ||b - A beta||^2 + sum_j w_j^2 rss0_j``.
        """
        w = np.ones(self.n) if weights is None else np.asarray(weights, dtype=float)
        A = (self.R * w[:, None, None]).reshape(-1, self.r)
        b = (self.z * w[:, None]).reshape(-1)
        return A, b


class LSQBuilder:
    """Accumulates ``(Yb, tau)`` chunks into a :class:`JointLSQ` (TSQR per joint)."""

    def __init__(self, n: int, r: int) -> None:
        if n < 1 or r < 1:
            raise ValueError(f"need n >= 1 joints and r >= 1 base parameters, got {n}, {r}")
        self.n, self.r = int(n), int(r)
        self._R = np.zeros((self.n, self.r, self.r))
        self._z = np.zeros((self.n, self.r))
        self._rss0 = np.zeros(self.n)
        self._rows = np.zeros(self.n, dtype=np.int64)

    def add(self, Yb: np.ndarray, tau: np.ndarray) -> None:
        """Add a chunk: base regressor ``Yb (N, n, r)`` and measured torque ``tau (N, n)`` N·m."""
        Yb = np.asarray(Yb, dtype=float)
        tau = np.asarray(tau, dtype=float)
        if Yb.ndim != 3 or Yb.shape[1:] != (self.n, self.r):
            raise ValueError(f"Yb must be (N, {self.n}, {self.r}), got {Yb.shape}")
        if tau.shape != Yb.shape[:2]:
            raise ValueError(f"tau must be {Yb.shape[:2]}, got {tau.shape}")
        for j in range(self.n):
            phi, y = Yb[:, j, :], tau[:, j]
            ok = np.isfinite(y) & np.all(np.isfinite(phi), axis=1)
            if not ok.all():
                phi, y = phi[ok], y[ok]
            if y.size == 0:
                continue
            A = np.vstack([self._R[j], phi])
            b = np.concatenate([self._z[j], y])
            Q, R = scipy.linalg.qr(A, mode="economic", check_finite=False)
            z = Q.T @ b
            res = b - Q @ z
            self._R[j], self._z[j] = R, z
            self._rss0[j] += float(res @ res)
            self._rows[j] += y.size

    def build(self) -> JointLSQ:
        """The accumulated statistics (read-only copies; the builder may go on accumulating)."""
        arrs = [a.copy() for a in (self._R, self._z, self._rss0, self._rows)]
        for a in arrs:
            a.setflags(write=False)
        return JointLSQ(R=arrs[0], z=arrs[1], rss0=arrs[2], rows=arrs[3])
