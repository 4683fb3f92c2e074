"""Joint limits and the checks every commanded motion must pass first.

Margins are expressed as the *fraction of the limit left*:

- position: ``min(q_max - q, q - q_min) / half_range`` (1 at the centre of the range,
  0 on a bound, negative outside);
- velocity: ``1 - max|dq| / dq_max``;
- acceleration: ``1 - max|ddq| / ddq_max``.

With these definitions a trajectory satisfies ``limits.with_margin(m)`` exactly
when every margin is at least ``m``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from daq.errors import LimitViolation, TrajectoryError
from ident.kit.tables import format_table

if TYPE_CHECKING:
    from daq.traj.base import Trajectory

__all__ = [
    "QUANTITIES",
    "JointLimits",
    "LimitReport",
    "check_setpoints",
    "check_trajectory",
    "limits_for",
]

log = logging.getLogger(__name__)

QUANTITIES = ("position", "velocity", "acceleration")
_UNITS = {"position": "°", "velocity": "°/s", "acceleration": "°/s²"}
MIN_POINTS_PER_PERIOD = 2000
"""check_trajectory samples at least this many points per period of a periodic trajectory
(per trajectory otherwise)."""


def _vec(name: str, value: Any, n: int | None = None) -> np.ndarray:
    arr = np.array(value, dtype=float).reshape(-1)
    if n is not None and arr.shape != (n,):
        raise TrajectoryError(f"joint limit {name} has {arr.size} values, expected {n}.")
    if not np.all(np.isfinite(arr)):
        raise TrajectoryError(f"joint limit {name} must be finite.")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, joint side, each (n,): ``q_min, q_max`` rad, ``dq_max`` rad/s,
    ``ddq_max`` rad/s^2."""

    names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray
    ddq_max: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.names)
        object.__setattr__(self, "names", tuple(str(s) for s in self.names))
        for key in ("q_min", "q_max", "dq_max", "ddq_max"):
            object.__setattr__(self, key, _vec(key, getattr(self, key), n))
        if np.any(self.q_max <= self.q_min):
            raise TrajectoryError("joint limits need q_min < q_max for every joint.")
        if np.any(self.dq_max <= 0) or np.any(self.ddq_max <= 0):
            raise TrajectoryError("joint velocity and acceleration limits must be positive.")

    @property
    def n(self) -> int:
        return len(self.names)

    def with_margin(self, margin: float) -> JointLimits:
        """Shrink the position range about its centre and scale dq/ddq limits by ``1 - margin``."""
        if not 0.0 <= margin < 1.0:
            raise TrajectoryError(f"a limit margin must be in [0, 1), got {margin}.")
        centre = 0.5 * (self.q_max + self.q_min)
        half = 0.5 * (self.q_max - self.q_min) * (1.0 - margin)
        k = 1.0 - margin
        return JointLimits(
            self.names, centre - half, centre + half, self.dq_max * k, self.ddq_max * k
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-able copy, in degrees (the unit of the paper's Table 1)."""
        return {
            "names": list(self.names),
            "q_min_deg": np.degrees(self.q_min).round(6).tolist(),
            "q_max_deg": np.degrees(self.q_max).round(6).tolist(),
            "dq_max_deg_s": np.degrees(self.dq_max).round(6).tolist(),
            "ddq_max_deg_s2": np.degrees(self.ddq_max).round(6).tolist(),
        }


def limits_for(robot: Any, ddq_max: Sequence[float] | np.ndarray) -> JointLimits:
    """Limits of ``robot`` (an ``ident.model.robot.RobotModel``): positions and velocities from its
    URDF,
    accelerations ``ddq_max`` (n,) rad/s^2 given (a URDF has none)."""
    acc = np.asarray(ddq_max, dtype=float).reshape(-1)
    if acc.shape != (robot.n,):
        raise TrajectoryError(
            f"{acc.size} acceleration limits given for the {robot.n} joints of {robot.name}."
        )
    return JointLimits(tuple(robot.joint_names), robot.q_min, robot.q_max, robot.dq_max, acc)


@dataclass(frozen=True)
class LimitReport:
    """Worst margin per joint (n,) of a trajectory against ``limits`` (see module docstring).

    ``peak_*`` hold the worst value reached (rad, rad/s, rad/s^2; the position closest to
    or beyond a bound) so that a violation can be reported with numbers; ``peak_time``
    maps each quantity to the times (n,) s of those peaks; ``q_lowest, q_highest`` (n,)
    rad are the range of positions visited.
    """

    names: tuple[str, ...]
    position_margin: np.ndarray
    velocity_margin: np.ndarray
    acceleration_margin: np.ndarray
    limits: JointLimits
    required: float = 0.0
    peak_position: np.ndarray = field(default_factory=lambda: np.zeros(0))
    peak_velocity: np.ndarray = field(default_factory=lambda: np.zeros(0))
    peak_acceleration: np.ndarray = field(default_factory=lambda: np.zeros(0))
    peak_time: dict[str, np.ndarray] = field(default_factory=dict)
    q_lowest: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q_highest: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def margins(self) -> np.ndarray:
        """(3, n): position, velocity, acceleration margins."""
        return np.vstack([self.position_margin, self.velocity_margin, self.acceleration_margin])

    @property
    def ok(self) -> bool:
        """Every margin is at least ``required``."""
        return bool(np.all(self.margins() >= self.required))

    def worst(self) -> tuple[str, str, float]:
        """``(joint name, quantity, margin)`` of the smallest margin."""
        m = self.margins()
        qi, j = np.unravel_index(int(np.argmin(m)), m.shape)
        return self.names[j], QUANTITIES[qi], float(m[qi, j])

    def _describe(self, quantity: str, j: int) -> str:
        lim = self.limits.with_margin(self.required) if self.required > 0 else self.limits
        unit = _UNITS[quantity]
        if quantity == "position":
            value = float(np.degrees(self.peak_position[j]))
            lo, hi = np.degrees(lim.q_min[j]), np.degrees(lim.q_max[j])
            return f"position {value:.2f}{unit} outside [{lo:.2f}, {hi:.2f}]{unit}"
        peak = self.peak_velocity if quantity == "velocity" else self.peak_acceleration
        bound = lim.dq_max if quantity == "velocity" else lim.ddq_max
        return (
            f"{quantity} {np.degrees(peak[j]):.2f}{unit} above the limit "
            f"{np.degrees(bound[j]):.2f}{unit}"
        )

    def raise_if_violated(self) -> None:
        """Raise :class:`LimitViolation` naming joint, quantity, value and limit (degrees)."""
        if self.ok:
            return
        name, quantity, _ = self.worst()
        j = self.names.index(name)
        when = ""
        times = self.peak_time.get(quantity)
        if times is not None and times.size == self.limits.n:
            when = f" at t = {float(times[j]):.3f} s"
        extra = f" (with a {self.required:.0%} margin)" if self.required > 0 else ""
        msg = f"{name} {self._describe(quantity, j)}{when}{extra}."
        raise LimitViolation(msg)

    def rows(self) -> list[dict[str, Any]]:
        """The figures of :meth:`table`, one dict per joint: range visited and peaks in
        degrees (per second, per second squared), margins in percent (NaN: no range)."""
        have_range = self.q_lowest.size == len(self.names)
        out = []
        for j, name in enumerate(self.names):
            out.append({
                "joint": name,
                "q_min_deg": float(np.degrees(self.q_lowest[j])) if have_range else float("nan"),
                "q_max_deg": float(np.degrees(self.q_highest[j])) if have_range else float("nan"),
                "position_margin_pct": float(100 * self.position_margin[j]),
                "peak_velocity_deg_s": float(np.degrees(self.peak_velocity[j])),
                "velocity_margin_pct": float(100 * self.velocity_margin[j]),
                "peak_acceleration_deg_s2": float(np.degrees(self.peak_acceleration[j])),
                "acceleration_margin_pct": float(100 * self.acceleration_margin[j]),
            })
        return out

    def summary(self) -> dict[str, Any]:
        """:meth:`rows` and the verdict line of :meth:`table` as one dict (``--json``)."""
        name, quantity, margin = self.worst()
        return {
            "joints": self.rows(),
            "worst": {"joint": name, "quantity": quantity, "margin_pct": 100 * margin},
            "required_margin_pct": 100 * self.required,
            "ok": self.ok,
        }

    def table(self) -> str:
        """Plain-text table: one row per joint, peaks in degrees and margins in percent."""
        header = ["joint", "q min°", "q max°", "pos %", "|dq|°/s", "vel %", "|ddq|°/s²",
                  "acc %"]
        keys = ["joint", "q_min_deg", "q_max_deg", "position_margin_pct", "peak_velocity_deg_s",
                "velocity_margin_pct", "peak_acceleration_deg_s2", "acceleration_margin_pct"]
        rows = [[r[k] for k in keys] for r in self.rows()]
        lines = [format_table(header, rows, float_format="{:.1f}")]
        name, quantity, margin = self.worst()
        verdict = "OK" if self.ok else "VIOLATED"
        lines.append(
            f"worst: {name} {quantity} {100 * margin:.1f}% left "
            f"(required {100 * self.required:.1f}%): {verdict}"
        )
        return "\n".join(lines)


def _report(
    t: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    ddq: np.ndarray,
    limits: JointLimits,
    required: float,
) -> LimitReport:
    n = limits.n
    if q.ndim != 2 or q.shape[1] != n:
        raise TrajectoryError(f"trajectory has {q.shape[-1]} joints but the limits have {n}.")
    half = 0.5 * (limits.q_max - limits.q_min)
    dist = np.minimum(limits.q_max - q, q - limits.q_min) / half  # (N, n)
    ipos = np.argmin(dist, axis=0)
    cols = np.arange(n)
    avel, aacc = np.abs(dq), np.abs(ddq)
    ivel, iacc = np.argmax(avel, axis=0), np.argmax(aacc, axis=0)
    pos_m = dist[ipos, cols]
    vel_m = 1.0 - avel[ivel, cols] / limits.dq_max
    acc_m = 1.0 - aacc[iacc, cols] / limits.ddq_max
    bad = ~np.isfinite(q).all(axis=0) | ~np.isfinite(dq).all(axis=0) | ~np.isfinite(ddq).all(axis=0)
    if np.any(bad):
        pos_m = np.where(bad, -np.inf, pos_m)
    return LimitReport(
        names=limits.names,
        position_margin=pos_m,
        velocity_margin=vel_m,
        acceleration_margin=acc_m,
        limits=limits,
        required=float(required),
        peak_position=q[ipos, cols],
        peak_velocity=avel[ivel, cols],
        peak_acceleration=aacc[iacc, cols],
        peak_time={
            "position": t[ipos],
            "velocity": t[ivel],
            "acceleration": t[iacc],
        },
        q_lowest=q.min(axis=0),
        q_highest=q.max(axis=0),
    )


def check_trajectory(
    traj: Trajectory, limits: JointLimits, *, margin: float = 0.0, rate_hz: float = 1000.0
) -> LimitReport:
    """Sample ``traj`` densely (at least ``rate_hz``, at least 2000 points per period) and
    report the worst margin per joint against ``limits``; ``report.ok`` means every margin
    is at least ``margin``.

    Nothing is raised here; call :meth:`LimitReport.raise_if_violated` to refuse the motion.
    """
    if not 0.0 <= margin < 1.0:
        raise TrajectoryError(f"a limit margin must be in [0, 1), got {margin}.")
    if traj.n_joints != limits.n:
        raise TrajectoryError(
            f"trajectory has {traj.n_joints} joints but the limits have {limits.n}."
        )
    periods = max(1, int(getattr(traj, "periods", 1)))
    count = max(MIN_POINTS_PER_PERIOD * periods, int(np.ceil(traj.duration * rate_hz)) + 1)
    t = np.linspace(0.0, traj.duration, count)
    q, dq, ddq = traj.sample(t)
    report = _report(t, q, dq, ddq, limits, margin)
    log.debug("limit check of %r: worst %s", traj, report.worst())
    return report


def check_setpoints(q: np.ndarray, dt: float, limits: JointLimits) -> None:
    """Check stacked position setpoints ``q`` (N, n) rad sent every ``dt`` s.

    Velocities and accelerations are finite differences (backward and second central);
    a jump between two setpoints shows up as a velocity (and acceleration) violation.
    Raises :class:`LimitViolation` naming joint, quantity, value and limit.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != limits.n:
        raise LimitViolation(
            f"setpoints have shape {q.shape}, expected (N, {limits.n}) for {limits.n} joints."
        )
    if not dt > 0:
        raise LimitViolation(f"setpoint period must be positive, got {dt}.")
    if not np.all(np.isfinite(q)):
        row, col = np.argwhere(~np.isfinite(q))[0]
        raise LimitViolation(f"{limits.names[col]} setpoint {row} is not finite.")
    n_pts = q.shape[0]
    dq = np.zeros_like(q)
    ddq = np.zeros_like(q)
    if n_pts >= 2:
        dq[1:] = np.diff(q, axis=0) / dt
    if n_pts >= 3:
        ddq[1:-1] = np.diff(q, n=2, axis=0) / dt**2
    t = np.arange(n_pts) * dt
    _report(t, q, dq, ddq, limits, 0.0).raise_if_violated()
