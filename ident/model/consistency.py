"""Physical consistency of identified parameters (Wensing, Kim, Slotine 2017).

A link's 10 inertial parameters (contract order ``m, mx, my, mz, Ixx, Iyy, Izz, Ixy,
Ixz, Iyz``, about the joint frame's origin) are physically realisable by a mass
distribution iff its *pseudo-inertia*

    J = [[Σ, h], [hᵀ, m]],   Σ = ½ tr(I) 1 - I,   h = (mx, my, mz)

is positive semidefinite (:func:`pseudo_inertia`). A joint's rotor inertia ``Im`` and
friction levels ``fc`` (``fc_pos``, ``fc_neg``), ``fv`` must not be negative: a negative
one makes the model inject energy.

Only base parameters are identified, so a *base* solution is consistent when some full
vector reproduces it and satisfies every condition: :func:`check_base` decides that with
a small conic program (cvxpy, Clarabel) that minimises the violations, and names the
links and terms that cannot be made consistent. :func:`check_full` checks one full
vector directly (the URDF export needs that).
"""

from __future__ import annotations

import logging
import warnings
from typing import Any

import numpy as np

from ident.model.params import I_FC, I_FV, I_IM, N_INERTIAL, N_PARAMS

__all__ = ["TOL", "BaseCheck", "check_base", "check_full", "lmi_constraints", "pseudo_inertia"]

log = logging.getLogger(__name__)

#: Violations smaller than this (kg·m², N·m, N·m·s/rad) count as consistent (solver noise).
TOL = 1e-6


def pseudo_inertia(p10: np.ndarray) -> np.ndarray:
    """``(..., 10)`` contract-order inertial parameters -> ``(..., 4, 4)`` pseudo-inertia."""
    p = np.asarray(p10, dtype=float)
    m, hx, hy, hz, ixx, iyy, izz, ixy, ixz, iyz = np.moveaxis(p, -1, 0)
    half_tr = 0.5 * (ixx + iyy + izz)
    J = np.zeros((*p.shape[:-1], 4, 4))
    J[..., 0, 0], J[..., 1, 1], J[..., 2, 2] = half_tr - ixx, half_tr - iyy, half_tr - izz
    J[..., 0, 1] = J[..., 1, 0] = -ixy
    J[..., 0, 2] = J[..., 2, 0] = -ixz
    J[..., 1, 2] = J[..., 2, 1] = -iyz
    J[..., 0, 3] = J[..., 3, 0] = hx
    J[..., 1, 3] = J[..., 3, 1] = hy
    J[..., 2, 3] = J[..., 3, 2] = hz
    J[..., 3, 3] = m
    return J


def _friction_terms(friction: Any) -> list[tuple[str, int | None]]:
    """``(name, index among the 13 or None for an extra)`` that must not be negative."""
    out: list[tuple[str, int | None]] = [("Im", I_IM), ("fv", I_FV)]
    out.append(("fc_pos", I_FC) if friction.asymmetric else ("fc", I_FC))
    if friction.asymmetric:
        out.append(("fc_neg", None))
    return out


def check_full(joint_names: Any, friction: Any, p_ext: np.ndarray, tol: float = TOL
               ) -> list[dict[str, Any]]:
    """Inconsistencies of one extended full vector: ``[{joint, what}]`` (empty: consistent)."""
    n = len(joint_names)
    p = np.asarray(p_ext, dtype=float)
    p13 = p[: N_PARAMS * n].reshape(n, N_PARAMS)
    ex = p[N_PARAMS * n:].reshape(n, -1) if friction.extra_linear else np.zeros((n, 0))
    out: list[dict[str, Any]] = []
    eig = np.linalg.eigvalsh(pseudo_inertia(p13[:, :N_INERTIAL]))
    for j, name in enumerate(joint_names):
        if eig[j, 0] < -tol:
            out.append({"joint": name, "what": "pseudo-inertia not PSD",
                        "min_eigenvalue": float(eig[j, 0])})
        for term, idx in _friction_terms(friction):
            v = p13[j, idx] if idx is not None else ex[j, friction.extra_linear.index(term)]
            if v < -tol:
                out.append({"joint": name, "what": f"negative {term}", "value": float(v)})
    return out


def lmi_constraints(cp: Any, p13: Any, n: int, friction: Any, xe: Any) -> list[Any]:
    """cvxpy constraints: every link's pseudo-inertia PSD, rotor inertia and friction >= 0.

    ``p13``: cvxpy variable ``(13n,)``; ``xe``: the extras ``(n·k,)`` (or None).
    """
    cons = []
    for j in range(n):
        cons.append(_J(cp, p13, j) >> 0)
        for term, idx in _friction_terms(friction):
            if idx is not None:
                cons.append(p13[N_PARAMS * j + idx] >= 0)
            elif xe is not None:
                k = len(friction.extra_linear)
                cons.append(xe[k * j + friction.extra_linear.index(term)] >= 0)
    return cons


