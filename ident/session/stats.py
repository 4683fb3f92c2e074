"""Exact statistics of a session taken in a few streamed passes, with bounded memory.

What :mod:`ident.prep.preprocess` needs to know of a session before it filters anything:
the median interval between valid samples (exact, by radix selection over the bit
patterns), the segments split at gaps (with their first and last times and whether
their samples are uniform), and the velocity spectrum for the default cutoff. Each
works on a :class:`ident.session.files.Session` in memory or on a
:class:`ident.session.stream.SessionFile` streamed block by block, with the same result.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np

from ident.session.files import Session
from ident.session.stream import SessionFile

__all__ = [
    "SELECT_CAP",
    "SPECTRUM_POINTS",
    "SessionData",
    "grid_positions",
    "kth_smallest",
    "median",
    "segment_bounds",
    "valid_blocks",
    "valid_diffs",
    "valid_times",
    "velocity_bandwidth_hz",
]

#: What preprocessing reads: a session in memory or a session file streamed.
SessionData = Session | SessionFile


def valid_times(source: SessionData) -> Iterator[np.ndarray]:
    """Times of the valid rows (s), block by block."""
    for b in source.batches(data=False):
        yield b.t[b.valid]


def valid_diffs(source: SessionData) -> Iterator[np.ndarray]:
    """Intervals between consecutive valid samples (s), block by block."""
    last: np.ndarray | None = None
    for t in valid_times(source):
        if t.size == 0:
            continue
        yield np.diff(t) if last is None else np.diff(np.r_[last, t])
        last = t[-1:]


#: Candidates at most this many are selected in memory by :func:`kth_smallest`.
SELECT_CAP = 1 << 16


def kth_smallest(values: Callable[[], Iterator[np.ndarray]], k: int) -> float:
    """The ``k``-th smallest (0-based) of positive finite floats streamed by ``values()``.

    Exact, in a few passes with bounded memory: positive IEEE doubles sort like their
    bit patterns, so 16-bit digits of the patterns are histogrammed from the top until
    at most :data:`SELECT_CAP` candidates remain, which are then selected directly.
    """
    prefix, bits = 0, 0  # candidates: patterns whose top `bits` bits equal prefix

    def candidates() -> Iterator[np.ndarray]:
        for x in values():
            keys = np.ascontiguousarray(x, dtype=np.float64).view(np.uint64)
            yield keys if bits == 0 else keys[(keys >> np.uint64(64 - bits)) == prefix]

    while True:
        shift = np.uint64(64 - bits - 16)
        hist = np.zeros(1 << 16, dtype=np.int64)
        for keys in candidates():
            digits = ((keys >> shift) & np.uint64(0xFFFF)).astype(np.intp)
            hist += np.bincount(digits, minlength=1 << 16)
        cum = np.cumsum(hist)
        d = int(np.searchsorted(cum, k, side="right"))
        k -= int(cum[d - 1]) if d else 0
        prefix, bits = (prefix << 16) | d, bits + 16
        if bits == 64:
            return float(np.array([prefix], dtype=np.uint64).view(np.float64)[0])
        if hist[d] <= SELECT_CAP:
            pool = np.concatenate([np.zeros(0, np.uint64), *candidates()])
            return float(np.partition(pool, k)[k : k + 1].view(np.float64)[0])


def median(values: Callable[[], Iterator[np.ndarray]], count: int) -> float:
    """``np.median`` of ``count`` positive floats streamed by ``values()``, exactly."""
    k = count // 2
    if count % 2:
        return kth_smallest(values, k)
    lo = kth_smallest(values, k - 1)
    # the k-th is lo again if more than k values are <= lo, else the least value above it:
    # one pass instead of a second selection
    at_most, above = 0, math.inf
    for x in values():
        at_most += int(np.count_nonzero(x <= lo))
        bigger = x[x > lo]
        if bigger.size:
            above = min(above, float(bigger.min()))
    return (lo + (lo if at_most > k else above)) / 2.0


#: The velocity spectrum for the default cutoff is estimated on at most this many
#: samples of the uniform grid (every D-th grid sample of longer sessions).
SPECTRUM_POINTS = 1 << 16


def grid_positions(source: SessionData, rate: float) -> tuple[float, int, int]:
    """``(t0, L, D)``: the valid samples' uniform grid ``t0 + arange(L) / rate`` and the
    decimation ``D`` that keeps it under :data:`SPECTRUM_POINTS` samples."""
    t0 = t1 = math.nan
    for t in valid_times(source):
        if t.size:
            t0 = float(t[0]) if math.isnan(t0) else t0
            t1 = float(t[-1])
    length = int((t1 - t0) * rate) + 1
    return t0, length, max(1, math.ceil(length / SPECTRUM_POINTS))


def velocity_bandwidth_hz(source: SessionData, rate: float, fraction: float) -> float:
    """Frequency below which ``fraction`` of the velocity spectrum's energy lies (Hz).

    Positions are interpolated linearly onto the uniform grid (every D-th sample of it,
    :func:`grid_positions`) while the session streams by; the spectrum is taken joint
    by joint.
    """
    t0, length, dec = grid_positions(source, rate)
    grid = t0 + np.arange(0, length, dec) / rate
    qs = np.empty((grid.size, source.n))
    done = 0
    last_t: np.ndarray | None = None
    last_q: np.ndarray | None = None
    for t, q in valid_blocks(source):
        if last_t is not None and last_q is not None:
            t, q = np.r_[last_t, t], np.vstack([last_q, q])
        stop = int(np.searchsorted(grid, t[-1], side="right"))
        if stop > done:
            for k in range(source.n):
                qs[done:stop, k] = np.interp(grid[done:stop], t, q[:, k])
            done = stop
        last_t, last_q = t[-1:], q[-1:]
    if done < grid.size and last_t is not None and last_q is not None:
        for k in range(source.n):  # grid points past the last sample by rounding
            qs[done:, k] = np.interp(grid[done:], last_t, last_q[:, k])
    f = np.fft.rfftfreq(grid.size, dec / rate)
    window = np.hanning(grid.size)
    columns = []
    for k in range(source.n):
        x = qs[:, k] - qs[:, k].mean()
        vel = np.abs(np.fft.rfft(x * window)) ** 2 * f**2
        total = vel.sum()
        if total > 0:
            columns.append(vel / total)
    if not columns:
        return float(f[-1])
    energy = np.column_stack(columns).mean(axis=1)
    cum = np.cumsum(energy)
    return float(f[min(int(np.searchsorted(cum, fraction)), len(f) - 1)])


def valid_blocks(source: SessionData) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``(t, q)`` of the valid rows, block by block."""
    for b in source.batches():
        assert b.q is not None
        if b.valid.any():
            yield b.t[b.valid], b.q[b.valid]


