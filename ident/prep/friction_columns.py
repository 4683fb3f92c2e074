"""The friction columns preprocessing builds on the grid, and their text for the result.

:func:`coulomb_column` makes the Coulomb regressor ``s(dq)`` (or ``|s(dq)|``, or the
Stribeck column ``s(dq)·exp(-(dq/vs)²)``) on the uniform grid, treated exactly like
tau (taken at the true sample times and resampled by the same spline when the samples
were resampled); :func:`sign_text` describes the sign function used in the result's
``preprocessing.coulomb_regressor``. Used by :mod:`ident.prep.preprocess`.
"""

from __future__ import annotations

import numpy as np

from ident.config import PreprocessSettings
from ident.model.friction import HOLD_WINDOW_S, coulomb_sign
from ident.prep import filters

__all__ = ["coulomb_column", "sign_text"]


def coulomb_column(grid: np.ndarray, dqf: np.ndarray, ts: np.ndarray, *, resampled: bool,
                   kind: str = "sign", v0: float = 0.0, absolute: bool = False,
                   vs: float | None = None, held: np.ndarray | None = None) -> np.ndarray:
    """The Coulomb regressor ``sign(dq)`` on the grid, treated exactly like tau.

    When the samples were resampled, the measured torque's friction steps were seen
    at the true sample times ``ts`` and then spline-resampled; so ``sign(dq)`` is
    taken at ``ts`` too and resampled by the same spline (parallel resampling),
    otherwise a step smeared by the resampling would bias the estimate.
    ``held``: where the recorded position has held (:func:`ident.model.friction.position_held`)
    at ``ts``; the threshold sign is 0 only there.
    """
    def fn(v: np.ndarray) -> np.ndarray:
        sg = coulomb_sign(v, kind, v0, held)
        if vs is not None:  # the Stribeck column
            return sg * np.exp(-((v / vs) ** 2))
        return np.abs(sg) if absolute else sg

    if not resampled:
        return fn(dqf)
    from scipy.interpolate import CubicSpline

    dq_at_samples = CubicSpline(grid, dqf, axis=0)(ts)
    return filters.resample(ts, fn(dq_at_samples), grid)


def sign_text(s: PreprocessSettings) -> str:
    if s.coulomb_sign == "tanh":
        return f"tanh(dq/{s.coulomb_v0:g})"
    if s.coulomb_sign == "threshold":
        return (f"sign(dq), 0 at standstill: |dq| < {s.coulomb_v0:g} rad/s where the "
                f"recorded position has held for {HOLD_WINDOW_S:g} s")
    return "sign(dq)"
