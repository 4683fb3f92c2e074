"""Checking and repairing a session's time base: free functions over arrays.

A logger's stamp ``t`` may scatter around the instants the samples were really taken
(host-arrival stamping, a master that stalls); differentiation and resampling then take
the scatter for motion. Two models of the truth are compared per segment (a run of
samples without a gap of more than ``max_gap_periods`` periods):

- the stamps as given (the samples were taken at their stamps, maybe irregularly);
- a regular grid ``t = a + b·k``, with ``k`` the sample's slot on it: the ``cycle``
  column when the session has one, else the nearest slot of the local grid
  (:func:`grid_labels`); whole lost periods stay gaps in ``k``.

The grid is fitted robustly (:func:`fit_grid`: medians of blocks of consecutive
samples, then an iteratively reweighted line through them), so a few stamps late by
tens of milliseconds do not move it. Which model the recorded motion supports is
decided by :func:`motion_residual`: the positions, interpolated from their neighbours
at each candidate's times, are matched by the true time base to the order of the
curvature, and by a wrong one only to the order of velocity × stamp error.

Shapes: ``t``, ``k`` (N,) s and slots; ``q`` (N, n) rad (or m). Times in seconds.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "BLOCK",
    "MAX_DRIFT",
    "block_offsets",
    "fit_blocks",
    "fit_grid",
    "grid_labels",
    "motion_residual",
]

#: Samples per block for the grid's phase (:func:`block_offsets`) and for the block
#: medians the line is fitted through (:func:`fit_grid`).
BLOCK = 64
#: A fitted period further than this fraction from the declared one is no clock's drift
#: (crystals drift by tens of ppm): the grid's slope is then taken as declared, and only
#: its offset is fitted (the stamps carry steps, e.g. slots a master skipped).
MAX_DRIFT = 1e-3


def block_offsets(t: np.ndarray, period: float, block: int = BLOCK,
                  previous: float | None = None) -> np.ndarray:
    """Offset (s) of the local regular grid in every block of ``block`` consecutive stamps.

    ``t`` (N,) s, one segment's (or a part of it's) stamps; returns ``(ceil(N / block),)``:
    the circular mean of the stamps' phase against ``period``, unwrapped from block to
    block (and from ``previous``, the offset of the block before ``t[0]`` when given), so
    slow drift of the clock against the nominal period is followed. Stamps jittering by
    less than half a period around the grid give its offset to a small fraction of it.
    """
    t = np.asarray(t, dtype=float)
    nb = -(-t.shape[0] // block)
    out = np.empty(nb)
    w = 2.0 * math.pi / period
    ref = previous
    for j in range(nb):
        tb = t[j * block : (j + 1) * block]
        # phase relative to the block's first stamp keeps the arguments small
        t0 = float(tb[0])
        z = np.exp(1j * w * (tb - t0)).mean()
        c = t0 + math.atan2(z.imag, z.real) / w
        if ref is not None:
            c += period * round((ref - c) / period)
        out[j] = ref = c
    return out


def grid_labels(t: np.ndarray, offsets: np.ndarray, period: float,
                block: int = BLOCK) -> np.ndarray:
    """Slot index ``k`` (N,) int64 of every stamp on the local grids of its block.

    ``offsets`` from :func:`block_offsets` for the same ``t`` and ``block``; stamp ``i``
    gets ``round((t_i - offsets[i // block]) / period)``. Stamps within half a period of
    their slot get the right one; a lost sample leaves its slot empty.
    """
    t = np.asarray(t, dtype=float)
    idx = np.arange(t.shape[0]) // block
    return np.rint((t - offsets[idx]) / period).astype(np.int64)


def fit_blocks(k: np.ndarray, t: np.ndarray, period: float,
               block: int = BLOCK) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Block medians ``(k_mid, offset, size)`` of ``t - k·period`` for :func:`fit_grid`.

    ``k`` (N,) slots, ``t`` (N,) s; each of the outputs is ``(ceil(N / block),)``: the
    mean slot, the median offset (s) and the number of samples of every block.
    """
    k = np.asarray(k, dtype=np.int64)
    t = np.asarray(t, dtype=float)
    nb = -(-t.shape[0] // block)
    k_mid, off, size = np.empty(nb), np.empty(nb), np.empty(nb)
    for j in range(nb):
        s = slice(j * block, (j + 1) * block)
        kb = k[s]
        k_mid[j] = float(kb.mean())
        off[j] = float(np.median(t[s] - kb * period))
        size[j] = kb.shape[0]
    return k_mid, off, size


def fit_grid(k_mid: np.ndarray, offset: np.ndarray, size: np.ndarray, period: float, *,
             declared: float | None = None, iterations: int = 20) -> tuple[float, float]:
    """Robust line ``t = a + b·k`` through block medians; returns ``(a, b)`` (s, s/slot).

    ``k_mid``, ``offset``, ``size`` from :func:`fit_blocks` (concatenated over the
    blocks of one segment). Iteratively reweighted least squares with Tukey's biweight
    (scale: 4.685 × 1.4826 × the median absolute residual, floored at 1e-4 of the
    period), weighted by block size, starting from the median offset with the nominal
    slope; blocks hit by a stall get weight 0. ``period``: the period the offsets were
    taken against (s). ``declared``: the period the writer declared (its ``rate_hz``),
    if any; when the fitted period is further than :data:`MAX_DRIFT` from it, the slope
    is taken as ``declared`` and ``a`` is the weighted median offset against it.
    """
    k_mid = np.asarray(k_mid, dtype=float)
    y = np.asarray(offset, dtype=float)
    wsize = np.asarray(size, dtype=float)
    alpha, beta = float(np.median(y)), 0.0
    if k_mid.shape[0] >= 2 and np.ptp(k_mid) > 0:
        kc = k_mid - k_mid.mean()
        for _ in range(iterations):
            r = y - alpha - beta * kc
            scale = max(4.685 * 1.4826 * float(np.median(np.abs(r))), 1e-4 * period)
            u = r / scale
            w = wsize * np.where(np.abs(u) < 1.0, (1.0 - u**2) ** 2, 0.0)
            sw = w.sum()
            if sw <= 0:
                break
            km = float((w * kc).sum() / sw)
            ym = float((w * y).sum() / sw)
            skk = float((w * (kc - km) ** 2).sum())
            new_beta = float((w * (kc - km) * (y - ym)).sum() / skk) if skk > 0 else 0.0
            new_alpha = ym - new_beta * km
            done = abs(new_beta - beta) * max(1.0, float(np.ptp(kc))) < 1e-9 * period and \
                abs(new_alpha - alpha) < 1e-9 * period
            alpha, beta = new_alpha, new_beta
            if done:
                break
        alpha -= beta * float(k_mid.mean())
    if declared is not None and abs(period + beta - declared) > MAX_DRIFT * declared:
        return _weighted_median(y - (declared - period) * k_mid, wsize), float(declared)
    return alpha, float(period + beta)


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    order = np.argsort(x, kind="stable")
    cum = np.cumsum(w[order])
    return float(x[order][int(np.searchsorted(cum, cum[-1] / 2.0))])


def motion_residual(q: np.ndarray, *times: np.ndarray) -> list[float]:
    """Sum of squared interpolation residuals of ``q`` for each candidate time base.

    ``q`` (N, n) positions of consecutive samples of one segment; every ``times`` (N,) s
    increasing (a candidate with repeated times scores infinity). For each candidate,
    sample ``i`` is predicted linearly from ``i - 1`` and ``i + 1`` at its time; returns
    one sum (rad², or m²) per candidate over the interior samples and joints. The true
    time base leaves only the curvature term (about ``h²·ddq / 8``); a wrong one adds
    ``dq ×`` its stamp error.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[0] < 3:
        return [0.0 for _ in times]
    if q.ndim == 1:
        q = q[:, None]
    out = []
    dq = q[2:] - q[:-2]
    for tt in times:
        tt = np.asarray(tt, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = ((tt[1:-1] - tt[:-2]) / (tt[2:] - tt[:-2]))[:, None]
            r = q[1:-1] - q[:-2] - dq * frac
            total = float(np.sum(r * r))
        out.append(total if math.isfinite(total) else math.inf)
    return out