def segment_bounds(
    source: SessionData, nominal: float, max_gap_periods: float, period: float, tol: float
) -> list[tuple[int, int, float, float, bool]]:
    """``(start, stop, t_first, t_last, uniform intervals)`` of every segment (indices among
    the valid samples), as :func:`segments_of` splits them, in one streamed pass."""
    out: list[tuple[int, int, float, float, bool]] = []
    start, t_first, uniform = 0, math.nan, True
    base = 0  # valid-sample index of tt[0]
    prev: np.ndarray | None = None
    for t in valid_times(source):
        if t.size == 0:
            continue
        tt = t if prev is None else np.r_[prev, t]
        if prev is None:
            t_first = float(t[0])
        d = np.diff(tt)  # d[j]: interval from sample base + j to base + j + 1
        lo = 0
        for j in np.flatnonzero(d > max_gap_periods * nominal).tolist():
            uniform = uniform and bool(np.all(np.abs(d[lo:j] - period) <= tol * period))
            out.append((start, base + j + 1, t_first, float(tt[j]), uniform))
            start, t_first, uniform, lo = base + j + 1, float(tt[j + 1]), True, j + 1
        uniform = uniform and bool(np.all(np.abs(d[lo:] - period) <= tol * period))
        base += tt.shape[0] - 1
        prev = tt[-1:]
    if prev is not None:
        out.append((start, base + 1, t_first, float(prev[0]), uniform))
    return out
