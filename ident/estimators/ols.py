"""Ordinary least squares over all joints' torque rows."""

from __future__ import annotations

import time

import numpy as np

from ident.estimators.common import Estimate, dof, solve_stacked, train_rms
from ident.estimators.lsq import JointLSQ


def ols(lsq: JointLSQ) -> Estimate:
    """``argmin sum_j ||y_j - Phi_j beta||^2``.

    ``base_std`` from ``sigma^2 inv(Phi^T Phi)`` with the pooled residual variance
    ``sigma^2 = sum_j rss_j / (sum_j rows_j - r)`` (N·m)².
    """
    t0 = time.perf_counter()
    beta, rinv = solve_stacked(lsq)
    sigma2 = float(np.sum(lsq.residual_ss(beta))) / dof(lsq)
    std = np.sqrt(sigma2 * np.sum(rinv * rinv, axis=1))
    seconds = time.perf_counter() - t0
    return Estimate(
        method="ols",
        base=beta,
        base_std=std,
        seconds=seconds,
        extra={"sigma2": sigma2, "train_rms": train_rms(lsq, beta).tolist()},
    )
