"""The joint-space trajectory interface every motion in ``daq`` goes through.

A :class:`Trajectory` maps times ``t`` (N,) in seconds to joint positions,
velocities and accelerations, each stacked ``(N, n)`` in rad, rad/s and rad/s^2.
Times outside ``[0, duration]`` are clamped to the nearest end, so the robot
is held at the start or end pose (the derivatives are those of the end, zero
for rest-to-rest trajectories).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from daq.errors import TrajectoryError

__all__ = ["FORMAT", "Trajectory", "as_times"]

FORMAT = "dynid.traj/1"
"""Value of the ``format`` key of every trajectory file."""


def as_times(t: np.ndarray | float, duration: float) -> np.ndarray:
    """Return ``t`` as a 1-D float array clamped to ``[0, duration]``.

    Raises :class:`TrajectoryError` if the times are not finite.
    """
    arr = np.atleast_1d(np.asarray(t, dtype=float))
    if arr.ndim != 1:
        raise TrajectoryError(f"sample times must be a 1-D array, got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise TrajectoryError("sample times must be finite.")
    return np.clip(arr, 0.0, duration)


class Trajectory(ABC):
    """A joint-space trajectory of ``n_joints`` joints lasting ``duration`` seconds."""

    kind: str = ""

    @property
    @abstractmethod
    def duration(self) -> float:
        """Length of the trajectory in seconds."""

    @property
    @abstractmethod
    def n_joints(self) -> int:
        """Number of joints n."""

    @abstractmethod
    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Evaluate at times ``t`` (N,) s; returns ``q, dq, ddq`` each ``(N, n)``."""

    @abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """JSON-able description; ``daq.traj.io.trajectory_from_dict`` rebuilds it."""

    @property
    def start_pose(self) -> np.ndarray:
        """Joint positions (n,) rad at ``t = 0``."""
        return self.sample(np.array([0.0]))[0][0]

    @property
    def end_pose(self) -> np.ndarray:
        """Joint positions (n,) rad at ``t = duration``."""
        return self.sample(np.array([self.duration]))[0][0]

    def times(self, rate_hz: float) -> np.ndarray:
        """Sample times from 0 to ``duration`` inclusive at ``rate_hz`` (at least 2 points)."""
        if not rate_hz > 0:
            raise TrajectoryError(f"sample rate must be positive, got {rate_hz}.")
        count = max(2, int(np.ceil(self.duration * rate_hz)) + 1)
        return np.linspace(0.0, self.duration, count)

    def __repr__(self) -> str:
        name = type(self).__name__
        return f"<{name} kind={self.kind!r} n={self.n_joints} T={self.duration:.3f}s>"
