"""Validation trajectories along tool paths: a straight line and a circular arc.

The tool point (``robot.tcp_frame``) follows the path at a constant orientation,
timed by the quintic rest-to-rest blend along the path length; each path point is
converted to joint space by damped least-squares inverse kinematics (pinocchio),
warm-started from the previous point so the solution stays on one continuous
branch. The joint knots become a :class:`~daq.traj.sampled.SampledTrajectory` whose
``meta`` records the path, so that :func:`tracking_error` can verify any file.

Refusals: :class:`TrajectoryError` if IK does not converge (the path leaves the
workspace) or jumps branch; :class:`LimitViolation` if the joint trajectory leaves a
position, velocity or acceleration limit.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from daq.errors import LimitViolation, TrajectoryError
from daq.limits import JointLimits, check_trajectory
from daq.traj.quintic import QUINTIC_PEAK_ACC, QUINTIC_PEAK_VEL, quintic_blend
from daq.traj.sampled import SampledTrajectory

__all__ = [
    "ArcPath",
    "CartesianPath",
    "IKSolver",
    "LinePath",
    "PathTiming",
    "cartesian_trajectory",
    "path_from_dict",
    "tracking_error",
]

log = logging.getLogger(__name__)

POSITION_TOL = 1e-4
"""m; FK of the joint trajectory must follow the path this closely (0.1 mm)."""
ROTATION_TOL = np.radians(0.01)
"""rad; and keep the tool orientation this closely (0.01°)."""


def _vec3(name: str, v: Any) -> np.ndarray:
    arr = np.array(v, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise TrajectoryError(f"{name} must be three finite numbers, got {v!r}.")
    return arr


class CartesianPath:
    """A tool-point path ``p(s)`` (m, base frame) for the path parameter s in [0, 1]."""

    kind = ""

    @property
    def length(self) -> float:  # m
        raise NotImplementedError

    def position(self, s: np.ndarray) -> np.ndarray:  # (N,) -> (N, 3)
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError


@dataclass(frozen=True)
class LinePath(CartesianPath):
    """Straight segment from ``start`` to ``end`` (3,) m."""

    start: np.ndarray
    end: np.ndarray
    kind = "line"

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _vec3("line start", self.start))
        object.__setattr__(self, "end", _vec3("line end", self.end))
        if self.length < 1e-6:
            raise TrajectoryError("a line needs two distinct end points.")

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.end - self.start))

    def position(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float).reshape(-1, 1)
        return self.start + s * (self.end - self.start)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "start": self.start.tolist(), "end": self.end.tolist()}


@dataclass(frozen=True)
class ArcPath(CartesianPath):
    """Circular arc about ``centre`` (3,) m, axis ``normal`` (3,), from ``start`` (3,) m, sweeping
    ``angle`` rad (right hand about the normal). The start is projected onto the plane."""

    centre: np.ndarray
    normal: np.ndarray
    start: np.ndarray
    angle: float
    kind = "arc"

    def __post_init__(self) -> None:
        c = _vec3("arc centre", self.centre)
        nrm = _vec3("arc normal", self.normal)
        if np.linalg.norm(nrm) < 1e-9:
            raise TrajectoryError("arc normal must not be zero.")
        nrm = nrm / np.linalg.norm(nrm)
        r0 = _vec3("arc start", self.start) - c
        r0 = r0 - nrm * (r0 @ nrm)
        if np.linalg.norm(r0) < 1e-4:
            raise TrajectoryError("arc start must be away from the centre (radius > 0.1 mm).")
        if not (np.isfinite(self.angle) and abs(self.angle) > 1e-6):
            raise TrajectoryError("arc angle must be a non-zero finite number.")
        object.__setattr__(self, "centre", c)
        object.__setattr__(self, "normal", nrm)
        object.__setattr__(self, "start", c + r0)
        object.__setattr__(self, "angle", float(self.angle))

    @classmethod
    def through(cls, p0: Any, p_via: Any, p1: Any) -> ArcPath:
        """The arc from ``p0`` through ``p_via`` to ``p1`` (each (3,) m)."""
        a, b, c = _vec3("arc start", p0), _vec3("arc via point", p_via), _vec3("arc end", p1)
        u, v = b - a, c - a
        w = np.cross(u, v)
        ww = float(w @ w)
        if ww < 1e-12:
            raise TrajectoryError("the three arc points are (nearly) on one line.")
        centre = a + (np.cross(w, u) * (v @ v) + np.cross(v, w) * (u @ u)) / (2.0 * ww)
        normal = w / np.sqrt(ww)
        ra, rc = a - centre, c - centre
        ang = float(np.arctan2(np.cross(ra, rc) @ normal, ra @ rc))
        if ang <= 0:
            ang += 2.0 * np.pi
        return cls(centre, normal, a, ang)

    @property
    def radius(self) -> float:
        return float(np.linalg.norm(self.start - self.centre))

    @property
    def length(self) -> float:
        return self.radius * abs(self.angle)

    def position(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float).reshape(-1)
        r0 = self.start - self.centre
        r1 = np.cross(self.normal, r0)
        th = (s * self.angle)[:, None]
        return self.centre + np.cos(th) * r0 + np.sin(th) * r1

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "centre": self.centre.tolist(),
            "normal": self.normal.tolist(),
            "start": self.start.tolist(),
            "angle": self.angle,
            "radius": self.radius,
        }


def path_from_dict(d: dict[str, Any]) -> CartesianPath:
    """Rebuild a path from ``to_dict``."""
    try:
        if d["kind"] == "line":
            return LinePath(np.asarray(d["start"]), np.asarray(d["end"]))
        if d["kind"] == "arc":
            return ArcPath(
                np.asarray(d["centre"]), np.asarray(d["normal"]), np.asarray(d["start"]),
                float(d["angle"]),
            )
    except (KeyError, TypeError, ValueError) as exc:
        raise TrajectoryError(f"malformed tool path description ({exc}).") from exc
    raise TrajectoryError(f"unknown tool path kind {d.get('kind')!r}.")


@dataclass(frozen=True)
class PathTiming:
    """``legs`` traversals of the path (odd legs forward, even legs back), each a quintic
    rest-to-rest blend of ``leg_duration`` s."""

    leg_duration: float
    legs: int = 1

    @classmethod
    def for_path(cls, length: float, speed: float, accel: float, legs: int = 1) -> PathTiming:
        """Shortest legs whose peak tool speed (m/s) and acceleration (m/s^2) stay within bounds."""
        if not (speed > 0 and accel > 0):
            raise TrajectoryError("tool speed and acceleration must be positive.")
        if legs < 1:
            raise TrajectoryError(f"a path needs at least one leg, got {legs}.")
        dur = max(QUINTIC_PEAK_VEL * length / speed, np.sqrt(QUINTIC_PEAK_ACC * length / accel))
        return cls(float(dur), int(legs))

    @property
    def duration(self) -> float:
        return self.leg_duration * self.legs

    def s(self, t: np.ndarray) -> np.ndarray:
        """Path parameter (N,) at times ``t`` (N,) s."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        leg = np.minimum((t // self.leg_duration).astype(int), self.legs - 1)
        u = (t - leg * self.leg_duration) / self.leg_duration
        blend = quintic_blend(u)[0]
        return np.where(leg % 2 == 0, blend, 1.0 - blend)

    def to_dict(self) -> dict[str, Any]:
        return {"leg_duration": self.leg_duration, "legs": self.legs, "profile": "quintic"}


