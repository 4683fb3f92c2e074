"""What every estimator returns, and the stacked-QR solve they share."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from ident.errors import IdentificationError
from ident.estimators.lsq import JointLSQ

#: Largest condition number of the stacked (weighted) base regressor accepted.
MAX_COND = 1e12


@dataclass(frozen=True)
class Estimate:
    """One method's base-parameter estimate.

    Attributes:
        method: ``"ols"``, ``"wls"``, ``"wls-ga"``.
        base: ``(r,)`` base parameters (units of the base names).
        base_std: ``(r,)`` standard deviations, or ``None`` (the GA gives none).
        seconds: wall time of the method itself (s).
        extra: JSON-friendly details (plain floats/lists), per method.
    """

    method: str
    base: np.ndarray
    base_std: np.ndarray | None
    seconds: float
    extra: Mapping[str, Any] = field(default_factory=dict)

    def relative_std_pct(self) -> np.ndarray | None:
        """``100·std/|beta|`` per base parameter (inf where ``beta == 0``), or None."""
        if self.base_std is None:
            return None
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = 100.0 * self.base_std / np.abs(self.base)
        return np.where(self.base == 0.0, np.inf, rel)


def solve_stacked(
    lsq: JointLSQ, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise ``sum_j w_j^2 ||y_j - Phi_j beta||^2``; returns ``(beta, Rinv)``.

    ``Rinv`` is the inverse of the stacked triangular factor, so
    ``inv(Phi^T W Phi) == Rinv @ Rinv.T``.

    Raises:
        IdentificationError: the data do not determine every base parameter.
    """
    A, b = lsq.stacked(weights)
    Q, Rs = scipy.linalg.qr(A, mode="economic", check_finite=False)
    d = np.abs(np.diag(Rs))
    if d.size == 0 or d.max() == 0.0 or d.min() <= d.max() / MAX_COND:
        weak = int(np.argmin(d)) if d.size else 0
        raise IdentificationError(
            f"the data do not excite the base parameters (base parameter {weak} is not "
            f"determined; condition above {MAX_COND:.0e}): use a richer trajectory."
        )
    cond = float(np.linalg.cond(Rs))
    if not np.isfinite(cond) or cond > MAX_COND:
        raise IdentificationError(
            f"the base regressor is ill-conditioned (condition {cond:.3g} > {MAX_COND:.0e}): "
            "use a richer trajectory."
        )
    beta = scipy.linalg.solve_triangular(Rs, Q.T @ b)
    rinv = scipy.linalg.solve_triangular(Rs, np.eye(Rs.shape[0]))
    return beta, rinv


def train_rms(lsq: JointLSQ, beta: np.ndarray) -> np.ndarray:
    """Per-joint RMS torque residual ``(n,)`` N·m on the training data."""
    return np.sqrt(lsq.residual_ss(beta) / np.maximum(lsq.rows, 1))


def dof(lsq: JointLSQ) -> int:
    """Degrees of freedom of the stacked residual; raises if not positive."""
    total = int(np.sum(lsq.rows)) - lsq.r
    if total <= 0:
        raise IdentificationError(
            f"{int(np.sum(lsq.rows))} torque samples cannot determine {lsq.r} base parameters."
        )
    return total
