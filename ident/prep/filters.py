"""The signal stages of the preprocessing as free array functions (tested on their own).

* :func:`butterworth`: second-order sections of a low-pass Butterworth filter;
* :func:`lowpass`: zero-phase filtering (forward and backward, ``sosfiltfilt``): the
  magnitude response is ``|H(f)|²`` of the Butterworth, i.e.
  ``1 / (1 + (f/fc)^(2·order))``, the phase is exactly zero;
* :func:`differentiate`: second-order central differences on a uniform grid
  (``numpy.gradient``, second-order one-sided at the ends): exact for quadratics, error
  ``O(dt²)`` for smooth signals; amplifies noise by ``~1/dt``, hence filter first;
* :func:`resample`: a cubic spline through the true sample times evaluated on a uniform
  grid (error ``O(h⁴)`` for smooth signals).

All work along ``axis`` (default 0, the sample axis of stacked ``(N, n)`` arrays).
:mod:`ident.prep.preprocess` calls them through this module, so what is tested here is what
the identification uses.
"""

from __future__ import annotations

import numpy as np

__all__ = ["butterworth", "differentiate", "lowpass", "padlen_of", "resample"]


def butterworth(order: int, cutoff_hz: float, rate_hz: float) -> np.ndarray:
    """SOS ``(sections, 6)`` of a low-pass Butterworth of ``order`` at ``cutoff_hz``."""
    from scipy.signal import butter

    return np.asarray(butter(order, cutoff_hz, btype="low", fs=rate_hz, output="sos"))


def padlen_of(sos: np.ndarray) -> int:
    """Edge padding of :func:`lowpass` (samples): ``scipy``'s default for these sections."""
    return 3 * (2 * int(sos.shape[0]) + 1)


def lowpass(x: np.ndarray, sos: np.ndarray, *, axis: int = 0, padlen: int | None = None
            ) -> np.ndarray:
    """Zero-phase low-pass of ``x`` along ``axis`` with the sections ``sos``."""
    from scipy.signal import sosfiltfilt

    pad = padlen_of(sos) if padlen is None else padlen
    return np.asarray(sosfiltfilt(sos, x, axis=axis, padlen=pad))


def differentiate(x: np.ndarray, dt: float, *, axis: int = 0) -> np.ndarray:
    """``dx/dt`` along ``axis`` of samples ``dt`` seconds apart (central differences)."""
    return np.asarray(np.gradient(x, dt, axis=axis, edge_order=2))


def resample(t: np.ndarray, x: np.ndarray, grid: np.ndarray, *, axis: int = 0) -> np.ndarray:
    """Values of ``x`` (sampled at increasing times ``t``) on ``grid`` by a cubic spline."""
    from scipy.interpolate import CubicSpline

    return np.asarray(CubicSpline(t, x, axis=axis)(grid))