class IKSolver:
    """Damped least-squares IK of one frame of a pinocchio model (full pose, 6 DoF).

    Newton steps ``dq = J^T (J J^T + lambda^2 I)^-1 e`` on the local-frame pose error
    ``e = log6(M(q)^-1 M_target)``, with ``J = Jlog6 * J_frame``. Tolerances in m and rad.
    """

    max_iter: int = 100
    damping: float = 1e-6
    pos_tol: float = 1e-9
    rot_tol: float = 1e-9
    max_step: float = 0.5
    """rad; a Newton step is scaled down to at most this (keeps far starts stable)."""

    def __init__(self, model: pin.Model, frame: str) -> None:
        if not model.existFrame(frame):
            raise TrajectoryError(f"the robot model has no frame {frame!r}.")
        self.model = model
        self.data = model.createData()
        self.frame_id = model.getFrameId(frame)

    def forward(self, q: np.ndarray) -> pin.SE3:
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return pin.SE3(self.data.oMf[self.frame_id])

    def smallest_singular_value(self, q: np.ndarray) -> float:
        """Smallest singular value of the frame Jacobian (6, n) at ``q`` (local frame)."""
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, pin.LOCAL)
        return float(np.linalg.svd(jac, compute_uv=False)[-1])

    def solve(self, target: pin.SE3, q_seed: np.ndarray) -> np.ndarray | None:
        """Joint positions reaching ``target`` near ``q_seed``; ``None`` if not converged."""
        q = np.array(q_seed, dtype=float)
        for _ in range(self.max_iter):
            current = self.forward(q)
            d_m = current.actInv(target)
            err = pin.log6(d_m).vector
            if np.linalg.norm(err[:3]) < self.pos_tol and np.linalg.norm(err[3:]) < self.rot_tol:
                return q
            jac = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, pin.LOCAL)
            jac = pin.Jlog6(d_m.inverse()) @ jac
            lam2 = self.damping**2
            step = jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(6), err)
            big = float(np.max(np.abs(step)))
            if big > self.max_step:
                step *= self.max_step / big
            q = pin.integrate(self.model, q, step)
        return None


