"""PC-WLS: weighted least squares over the FULL parameters, constrained to be physical.

The data only determine the base parameters ``beta = beta_map @ P``, but the
consistency conditions (:mod:`ident.model.consistency`: every link's pseudo-inertia PSD,
``Im, fc, fv >= 0``) are on the full 13·n vector ``P``. So PC-WLS solves

    min_P  Σ_j w_j² ||z_j - R_j·[beta_map·P; e]||²  +  λ·||Nᵀ(P - P_urdf)||²
    s.t.   J_j(P) ⪰ 0,  Im_j, fc_j, fv_j >= 0 (and fc_neg >= 0),  optional
           |P_i - P_urdf,i| <= bound·max(|P_urdf,i|, floor) on the inertial ones

with the WLS weights ``w_j = 1/sigma_j`` of :func:`ident.estimators.wls`, ``(R_j, z_j)``
the streamed :class:`ident.estimators.lsq.JointLSQ` of the extended base regressor (so the fit
term equals the weighted torque residual up to a constant), ``e`` the friction
extras, ``N`` a basis of the null space of ``beta_map`` and a tiny ``λ`` (:data:`REG`,
the fit being scaled to unit norm) that only picks one full vector among those with
the same base (it cannot move the base). Solved by cvxpy with Clarabel (an
interior-point conic solver; the LMIs are 4×4 PSD cones).

The method's base is ``beta_map @ P`` of the solution, so its full ``parameters``
reproduce it exactly.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from ident.errors import IdentificationError
from ident.estimators.common import Estimate, train_rms
from ident.estimators.lsq import JointLSQ
from ident.estimators.wls import joint_sigma

__all__ = ["REG", "pc_wls"]

#: Clarabel's tolerances (tighter than its 1e-8 defaults: noise-free data are fit to 1e-6).
SOLVER_TOL = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12,
              "tol_ktratio": 1e-10, "max_iter": 400}
#: Weight of the pull towards the URDF values, relative to the mean diagonal of the fit.
REG = 1e-8


def pc_wls(lsq: JointLSQ, design: Any, *, bound: float | None = None,
           sigma: np.ndarray | None = None) -> Estimate:
    """Physically consistent WLS (module docstring). ``bound``: optional relative box
    around the URDF's inertial values (e.g. 0.5 for ±50 %)."""
    import cvxpy as cp

    from ident.estimators.common import solve_stacked
    from ident.model.consistency import lmi_constraints
    from ident.model.params import N_INERTIAL, N_PARAMS, model_parameters

    t0 = time.perf_counter()
    robot, base, fr = design.robot, design.base, design.friction
    n, k = robot.n, design.k
    if sigma is None:
        beta_ols, _ = solve_stacked(lsq)
        sigma = joint_sigma(lsq, beta_ols)
    w = 1.0 / np.asarray(sigma, dtype=float)
    A, b = lsq.stacked(w)
    # scale rows to unit size for the solver; the minimiser does not change
    s_obj = 1.0 / max(float(np.linalg.norm(A, 2)), 1e-300)
    A, b = A * s_obj, b * s_obj
    bmap = np.asarray(base.beta_map)
    prior = model_parameters(robot)
    P = cp.Variable(N_PARAMS * n)
    xe = cp.Variable(n * k) if k else None
    beta = bmap @ P if xe is None else cp.hstack([bmap @ P, xe])
    fit = cp.sum_squares(A @ beta - b)
    # the pull acts on the directions the data do not see only (the null space of
    # beta_map), so it never biases the base parameters
    import scipy.linalg

    null = scipy.linalg.null_space(bmap)
    obj = fit + REG * cp.sum_squares(null.T @ (P - prior))
    cons = lmi_constraints(cp, P, n, fr, xe)
    if bound is not None:
        for j in range(n):
            sl = slice(N_PARAMS * j, N_PARAMS * j + N_INERTIAL)
            half = bound * np.maximum(np.abs(prior[sl]), 1e-3)
            cons += [P[sl] >= prior[sl] - half, P[sl] <= prior[sl] + half]
    prob = cp.Problem(cp.Minimize(obj), cons)
    try:
        with warnings.catch_warnings():  # an inaccurate solve is recorded as status
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL, **SOLVER_TOL)
    except cp.error.SolverError as exc:
        raise IdentificationError(f"pc-wls: the conic solver failed ({exc}).") from exc
    if P.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
        raise IdentificationError(f"pc-wls: no physically consistent solution ({prob.status}).")
    p13 = np.asarray(P.value, dtype=float)
    ex = np.asarray(xe.value, dtype=float) if xe is not None else np.zeros(0)
    x = np.concatenate([bmap @ p13, ex])
    seconds = time.perf_counter() - t0
    return Estimate(
        method="pc-wls",
        base=x,
        base_std=None,
        seconds=seconds,
        extra={
            "full_parameters": np.concatenate([p13, ex]).tolist(),
            "solver": "cvxpy/CLARABEL",
            "status": str(prob.status),
            "sigma": np.asarray(sigma, dtype=float).tolist(),
            "bound": bound,
            "regularisation": REG,
            "train_rms": train_rms(lsq, x).tolist(),
        },
    )
