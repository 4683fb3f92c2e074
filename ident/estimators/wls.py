"""Weighted least squares with Gautier's per-joint weights.

1. OLS gives ``b_ols``;
2. ``sigma_j^2 = ||y_j - Phi_j b_ols||^2 / (rows_j - r_j)`` where ``r_j`` is the
   number of base parameters joint ``j``'s rows determine (the rank of ``R_j``);
3. every row of joint ``j`` is weighted by ``1/sigma_j`` and the weighted problem
   is solved again.

``base_std`` from ``s^2 inv(Phi^T W Phi)``, ``W = diag(1/sigma_j^2)``, where
``s^2`` is the a-posteriori variance of the weighted residual (≈ 1 when the
weights are right). A joint whose residual is exactly zero (noise-free data)
gets ``sigma_j`` floored at ``SIGMA_FLOOR`` times the largest one (or 1 when all
are zero, which makes WLS equal OLS).
"""

from __future__ import annotations

import time

import numpy as np

from ident.errors import IdentificationError
from ident.estimators.common import Estimate, dof, solve_stacked, train_rms
from ident.estimators.lsq import JointLSQ

#: Relative floor of a joint's sigma (see the module docstring).
SIGMA_FLOOR = 1e-9
#: Relative tolerance for the rank ``r_j`` of one joint's factor ``R_j``.
RANK_TOL = 1e-10


def joint_sigma(lsq: JointLSQ, beta: np.ndarray) -> np.ndarray:
    """Gautier's per-joint residual standard deviation ``(n,)`` N·m at ``beta``."""
    rss = lsq.residual_ss(beta)
    sig = np.empty(lsq.n)
    for j in range(lsq.n):
        s = np.linalg.svd(lsq.R[j], compute_uv=False)
        r_j = int(np.sum(s > RANK_TOL * s[0])) if s.size and s[0] > 0 else 0
        free = int(lsq.rows[j]) - r_j
        if free <= 0:
            raise IdentificationError(
                f"joint {j + 1} has {int(lsq.rows[j])} samples for {r_j} base parameters: "
                "record a longer session."
            )
        sig[j] = np.sqrt(rss[j] / free)
    top = float(sig.max())
    if top == 0.0:
        return np.ones(lsq.n)
    return np.maximum(sig, SIGMA_FLOOR * top)


def wls(lsq: JointLSQ) -> Estimate:
    """Weighted least squares (see the module docstring); ``extra["sigma"]`` per joint."""
    t0 = time.perf_counter()
    beta_ols, _ = solve_stacked(lsq)
    sigma = joint_sigma(lsq, beta_ols)
    w = 1.0 / sigma
    beta, rinv = solve_stacked(lsq, w)
    s2 = float(np.sum(lsq.residual_ss(beta) * w**2)) / dof(lsq)
    std = np.sqrt(s2 * np.sum(rinv * rinv, axis=1))
    seconds = time.perf_counter() - t0
    return Estimate(
        method="wls",
        base=beta,
        base_std=std,
        seconds=seconds,
        extra={
            "sigma": sigma.tolist(),
            "weights": w.tolist(),
            "weighted_sigma2": s2,
            "train_rms": train_rms(lsq, beta).tolist(),
        },
    )