def _J(cp: Any, p: Any, j: int) -> Any:
    o = N_PARAMS * j
    m, hx, hy, hz = p[o], p[o + 1], p[o + 2], p[o + 3]
    ixx, iyy, izz, ixy, ixz, iyz = (p[o + k] for k in range(4, 10))
    ht = 0.5 * (ixx + iyy + izz)
    return cp.bmat([
        [ht - ixx, -ixy, -ixz, hx],
        [-ixy, ht - iyy, -iyz, hy],
        [-ixz, -iyz, ht - izz, hz],
        [hx, hy, hz, m],
    ])


def check_base(design: Any, x: np.ndarray, tol: float = TOL
               ) -> tuple[bool, list[dict[str, Any]], np.ndarray | None]:
    """Is the extended base solution ``x`` physically consistent? (:class:`BaseCheck`)."""
    return BaseCheck(design, tol)(x)


class BaseCheck:
    """The consistency program of one design, built once and solved for many bases.

    Solves ``min Σ t_j + Σ u`` over full vectors ``P`` reproducing ``x`` exactly
    (``beta_map @ P = x[:r]``) with ``J_j(P) + t_j·1 ⪰ 0`` and every non-negative term
    ``+ u >= 0`` (plus a tiny pull of ``P`` towards the URDF, which picks one vector
    among those with the same base). Calling it with ``x`` returns ``(consistent,
    inconsistent, P_ext)``: the links / terms whose slack stays above ``tol``, and the
    extended full vector found (consistent when the list is empty). ``x`` enters as a
    cvxpy parameter, so the problem is compiled once per design.
    """

    def __init__(self, design: Any, tol: float = TOL) -> None:
        import cvxpy as cp

        from ident.model.params import model_parameters

        self.design, self.tol = design, tol
        robot, base, fr = design.robot, design.base, design.friction
        n, r = robot.n, base.rank
        k = len(fr.extra_linear)
        self._beta = cp.Parameter(r)
        self._xe = cp.Parameter(n * k) if k else None
        self._w = cp.Parameter(nonneg=True)
        self._P = P = cp.Variable(N_PARAMS * n)
        self._t = t = cp.Variable(n, nonneg=True)
        self._terms = terms = _friction_terms(fr)
        self._u = u = cp.Variable((n, len(terms)), nonneg=True)
        cons = [np.asarray(base.beta_map) @ P == self._beta]
        eye = np.eye(4)
        for j in range(n):
            cons.append(_J(cp, P, j) + t[j] * eye >> 0)
            for c, (term, idx) in enumerate(terms):
                if idx is not None:
                    cons.append(P[N_PARAMS * j + idx] + u[j, c] >= 0)
                elif self._xe is not None:
                    cons.append(self._xe[k * j + fr.extra_linear.index(term)] + u[j, c] >= 0)
        prior = model_parameters(robot)
        obj = cp.sum(t) + cp.sum(u) + self._w * cp.sum_squares(P - prior)
        self._prob = cp.Problem(cp.Minimize(obj), cons)

    def __call__(self, x: np.ndarray) -> tuple[bool, list[dict[str, Any]], np.ndarray | None]:
        import cvxpy as cp

        robot, r = self.design.robot, self.design.base.rank
        x = np.asarray(x, dtype=float)
        self._beta.value = x[:r]
        if self._xe is not None:
            self._xe.value = x[r:]
        self._w.value = 1e-9 / max(1.0, float(np.abs(x[:r]).max()))
        try:
            with warnings.catch_warnings():  # an inaccurate solve is recorded as status
                warnings.simplefilter("ignore", UserWarning)
                self._prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as exc:
            log.warning("consistency check failed to solve (%s)", exc)
            return False, [{"joint": "-", "what": f"check failed ({exc})"}], None
        P, t, u = self._P, self._t, self._u
        if P.value is None or t.value is None or u.value is None:
            return False, [{"joint": "-", "what": f"check failed ({self._prob.status})"}], None
        tv, uv = np.asarray(t.value, dtype=float), np.asarray(u.value, dtype=float)
        out: list[dict[str, Any]] = []
        for j, name in enumerate(robot.joint_names):
            if tv[j] > self.tol:
                out.append({"joint": name, "what": "pseudo-inertia not PSD",
                            "slack": float(tv[j])})
            for c, (term, _) in enumerate(self._terms):
                if uv[j, c] > self.tol:
                    out.append({"joint": name, "what": f"negative {term}",
                                "slack": float(uv[j, c])})
        p_ext = np.concatenate([np.asarray(P.value, dtype=float), x[r:]])
        return not out, out, p_ext
