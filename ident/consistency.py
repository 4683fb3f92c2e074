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

from ident.params import I_FC, I_FV, I_IM, N_INERTIAL, N_PARAMS

__all__ = ["TOL", "check_base", "check_full", "lmi_constraints", "pseudo_inertia"]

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
    """Is the extended base solution ``x`` physically consistent?

    Solves ``min Σ t_j + Σ u`` over full vectors ``P`` reproducing ``x`` exactly
    (``beta_map @ P = x[:r]``) with ``J_j(P) + t_j·1 ⪰ 0`` and every non-negative term
    ``+ u >= 0``. Returns ``(consistent, inconsistent, P_ext)``: the links / terms whose
    slack stays above ``tol``, and the extended full vector found (consistent when the
    list is empty).
    """
    import cvxpy as cp

    robot, base, fr = design.robot, design.base, design.friction
    n, r = robot.n, base.rank
    x = np.asarray(x, dtype=float)
    xe_val = x[r:]
    P = cp.Variable(N_PARAMS * n)
    t = cp.Variable(n, nonneg=True)
    terms = _friction_terms(fr)
    u = cp.Variable((n, len(terms)), nonneg=True)
    cons = [np.asarray(base.beta_map) @ P == x[:r]]
    eye = np.eye(4)
    k = len(fr.extra_linear)
    for j in range(n):
        cons.append(_J(cp, P, j) + t[j] * eye >> 0)
        for c, (term, idx) in enumerate(terms):
            if idx is not None:
                cons.append(P[N_PARAMS * j + idx] + u[j, c] >= 0)
            else:
                cons.append(xe_val[k * j + fr.extra_linear.index(term)] + u[j, c] >= 0)
    # a tiny pull towards the URDF's values picks one full vector among the many
    from ident.params import model_parameters

    prior = model_parameters(robot)
    scale = max(1.0, float(np.abs(x[:r]).max()))
    obj = cp.sum(t) + cp.sum(u) + 1e-9 / scale * cp.sum_squares(P - prior)
    prob = cp.Problem(cp.Minimize(obj), cons)
    try:
        with warnings.catch_warnings():  # an inaccurate solve is recorded as status
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        log.warning("consistency check failed to solve (%s)", exc)
        return False, [{"joint": "-", "what": f"check failed ({exc})"}], None
    if P.value is None or t.value is None or u.value is None:
        return False, [{"joint": "-", "what": f"check failed ({prob.status})"}], None
    tv, uv = np.asarray(t.value, dtype=float), np.asarray(u.value, dtype=float)
    out: list[dict[str, Any]] = []
    for j, name in enumerate(robot.joint_names):
        if tv[j] > tol:
            out.append({"joint": name, "what": "pseudo-inertia not PSD", "slack": float(tv[j])})
        for c, (term, _) in enumerate(terms):
            if uv[j, c] > tol:
                out.append({"joint": name, "what": f"negative {term}", "slack": float(uv[j, c])})
    p_ext = np.concatenate([np.asarray(P.value, dtype=float), xe_val])
    return not out, out, p_ext
