"""Optimal excitation: a rest-to-rest Fourier series minimising the condition number
of the base regressor (the paper's criterion, after Swevers), or maximising its
log-determinant (D-optimality).

Decision variables, per joint i: the offset ``q0_i`` and the coefficients in the null
space of the rest conditions, ``a_i = Na alpha_i``, ``b_i = Nb beta_i``
(:func:`daq.traj.fourier.rest_basis`), so ``dq = ddq = 0`` at ``t = 0`` and ``t = T``
hold to rounding whatever the optimiser does. ``n (2L - 1)`` variables in all.

Objective: the observation matrix ``W`` = ``compute_base(robot).reduce(regressor(...))``
at ``n_obj`` times of one period, stacked to ``(n_obj·n, r)``, unscaled (as in the
paper: the condition number of the plain observation matrix). ``cond``: minimise
``log cond(W)``; ``logdet``: minimise ``-log det(W^T W) / r``.

Constraints on a coarse grid of ``n_con`` times: joint positions, velocities and
accelerations inside ``limits.with_margin(margin)`` (linear in the variables, exact
Jacobians) and the tool point above the floor plane ``z >= floor`` in the base frame
and outside a vertical keep-out cylinder of radius ``keep_out`` about the base z axis
(pinocchio forward kinematics and frame Jacobian). Solver: SLSQP from ``starts``
random feasible points drawn from ``numpy.random.default_rng(seed)`` (deterministic).
After optimisation each candidate is verified densely (:func:`check_trajectory` at
``rate_hz``, and the workspace on the same grid); a candidate that fails is shrunk (all
coefficients scaled about ``q0``) until it passes.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.linalg import block_diag
from scipy.optimize import minimize

from daq.errors import TrajectoryError
from daq.limits import JointLimits, check_trajectory
from daq.traj.fourier import FourierTrajectory, fourier_basis, rest_basis

__all__ = [
    "CRITERIA",
    "DEFAULT_FLOOR",
    "DEFAULT_KEEP_OUT",
    "DesignProblem",
    "DesignResult",
    "design_excitation",
]

log = logging.getLogger(__name__)

CRITERIA = ("cond", "logdet")
DEFAULT_FLOOR = 0.30
"""m above the base origin (the robot's mounting plane): lowest allowed tool point."""
RANK_PENALTY = 40.0
"""Objective value of a rank-deficient observation matrix (log cond of about 1e17)."""
DEFAULT_KEEP_OUT = 0.30
"""m; radius of the vertical cylinder about the base z axis the tool point stays out of."""
SHRINK_STEP = 0.98
MIN_SHRINK = 0.3


@dataclass(frozen=True)
class Criterion:
    """Both design criteria of one observation matrix."""

    cond: float
    logdet: float  # log det(W^T W), natural log

    def to_dict(self) -> dict[str, float]:
        return {"cond": self.cond, "logdet": self.logdet}


def _criteria(w: np.ndarray) -> Criterion:
    s = np.linalg.svd(w, compute_uv=False)
    if s[-1] <= 0:
        return Criterion(float("inf"), float("-inf"))
    return Criterion(float(s[0] / s[-1]), float(2.0 * np.sum(np.log(s))))


class DesignProblem:
    """Everything fixed during one design: robot, limits with margin, grids, bases.

    ``robot``: an ``ident.model.robot.RobotModel``; ``reduce``: maps ``(..., 13n)`` regressor
    columns to the ``r`` base columns (default ``ident.model.base.compute_base(robot).reduce``).
    ``floor``: lowest tool point z in m, base frame (default :data:`DEFAULT_FLOOR`, 0.30 m
    above the base origin, i.e. the mounting plane of the RH06: keeps the torch clear of
    the floor and a low fixture table); ``None`` for no floor. ``freq_hz``: base
    frequency (0.05 Hz: ``wf = 0.314`` rad/s, a 20 s period). ``keep_out``: radius in m
    of a vertical cylinder about the base z axis (joint 1) that the tool point stays out
    of (default :data:`DEFAULT_KEEP_OUT`, 0.30 m: the torch never reaches over the
    robot's own base and shoulder); ``None`` for none.
    """

    def __init__(
        self,
        robot: Any,
        limits: JointLimits,
        *,
        order: int = 5,
        freq_hz: float = 0.05,
        margin: float = 0.1,
        floor: float | None = DEFAULT_FLOOR,
        keep_out: float | None = DEFAULT_KEEP_OUT,
        criterion: str = "cond",
        n_obj: int = 80,
        n_con: int = 120,
        n_ws: int = 400,
        workspace_buffer: float = 0.02,
        reduce: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        if criterion not in CRITERIA:
            raise TrajectoryError(f"criterion must be one of {CRITERIA}, got {criterion!r}.")
        if not (np.isfinite(freq_hz) and freq_hz > 0):
            raise TrajectoryError(f"base frequency must be positive, got {freq_hz} Hz.")
        if limits.n != robot.n:
            raise TrajectoryError(f"{limits.n} joint limits for the {robot.n} joints of the robot.")
        if n_obj < 2 or n_con < 4 or n_ws < 4:
            raise TrajectoryError("the design needs n_obj >= 2, n_con >= 4, n_ws >= 4 samples.")
        from ident.model.regressor import regressor

        if reduce is None:
            from ident.model.base import compute_base

            reduce = compute_base(robot).reduce
        self.robot = robot
        self.limits = limits
        self.safe = limits.with_margin(margin)
        self.margin = float(margin)
        self.order = int(order)
        self.wf = 2.0 * np.pi * float(freq_hz)
        self.floor = None if floor is None else float(floor)
        if keep_out is not None and not keep_out > 0:
            raise TrajectoryError(f"keep-out radius must be positive, got {keep_out} m.")
        self.keep_out = None if keep_out is None else float(keep_out)
        self.criterion = criterion
        self.reduce = reduce
        self._regressor = regressor
        self.n = robot.n
        na, nb = rest_basis(self.order)
        self.k = 2 * self.order - 2  # coefficients per joint
        self.nvar = self.n * (self.k + 1)
        self._basis = block_diag(na, nb)  # (2L, 2L-2)
        period = 2.0 * np.pi / self.wf
        self.t_obj = (np.arange(n_obj) + 0.5) * period / n_obj
        self.t_con = np.arange(n_con) * period / n_con
        self._g_obj = [m @ self._basis for m in fourier_basis(self.t_obj, self.wf, self.order)]
        self._g_con = [m @ self._basis for m in fourier_basis(self.t_con, self.wf, self.order)]
        self.t_ws = np.arange(n_ws) * period / n_ws
        self._g_ws = [m @ self._basis for m in fourier_basis(self.t_ws, self.wf, self.order)]
        self.workspace_buffer = float(workspace_buffer)
        self._lin_a, self._lin_b = self._linear_constraints()
        self._data = robot.model.createData()
        self._fid = robot.model.getFrameId(robot.tcp_frame)
        self.n_evals = 0

    # ---- variables <-> trajectory ----------------------------------------------------
    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``x`` (nvar,) -> offsets (n,), null-space coefficients (n, 2L-2)."""
        x = np.asarray(x, dtype=float).reshape(self.n, self.k + 1)
        return x[:, 0], x[:, 1:]

    def join(self, q0: np.ndarray, c: np.ndarray) -> np.ndarray:
        return np.hstack([np.asarray(q0).reshape(-1, 1), np.asarray(c)]).reshape(-1)

    def trajectory(self, x: np.ndarray, periods: int = 1) -> FourierTrajectory:
        q0, c = self.split(x)
        ab = c @ self._basis.T  # (n, 2L)
        return FourierTrajectory(self.wf, ab[:, : self.order], ab[:, self.order :], q0, periods)

    def states(self, x: np.ndarray, grid: str = "obj") -> tuple[np.ndarray, ...]:
        """``q, dq, ddq`` (N, n) on the objective (``obj``), limit (``con``) or workspace
        (``ws``) grid."""
        q0, c = self.split(x)
        gq, gdq, gddq = {"obj": self._g_obj, "con": self._g_con, "ws": self._g_ws}[grid]
        return q0 + gq @ c.T, gdq @ c.T, gddq @ c.T

    # ---- objective -------------------------------------------------------------------
    def observation(self, x: np.ndarray) -> np.ndarray:
        """Base observation matrix ``(n_obj·n, r)``."""
        q, dq, ddq = self.states(x, "obj")
        y = self.reduce(self._regressor(self.robot, q, dq, ddq))
        return np.asarray(y).reshape(-1, y.shape[-1])

    def objective(self, x: np.ndarray) -> float:
        self.n_evals += 1
        w = self.observation(x)
        gram = w.T @ w
        ev = np.linalg.eigvalsh(gram)
        if ev[0] <= ev[-1] * 1e-15:
            crit = _criteria(w)
            return RANK_PENALTY if not np.isfinite(crit.cond) else float(np.log(crit.cond))
        if self.criterion == "cond":
            return float(0.5 * (np.log(ev[-1]) - np.log(ev[0])))
        return float(-np.sum(np.log(ev)) / ev.size)

    def criteria(self, traj: FourierTrajectory, n_samples: int | None = None) -> Criterion:
        """Both criteria of ``traj`` over one period: on the design grid, or on ``n_samples``
        evenly spaced times."""
        n_s = self.t_obj.size if n_samples is None else n_samples
        t = (np.arange(n_s) + 0.5) * traj.period / n_s
        q, dq, ddq = traj.sample(t)
        y = self.reduce(self._regressor(self.robot, q, dq, ddq))
        return _criteria(np.asarray(y).reshape(-1, y.shape[-1]))

    # ---- constraints (>= 0) ----------------------------------------------------------
    def _linear_constraints(self) -> tuple[np.ndarray, np.ndarray]:
        """``A x + b >= 0`` for positions, velocities and accelerations on the coarse grid."""
        gq, gdq, gddq = self._g_con
        m = gq.shape[0]
        rows_a, rows_b = [], []
        for i in range(self.n):
            cols = slice(i * (self.k + 1), (i + 1) * (self.k + 1))
            one = np.ones((m, 1))
            zero = np.zeros((m, 1))
            blocks = [
                (np.hstack([one, gq]), -self.safe.q_min[i]),  # q - qmin >= 0
                (-np.hstack([one, gq]), self.safe.q_max[i]),  # qmax - q >= 0
                (np.hstack([zero, gdq]), self.safe.dq_max[i]),  # dq + dqmax >= 0
                (-np.hstack([zero, gdq]), self.safe.dq_max[i]),
                (np.hstack([zero, gddq]), self.safe.ddq_max[i]),
                (-np.hstack([zero, gddq]), self.safe.ddq_max[i]),
            ]
            for mat, off in blocks:
                full = np.zeros((m, self.nvar))
                full[:, cols] = mat
                rows_a.append(full)
                rows_b.append(np.full(m, off))
        return np.vstack(rows_a), np.concatenate(rows_b)

    def linear(self, x: np.ndarray) -> np.ndarray:
        return self._lin_a @ x + self._lin_b

    def tool_positions(self, q: np.ndarray) -> np.ndarray:
        """Tool point (N, 3) m, base frame, for joint positions ``q`` (N, n)."""
        p = np.empty((q.shape[0], 3))
        for k, qk in enumerate(q):
            pin.framesForwardKinematics(self.robot.model, self._data, qk)
            p[k] = self._data.oMf[self._fid].translation
        return p

    def tool_height(self, q: np.ndarray) -> np.ndarray:
        """Tool point z (N,) m for joint positions ``q`` (N, n)."""
        return self.tool_positions(q)[:, 2]

    @property
    def has_workspace(self) -> bool:
        return self.floor is not None or self.keep_out is not None

    def workspace_values(self, p: np.ndarray) -> np.ndarray:
        """(N, m) margins in m, >= 0 inside the workspace: ``z - floor`` and
        ``(x^2 + y^2 - R^2) / 2R`` (outside the keep-out cylinder of radius R)."""
        cols = []
        if self.floor is not None:
            cols.append(p[:, 2] - self.floor)
        if self.keep_out is not None:
            r = self.keep_out
            cols.append((p[:, 0] ** 2 + p[:, 1] ** 2 - r**2) / (2.0 * r))
        return np.stack(cols, axis=1) if cols else np.zeros((p.shape[0], 0))

    def workspace_fun(self, x: np.ndarray) -> np.ndarray:
        """Workspace margins (m) on the workspace grid, less ``workspace_buffer`` (>= 0 wanted)."""
        q = self.states(x, "ws")[0]
        values = self.workspace_values(self.tool_positions(q)).T.reshape(-1)
        return values - self.workspace_buffer

    def workspace_jac(self, x: np.ndarray) -> np.ndarray:
        """Jacobian of :meth:`workspace_fun` (rows floor block then keep-out block)."""
        q = self.states(x, "ws")[0]
        gq = self._g_ws[0]
        m = q.shape[0]
        blocks = []
        if self.floor is not None:
            blocks.append("floor")
        if self.keep_out is not None:
            blocks.append("keep_out")
        jac = np.zeros((len(blocks) * m, self.nvar))
        model, data = self.robot.model, self._data
        for k, qk in enumerate(q):
            jp = pin.computeFrameJacobian(model, data, qk, self._fid, pin.LOCAL_WORLD_ALIGNED)[:3]
            pos = data.oMf[self._fid].translation
            for b, name in enumerate(blocks):
                if name == "floor":
                    row = jp[2]
                else:
                    assert self.keep_out is not None
                    row = (pos[0] * jp[0] + pos[1] * jp[1]) / self.keep_out
                r = b * m + k
                for i in range(self.n):
                    base = i * (self.k + 1)
                    jac[r, base] = row[i]
                    jac[r, base + 1 : base + 1 + self.k] = row[i] * gq[k]
        return jac

    def constraints(self) -> list[dict[str, Any]]:
        a = self._lin_a
        cons: list[dict[str, Any]] = [
            {"type": "ineq", "fun": self.linear, "jac": lambda _x: a},
        ]
        if self.has_workspace:
            cons.append({"type": "ineq", "fun": self.workspace_fun, "jac": self.workspace_jac})
        return cons

    def feasible(self, x: np.ndarray, tol: float = 1e-9) -> bool:
        if np.min(self.linear(x)) < -tol:
            return False
        return not self.has_workspace or float(np.min(self.workspace_fun(x))) >= -tol

    # ---- starts and dense verification -----------------------------------------------
    def random_start(
        self, rng: np.random.Generator, fill: float = 0.7, tries: int = 50
    ) -> np.ndarray:
        """A random point satisfying the coarse constraints: offsets in the middle half of each
        range, random coefficients scaled to ``fill`` of the largest feasible amplitude."""
        lo, hi = self.safe.q_min, self.safe.q_max
        centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        for _ in range(tries):
            q0 = centre + half * rng.uniform(-0.5, 0.5, self.n)
            c = rng.normal(size=(self.n, self.k))
            x_dir = self.join(np.zeros(self.n), c)
            x_base = self.join(q0, np.zeros((self.n, self.k)))
            if not self.feasible(x_base):
                continue
            # largest s with A (x_base + s x_dir) + b >= 0
            slack = self.linear(x_base)
            rate = self._lin_a @ x_dir
            neg = rate < 0
            s_max = float(np.min(slack[neg] / -rate[neg])) if np.any(neg) else 1.0
            s = fill * s_max
            for _ in range(30):
                x = x_base + s * x_dir
                if self.feasible(x):
                    return x
                s *= 0.8
        raise TrajectoryError(
            "no feasible excitation start found: the limits, margin, floor and keep-out "
            "cylinder leave no room."
        )

    def dense_ok(self, traj: FourierTrajectory, rate_hz: float) -> bool:
        one = traj.with_periods(1)
        rep = check_trajectory(one, self.limits, margin=self.margin, rate_hz=rate_hz)
        if not rep.ok:
            return False
        if not self.has_workspace:
            return True
        t = one.times(max(rate_hz, 2000.0 / traj.period))
        return bool(np.min(self.workspace_values(self.tool_positions(one.sample(t)[0]))) >= 0)

    def make_dense_feasible(self, x: np.ndarray, rate_hz: float) -> tuple[np.ndarray, float] | None:
        """Shrink the coefficients of ``x`` about its offsets until the dense check passes;
        ``(x, factor)`` or ``None`` if it does not pass down to ``MIN_SHRINK``."""
        q0, c = self.split(x)
        factor = 1.0
        while factor >= MIN_SHRINK:
            xs = self.join(q0, c * factor)
            if self.dense_ok(self.trajectory(xs), rate_hz):
                return xs, factor
            factor *= SHRINK_STEP
        return None


@dataclass
class DesignResult:
    """The designed trajectory and how it was found."""

    trajectory: FourierTrajectory
    criterion: str
    design_grid: Criterion
    dense: Criterion
    start_values: list[float] = field(default_factory=list)
    final_values: list[float] = field(default_factory=list)
    shrink: float = 1.0
    seconds: float = 0.0
    n_evals: int = 0

    def report(self) -> dict[str, Any]:
        return {
            "criterion": self.criterion,
            "achieved": self.design_grid.to_dict(),
            "achieved_dense": self.dense.to_dict(),
            "start_objectives": self.start_values,
            "final_objectives": self.final_values,
            "shrink": self.shrink,
            "seconds": round(self.seconds, 2),
            "objective_evaluations": self.n_evals,
        }


def design_excitation(
    problem: DesignProblem,
    *,
    starts: int = 4,
    seed: int = 0,
    maxiter: int = 100,
    periods: int = 1,
    rate_hz: float = 1000.0,
    screen: int = 1,
    progress: Callable[[str], None] | None = None,
) -> DesignResult:
    """Optimise ``problem`` from ``starts`` random feasible points (``default_rng(seed)``)
    and return the best candidate that passes the dense check.

    With ``screen > 1``, ``screen * starts`` random feasible points are drawn and the
    ``starts`` with the best objective are optimised."""
    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    best: tuple[float, np.ndarray, float] | None = None
    start_values: list[float] = []
    final_values: list[float] = []
    problem.n_evals = 0
    pool = [problem.random_start(rng) for _ in range(max(1, screen) * starts)]
    scored = sorted(((problem.objective(x), i) for i, x in enumerate(pool)))[:starts]
    for k, (f0, i) in enumerate(scored):
        x0 = pool[i]
        start_values.append(round(f0, 6))
        res = minimize(
            problem.objective,
            x0,
            method="SLSQP",
            constraints=problem.constraints(),
            options={"maxiter": maxiter, "ftol": 1e-7},
        )
        # the last SLSQP iterate may be slightly infeasible: shrink it (or fall back to the
        # start) until the dense check passes, and keep whichever is better
        candidates = []
        for x in (res.x, x0):
            fixed = problem.make_dense_feasible(x, rate_hz)
            if fixed is not None:
                candidates.append((problem.objective(fixed[0]), fixed[0], fixed[1]))
        if not candidates:
            final_values.append(float("nan"))
            continue
        f, xf, factor = min(candidates, key=lambda c: c[0])
        final_values.append(round(f, 6))
        msg = (
            f"start {k + 1}/{starts}: objective {f0:.3f} -> {f:.3f} "
            f"({res.nit} iterations, shrink {factor:.3f}, {res.message})"
        )
        log.info(msg)
        if progress is not None:
            progress(msg)
        if best is None or f < best[0]:
            best = (f, xf, factor)
    if best is None:
        raise TrajectoryError("no excitation candidate passed the dense limit check.")
    _, xbest, factor = best
    traj = problem.trajectory(xbest, periods)
    dense_n = int(min(4000, max(200, traj.period * 200.0)))
    return DesignResult(
        trajectory=traj,
        criterion=problem.criterion,
        design_grid=problem.criteria(traj),
        dense=problem.criteria(traj, dense_n),
        start_values=start_values,
        final_values=final_values,
        shrink=factor,
        seconds=time.perf_counter() - t_start,
        n_evals=problem.n_evals,
    )
