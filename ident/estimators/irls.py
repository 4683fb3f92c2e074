"""Robust WLS by iteratively reweighted least squares (Huber), against outliers and saturation.

Least squares gives every torque sample the same say, so a few gross errors (a dropped
current reading, a drive at its torque limit, a collision) move the estimate. IRLS
re-solves the weighted problem with each sample's weight
``u = min(1, k / |r / sigma_j|)`` (Huber, ``k`` = :data:`HUBER_K`: 95 % efficiency on
Gaussian noise), ``r`` its residual at the previous estimate and ``sigma_j`` the joint's
robust residual scale (``1.4826 · median|r|``, from a histogram of the previous pass),
starting from WLS; rows are also weighted per joint by ``1/sigma_j`` as in WLS.

The data are streamed again for every iteration (the factors of a weighted problem are
not those of the unweighted one): ``stream(beta, sigma)`` is the caller's pass, which
returns the reweighted :class:`ident.estimators.lsq.JointLSQ` and the per-joint residual
quantiles. Right choice: data with outliers or saturated stretches; on clean Gaussian
noise it gives WLS's answer at a few passes' cost.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ident.estimators.common import Estimate, dof, solve_stacked, train_rms
from ident.estimators.lsq import JointLSQ

__all__ = ["HUBER_K", "ITERATIONS", "huber_weights", "irls"]

#: Huber's tuning constant (in robust standard deviations).
HUBER_K = 1.345
#: Reweighting passes after the WLS start.
ITERATIONS = 3


def huber_weights(r: np.ndarray, sigma: np.ndarray, k: float = HUBER_K) -> np.ndarray:
    """Huber weights ``(N, n)`` of residuals ``r (N, n)`` scaled by ``sigma (n,)``."""
    a = np.abs(np.asarray(r, dtype=float)) / np.asarray(sigma, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(a > k, k / a, 1.0)
    return np.where(np.isfinite(w), w, 0.0)


def irls(stream: Callable[[np.ndarray, np.ndarray], tuple[JointLSQ, np.ndarray]],
         start: Estimate, sigma0: np.ndarray, *, iterations: int = ITERATIONS) -> Estimate:
    """Huber IRLS from ``start`` (WLS) with joint scales ``sigma0`` (n,) N·m.

    ``stream(beta, sigma)`` -> ``(lsq_u, mad)``: the problem with every row weighted by
    ``sqrt(huber_weights(r, sigma))`` at ``beta``, and the per-joint median absolute
    residual at ``beta``.
    """
    t0 = time.perf_counter()
    beta = np.asarray(start.base, dtype=float)
    sigma = np.asarray(sigma0, dtype=float)
    history = []
    lsq_u = None
    for _ in range(max(1, iterations)):
        lsq_u, mad = stream(beta, sigma)
        robust = 1.4826 * np.asarray(mad, dtype=float)
        sigma = np.where(robust > 0, robust, sigma)
        w = 1.0 / sigma
        beta_new, _ = solve_stacked(lsq_u, w)
        history.append(float(np.max(np.abs(beta_new - beta) / np.maximum(np.abs(beta), 1e-12))))
        beta = beta_new
    assert lsq_u is not None
    w = 1.0 / sigma
    beta, rinv = solve_stacked(lsq_u, w)
    s2 = float(np.sum(lsq_u.residual_ss(beta) * w**2)) / dof(lsq_u)
    std = np.sqrt(s2 * np.sum(rinv * rinv, axis=1))
    return Estimate(method="irls", base=beta, base_std=std, seconds=time.perf_counter() - t0,
                    extra={"weights": "huber", "huber_k": HUBER_K,
                           "iterations": len(history), "sigma": sigma.tolist(),
                           "max_rel_change": history,
                           "weighted_train_rms": train_rms(lsq_u, beta).tolist()})
