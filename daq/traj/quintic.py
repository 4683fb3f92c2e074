"""Rest-to-rest joint moves, holds, and trajectories placed back to back.

The quintic blend ``s(u) = 10u^3 - 15u^4 + 6u^5`` (u = t/T) starts and ends with zero
velocity and acceleration; its peaks are ``max s' = 15/8`` and ``max |s''| = 10/sqrt(3)``
(per unit u), which fixes the shortest duration for given velocity/acceleration limits.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from daq.errors import TrajectoryError
from daq.traj.base import FORMAT, Trajectory, as_times

if TYPE_CHECKING:
    from daq.limits import JointLimits

__all__ = [
    "QUINTIC_PEAK_ACC",
    "QUINTIC_PEAK_VEL",
    "Concatenated",
    "PointToPoint",
    "Rest",
    "concatenate",
    "point_to_point",
    "quintic_blend",
    "quintic_duration",
    "rest",
]

QUINTIC_PEAK_VEL = 15.0 / 8.0
QUINTIC_PEAK_ACC = 10.0 / np.sqrt(3.0)
CONTINUITY_TOL = 1e-6
"""rad; consecutive parts of :func:`concatenate` must meet within this."""


def quintic_blend(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``s, ds/du, d2s/du2`` of the quintic rest-to-rest blend for ``u`` in [0, 1] (clamped)."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    ds = 30.0 * u**2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, ds, dds


def quintic_duration(distance: np.ndarray, v_max: np.ndarray, a_max: np.ndarray) -> float:
    """Shortest T s for which a quintic blend over ``distance`` keeps within ``v_max, a_max``."""
    d = np.abs(np.asarray(distance, dtype=float))
    t_vel = QUINTIC_PEAK_VEL * d / np.asarray(v_max, dtype=float)
    t_acc = np.sqrt(QUINTIC_PEAK_ACC * d / np.asarray(a_max, dtype=float))
    return float(np.max(np.concatenate([np.atleast_1d(t_vel), np.atleast_1d(t_acc), [0.0]])))


def _pose(name: str, q: Any) -> np.ndarray:
    arr = np.array(q, dtype=float).reshape(-1)
    if arr.size == 0 or not np.all(np.isfinite(arr)):
        raise TrajectoryError(f"{name} must be a non-empty finite joint vector.")
    arr.setflags(write=False)
    return arr


class PointToPoint(Trajectory):
    """Quintic rest-to-rest move from ``q_from`` to ``q_to`` (n,) rad in ``duration`` s."""

    kind = "quintic"

    def __init__(self, q_from: np.ndarray, q_to: np.ndarray, duration: float) -> None:
        self.q_from = _pose("q_from", q_from)
        self.q_to = _pose("q_to", q_to)
        if self.q_from.shape != self.q_to.shape:
            raise TrajectoryError("q_from and q_to must have the same number of joints.")
        if not (np.isfinite(duration) and duration > 0):
            raise TrajectoryError(f"a joint move needs a positive duration, got {duration}.")
        self._duration = float(duration)

    @property
    def duration(self) -> float:
        return self._duration

    @property
    def n_joints(self) -> int:
        return int(self.q_from.size)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tt = as_times(t, self._duration)
        s, ds, dds = quintic_blend(tt / self._duration)
        delta = self.q_to - self.q_from
        big_t = self._duration
        return (
            self.q_from + np.outer(s, delta),
            np.outer(ds / big_t, delta),
            np.outer(dds / big_t**2, delta),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "kind": self.kind,
            "duration": self._duration,
            "q_from": self.q_from.tolist(),
            "q_to": self.q_to.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PointToPoint:
        return cls(d["q_from"], d["q_to"], float(d["duration"]))


class Rest(Trajectory):
    """Hold ``q`` (n,) rad for ``duration`` s (>= 0)."""

    kind = "rest"

    def __init__(self, q: np.ndarray, duration: float) -> None:
        self.q = _pose("q", q)
        if not (np.isfinite(duration) and duration >= 0):
            raise TrajectoryError(f"a hold needs a duration >= 0, got {duration}.")
        self._duration = float(duration)

    @property
    def duration(self) -> float:
        return self._duration

    @property
    def n_joints(self) -> int:
        return int(self.q.size)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tt = as_times(t, self._duration)
        q = np.broadcast_to(self.q, (tt.size, self.q.size)).copy()
        zero = np.zeros_like(q)
        return q, zero, zero.copy()

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "kind": self.kind,
            "duration": self._duration,
            "q": self.q.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Rest:
        return cls(d["q"], float(d["duration"]))


class Concatenated(Trajectory):
    """Trajectories played back to back; each part starts where the previous one ended."""

    kind = "sequence"

    def __init__(self, parts: Sequence[Trajectory]) -> None:
        parts = list(parts)
        if not parts:
            raise TrajectoryError("cannot concatenate an empty list of trajectories.")
        n = parts[0].n_joints
        for k, (prev, nxt) in enumerate(itertools.pairwise(parts)):
            if nxt.n_joints != n:
                raise TrajectoryError(f"part {k + 1} has {nxt.n_joints} joints, expected {n}.")
            gap = float(np.max(np.abs(prev.end_pose - nxt.start_pose)))
            if gap > CONTINUITY_TOL:
                raise TrajectoryError(
                    f"part {k + 1} starts {np.degrees(gap):.4f}° away from where part {k} ends."
                )
        self.parts = tuple(parts)
        self._ends = np.cumsum([p.duration for p in parts])

    @property
    def duration(self) -> float:
        return float(self._ends[-1])

    @property
    def n_joints(self) -> int:
        return self.parts[0].n_joints

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tt = as_times(t, self.duration)
        n = self.n_joints
        q, dq, ddq = (np.empty((tt.size, n)) for _ in range(3))
        idx = np.minimum(np.searchsorted(self._ends, tt, side="right"), len(self.parts) - 1)
        starts = np.concatenate([[0.0], self._ends[:-1]])
        for k in np.unique(idx):
            sel = idx == k
            q[sel], dq[sel], ddq[sel] = self.parts[k].sample(tt[sel] - starts[k])
        return q, dq, ddq

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "kind": self.kind, "parts": [p.to_dict() for p in self.parts]}


def point_to_point(
    q_from: np.ndarray,
    q_to: np.ndarray,
    limits: JointLimits,
    speed_fraction: float = 0.1,
    min_duration: float = 0.5,
) -> PointToPoint:
    """Smooth rest-to-rest joint move whose peak |dq| and |ddq| stay within ``speed_fraction``
    of ``limits``; at least ``min_duration`` s. Raises ``LimitViolation`` if either end lies
    outside the position limits (the straight joint-space line between them is then inside)."""
    from daq.errors import LimitViolation

    if not 0.0 < speed_fraction <= 1.0:
        raise TrajectoryError(f"speed fraction must be in (0, 1], got {speed_fraction}.")
    a = _pose("q_from", q_from)
    b = _pose("q_to", q_to)
    if a.size != limits.n or b.size != limits.n:
        raise TrajectoryError(f"joint move needs {limits.n} joints, got {a.size} and {b.size}.")
    for name, q in (("start", a), ("target", b)):
        out = np.flatnonzero((q < limits.q_min) | (q > limits.q_max))
        if out.size:
            j = int(out[0])
            raise LimitViolation(
                f"{limits.names[j]} {name} position {np.degrees(q[j]):.2f}° outside "
                f"[{np.degrees(limits.q_min[j]):.2f}, {np.degrees(limits.q_max[j]):.2f}]°."
            )
    dur = quintic_duration(b - a, speed_fraction * limits.dq_max, speed_fraction * limits.ddq_max)
    return PointToPoint(a, b, max(dur, min_duration))


def rest(q: np.ndarray, duration: float) -> Rest:
    """Hold ``q`` (n,) rad for ``duration`` s."""
    return Rest(q, duration)


def concatenate(parts: Sequence[Trajectory]) -> Trajectory:
    """Play ``parts`` back to back (each must start where the previous one ends)."""
    parts = list(parts)
    if len(parts) == 1:
        return parts[0]
    return Concatenated(parts)
