"""Joint-space trajectories stored as knots at a fixed rate (e.g. the IK of a tool path).

Knots ``q`` (M, n) rad at ``t_k = k / rate_hz`` are joined by an interpolating quintic
B-spline (C4, so dq and ddq are smooth). With ``ends="rest"`` the spline has zero
velocity and acceleration at both ends; ``"natural"`` sets the 3rd and 4th derivatives
to zero instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.interpolate import make_interp_spline

from daq.errors import TrajectoryError
from daq.traj.base import FORMAT, Trajectory, as_times

__all__ = ["SampledTrajectory"]

SPLINE_DEGREE = 5
_ENDS = ("rest", "natural")


class SampledTrajectory(Trajectory):
    """Knots ``q`` (M, n) rad every ``1 / rate_hz`` s, evaluated by a quintic spline.

    ``meta`` is kept verbatim in the file (e.g. the Cartesian path the knots came from).
    """

    kind = "sampled"

    def __init__(
        self,
        knots: np.ndarray,
        rate_hz: float,
        ends: str = "rest",
        meta: dict[str, Any] | None = None,
    ) -> None:
        q = np.array(knots, dtype=float)
        if q.ndim != 2 or q.shape[0] < SPLINE_DEGREE + 1 or q.shape[1] < 1:
            raise TrajectoryError(
                f"sampled trajectory knots must be (M, n) with M >= {SPLINE_DEGREE + 1}, "
                f"got shape {q.shape}."
            )
        if not np.all(np.isfinite(q)):
            raise TrajectoryError("sampled trajectory knots must be finite.")
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise TrajectoryError(f"knot rate must be positive, got {rate_hz}.")
        if ends not in _ENDS:
            raise TrajectoryError(f"sampled 'ends' must be one of {_ENDS}, not {ends!r}.")
        q.setflags(write=False)
        self.knots = q
        self.rate_hz = float(rate_hz)
        self.ends = ends
        self.meta = dict(meta or {})
        t = np.arange(q.shape[0]) / self.rate_hz
        zero = np.zeros(q.shape[1])
        orders = (1, 2) if ends == "rest" else (3, 4)
        bc = [(orders[0], zero), (orders[1], zero)]
        self._spline = make_interp_spline(t, q, k=SPLINE_DEGREE, bc_type=(bc, bc), axis=0)
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2)

    @property
    def duration(self) -> float:
        return (self.knots.shape[0] - 1) / self.rate_hz

    @property
    def n_joints(self) -> int:
        return int(self.knots.shape[1])

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tt = as_times(t, self.duration)
        return (
            np.asarray(self._spline(tt)),
            np.asarray(self._d1(tt)),
            np.asarray(self._d2(tt)),
        )

    @property
    def start_pose(self) -> np.ndarray:
        return self.knots[0].copy()

    @property
    def end_pose(self) -> np.ndarray:
        return self.knots[-1].copy()

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "format": FORMAT,
            "kind": self.kind,
            "rate_hz": self.rate_hz,
            "ends": self.ends,
            "knots": self.knots.tolist(),
        }
        if self.meta:
            d["meta"] = self.meta
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SampledTrajectory:
        meta = d.get("meta")
        if meta is not None and not isinstance(meta, dict):
            raise TrajectoryError("sampled trajectory 'meta' must be an object.")
        return cls(d["knots"], float(d["rate_hz"]), str(d.get("ends", "rest")), meta)