def _rotation_error(r_a: np.ndarray, r_b: np.ndarray) -> float:
    return float(np.linalg.norm(pin.log3(r_a.T @ r_b)))


def cartesian_trajectory(
    robot: Any,
    path: CartesianPath,
    q_seed: np.ndarray,
    limits: JointLimits,
    *,
    timing: PathTiming | None = None,
    speed: float = 0.1,
    accel: float = 0.5,
    legs: int = 1,
    rotation: np.ndarray | None = None,
    rate_hz: float = 100.0,
    margin: float = 0.0,
    step_factor: float = 1.2,
    min_singular: float = 0.02,
) -> SampledTrajectory:
    """Joint trajectory of ``robot`` (``.model``, ``.tcp_frame``) moving the tool point along
    ``path`` at the constant ``rotation`` (3, 3) (default: the orientation at ``q_seed``).

    The first knot is the IK of the path start warm-started from ``q_seed`` (n,) rad. Knots
    are at ``rate_hz``; a knot step faster than ``step_factor`` times a joint's velocity
    limit (too fast a path, or IK changing branch near a singularity) is refused at once.
    A knot where the smallest singular value of the tool Jacobian (local frame, m and rad
    mixed) is below ``min_singular`` is refused as too near a singularity (0.02 is about
    3° from the RH06 wrist singularity q5 = 0). The result is checked against ``limits``
    with ``margin`` and against the path (0.1 mm, 0.01°); see the module docstring.
    """
    solver = IKSolver(robot.model, robot.tcp_frame)
    q_seed = np.asarray(q_seed, dtype=float)
    if q_seed.shape != (robot.model.nq,):
        raise TrajectoryError(f"IK seed needs {robot.model.nq} joint values, got {q_seed.size}.")
    rot = solver.forward(q_seed).rotation.copy() if rotation is None else np.asarray(rotation)
    if rot.shape != (3, 3) or not np.allclose(rot.T @ rot, np.eye(3), atol=1e-9):
        raise TrajectoryError("tool orientation must be a 3x3 rotation matrix.")
    timing = timing or PathTiming.for_path(path.length, speed, accel, legs)
    count = max(8, int(np.ceil(timing.duration * rate_hz)) + 1)
    rate = (count - 1) / timing.duration
    t = np.arange(count) / rate
    points = path.position(timing.s(t))
    knots = np.empty((count, q_seed.size))
    q = q_seed
    for k, p in enumerate(points):
        sol = solver.solve(pin.SE3(rot, p), q)
        if sol is None:
            raise TrajectoryError(
                f"inverse kinematics does not converge at t = {t[k]:.2f} s, tool point "
                f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m: the {path.kind} leaves the workspace."
            )
        if k > 0:
            speed_j = np.abs(sol - q) * rate  # rad/s over one knot step
            over = speed_j / (step_factor * limits.dq_max)
            j = int(np.argmax(over))
            if over[j] > 1.0:
                raise LimitViolation(
                    f"{limits.names[j]} velocity {np.degrees(speed_j[j]):.1f}°/s above the limit "
                    f"{np.degrees(limits.dq_max[j]):.1f}°/s at t = {t[k]:.2f} s: the "
                    f"{path.kind} is too fast or crosses a singularity."
                )
        sigma = solver.smallest_singular_value(sol)
        if sigma < min_singular:
            raise TrajectoryError(
                f"the {path.kind} passes too near a singularity at t = {t[k]:.2f} s, tool point "
                f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m (Jacobian singular value {sigma:.4f} < "
                f"{min_singular}): choose another seed pose or tool orientation."
            )
        knots[k] = sol
        q = sol
    meta = {
        "path": path.to_dict(),
        "timing": timing.to_dict(),
        "rotation": rot.tolist(),
        "tcp_frame": robot.tcp_frame,
        "tool_speed_max": QUINTIC_PEAK_VEL * path.length / timing.leg_duration,
    }
    traj = SampledTrajectory(knots, rate, ends="rest", meta=meta)
    check_trajectory(traj, limits, margin=margin).raise_if_violated()
    pos_err, rot_err = tracking_error(robot, traj)
    if pos_err > POSITION_TOL or rot_err > ROTATION_TOL:
        raise TrajectoryError(
            f"the joint spline leaves the {path.kind} by {pos_err * 1e3:.4f} mm and "
            f"{np.degrees(rot_err):.5f}°; raise the knot rate."
        )
    log.info(
        "%s: %.3f m, %d knots, %.2f s, tracking %.2e m / %.2e rad",
        path.kind, path.length, count, traj.duration, pos_err, rot_err,
    )
    return traj


def tracking_error(
    robot: Any, traj: SampledTrajectory, rate_hz: float = 1000.0
) -> tuple[float, float]:
    """Largest tool position (m) and orientation (rad) error of ``traj`` from the path in its
    ``meta``, sampled at ``rate_hz`` (between knots too)."""
    meta = traj.meta
    try:
        path = path_from_dict(meta["path"])
        timing = PathTiming(float(meta["timing"]["leg_duration"]), int(meta["timing"]["legs"]))
        rot = np.asarray(meta["rotation"], dtype=float)
        frame = str(meta.get("tcp_frame", robot.tcp_frame))
    except (KeyError, TypeError, ValueError) as exc:
        raise TrajectoryError(f"sampled trajectory has no tool path in 'meta' ({exc}).") from exc
    solver = IKSolver(robot.model, frame)
    t = np.linspace(0.0, traj.duration, max(2, int(traj.duration * rate_hz) + 1))
    q = traj.sample(t)[0]
    target = path.position(timing.s(t))
    pos_err = rot_err = 0.0
    for k in range(t.size):
        m = solver.forward(q[k])
        pos_err = max(pos_err, float(np.linalg.norm(m.translation - target[k])))
        rot_err = max(rot_err, _rotation_error(m.rotation, rot))
    return pos_err, rot_err
