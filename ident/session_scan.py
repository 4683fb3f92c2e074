"""The session's time base checked and repaired, and its data-quality figures, streamed.

:func:`scan_session` makes three streamed passes (memory does not grow with the
session's length; per segment and per block of :data:`ident.timebase.BLOCK` samples
only a few numbers are kept):

1. times (and the ``cycle`` column): segments split at real gaps (more than
   ``max_gap_periods`` periods between consecutive valid samples: in ``cycle`` when
   the session has it, else in ``t`` unless a burst of stamps follows), every
   sample's slot ``k`` on a regular grid (the cycle counter, else
   :func:`ident.timebase.grid_labels`), block medians of
   ``t - k·T`` for the robust per-segment fit ``t = a + b·k``
   (:func:`ident.timebase.fit_grid`; its slope is held at the metadata's ``rate_hz``
   when the fit strays further from it than any clock drifts);
2. the data: stamp residuals against the fitted grid (p50 / p99 / max), the motion
   check of both time bases (:func:`ident.timebase.motion_residual`), and the
   data-quality counts (``stale`` and ``clipped`` columns, torque sitting at its
   largest magnitude, standstill);
3. (only when some segments are repaired and others not) the residuals of the times
   used.

Decision per segment (documented in the result's ``preprocessing.time_base``):

- stamps within ``uniform_tolerance`` of a period of the fitted grid are exact enough
  and left exactly as they are;
- otherwise the grid replaces the stamps when the recorded motion fits it at least as
  well as the stamps (:func:`ident.timebase.motion_residual`), else the stamps are
  kept (the samples were taken at their stamps, irregularly: preprocessing resamples);
- without a ``cycle`` column, stamps too far off the grid to be placed one by one (see
  below) whose motion fits regular samples in their order, spanning exactly as many
  slots as there are samples (none lost), are given the grid time of their place in
  order (``order``: a stalled logger's bursts);
- the time base is **too broken to identify from** (:class:`ident.errors.TimeBaseError`,
  exit 2) when the ``cycle`` column is not strictly increasing over the valid rows, or
  when, without a ``cycle`` column, more than :data:`BROKEN_FRACTION` of a segment's
  stamps lie :data:`BROKEN_SCATTER` of a period or more off the fitted grid (or two
  fall into one slot), so a sample's slot cannot be told, the recorded motion does not
  fit the stamps better than it fits regular samples in their order, and samples were
  lost (they do not span as many slots as there are samples), so their order does not
  place them either.

:class:`Scan.source` is the session with the repaired times: the same object when
nothing was repaired, else a copy whose :meth:`batches` give the grid times.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ident.errors import TimeBaseError
from ident.session import Batch, Session
from ident.session_stream import SessionFile
from ident.timebase import (
    BLOCK,
    block_offsets,
    fit_blocks,
    fit_grid,
    grid_labels,
    motion_residual,
)

__all__ = [
    "BROKEN_FRACTION",
    "BROKEN_SCATTER",
    "CLIP_RUN",
    "LATE_FRACTION",
    "STANDSTILL",
    "Scan",
    "scan_session",
]

log = logging.getLogger(__name__)

#: A stamp this fraction of a period or more off the grid cannot be given its slot
#: reliably (half a period is where the nearest slot becomes the neighbour's).
BROKEN_SCATTER = 0.45
#: Without a cycle column, a segment with more than this fraction of such stamps whose
#: stamps do not explain the motion better than the grid is too broken.
BROKEN_FRACTION = 0.01
#: Stamps more than this fraction of a period after their slot count as late.
LATE_FRACTION = 0.5
#: Joint speed (rad/s or m/s) below which a joint is at rest; a sample is at standstill
#: when every joint is.
STANDSTILL = 0.01
#: Torque at a joint's largest magnitude for this many consecutive samples is clipped.
CLIP_RUN = 10
#: Relative tolerance of "at the largest magnitude".
CLIP_TOL = 1e-9
#: Histogram of |residual| / period: log bins, this many per decade, from 1e-12.
_BINS_PER_DECADE = 200
_LOG_MIN = -12.0
_N_BINS = 16 * _BINS_PER_DECADE


@dataclass
class _Segment:
    """One segment: valid-sample indices ``start..stop``, slot of its first sample ``k0``,
    its block medians, the fit and the pass-2 figures."""

    start: int
    k0: int
    t_first: float
    stop: int = 0
    lost: int = 0  # empty slots inside the segment
    collisions: int = 0  # samples given their predecessor's slot (no cycle column)
    last_offset: float | None = None  # offset of the last block's local grid (no cycle)
    k_mid: list[float] = field(default_factory=list)
    med: list[float] = field(default_factory=list)
    size: list[float] = field(default_factory=list)
    a: float = 0.0
    b: float = 0.0
    max_r: float = 0.0
    off_grid: int = 0  # |r| >= BROKEN_SCATTER periods
    late: int = 0  # r > LATE_FRACTION periods
    motion_stamps: float = 0.0
    motion_grid: float = 0.0
    motion_order: float = 0.0  # times by sample order (every slot taken, none lost)
    k_min: int = 2**62  # slots spanned on the fitted grid (pass 2)
    k_max: int = -(2**62)
    decision: str = "as_given"
    last_k: int | None = None

    @property
    def n(self) -> int:
        return self.stop - self.start


class _Columns:
    """Optional extra columns of the session file, read row group by row group and handed
    out for consecutive row ranges (a batch may straddle row groups)."""

    def __init__(self, path: Any, names: tuple[str, ...]) -> None:
        import pyarrow.parquet as pq

        self._pf = pq.ParquetFile(path) if names else None
        self.names = names
        self._rg = 0
        self._lo = 0
        self._buf: dict[str, np.ndarray] = {nm: np.empty(0) for nm in names}

    def take(self, start: int, size: int) -> dict[str, np.ndarray]:
        if self._pf is None:
            return {}
        while self._lo + self._buf[self.names[0]].shape[0] < start + size:
            table = self._pf.read_row_group(self._rg, columns=list(self.names), use_threads=False)
            self._rg += 1
            cut = max(0, start - self._lo)
            for nm in self.names:
                col = table.column(nm)
                arr = np.asarray(col.fill_null(-1 if nm == "cycle" else nm == "valid")
                                 .to_numpy(zero_copy_only=False))
                self._buf[nm] = np.concatenate([self._buf[nm][cut:], arr])
            self._lo += cut
        a = start - self._lo
        return {nm: self._buf[nm][a : a + size] for nm in self.names}


def _extra_names(path: Any) -> tuple[str, ...]:
    import pyarrow.parquet as pq

    names = set(pq.ParquetFile(path).schema_arrow.names)
    return tuple(nm for nm in ("cycle", "stale", "clipped", "valid") if nm in names)


def _walk(source: Session | SessionFile, names: tuple[str, ...], *, data: bool
          ) -> Iterator[tuple[Batch, dict[str, np.ndarray], int]]:
    """``(batch, extra columns of its rows, valid index of its first valid row)``."""
    cols = _Columns(source.path, names)
    vi = 0
    for b in source.batches(data=data):
        extra = cols.take(b.start, b.t.shape[0])
        yield b, extra, vi
        vi += int(np.count_nonzero(b.valid))


@dataclass(frozen=True)
class Scan:
    """What :func:`scan_session` found: ``time_base`` and ``quality`` (JSON-ready dicts
    for the result) and ``source``, the session to preprocess (times repaired)."""

    source: Session | SessionFile
    time_base: dict[str, Any]
    quality: dict[str, Any]


def _hist(r_over_t: np.ndarray) -> np.ndarray:
    x = np.abs(r_over_t)
    with np.errstate(divide="ignore"):
        b = np.floor((np.log10(np.maximum(x, 1e-300)) - _LOG_MIN) * _BINS_PER_DECADE)
    b = np.clip(b, -1, _N_BINS - 1).astype(np.int64) + 1  # bin 0: below 1e-12
    return np.bincount(b, minlength=_N_BINS + 1)


def _quantile(hist: np.ndarray, p: float) -> float:
    """Upper edge of the bin holding the ``p`` quantile (fraction of a period)."""
    total = int(hist.sum())
    if total == 0:
        return 0.0
    j = int(np.searchsorted(np.cumsum(hist), math.ceil(p * total)))
    if j == 0:
        return 0.0
    return float(10.0 ** (_LOG_MIN + j / _BINS_PER_DECADE))


def _figures(hist: np.ndarray, max_r: float, period: float) -> dict[str, Any]:
    p50, p99 = _quantile(hist, 0.5), _quantile(hist, 0.99)
    return {
        "p50_s": _round(p50 * period), "p99_s": _round(p99 * period), "max_s": _round(max_r),
        "p50_pct": _round(100 * p50), "p99_pct": _round(100 * p99),
        "max_pct": _round(100 * max_r / period),
    }


def _round(x: float, digits: int = 4) -> float:
    if x == 0 or not math.isfinite(x):
        return float(x) if math.isfinite(x) else 0.0
    return float(f"{x:.{digits}g}")


class _Pass1:
    """Segments, slots and block medians from the valid stamps (and cycles), in order."""

    def __init__(self, period: float, max_gap: float, has_cycle: bool,
                 declared: float | None) -> None:
        self.period, self.max_gap, self.has_cycle = period, max_gap, has_cycle
        self.declared = declared
        self.segments: list[_Segment] = []
        self.gaps_periods: list[float] = []
        self._t = np.empty(0)  # pending samples of the current segment (< BLOCK)
        self._k = np.empty(0, dtype=np.int64)
        self._last_t = math.nan
        self._last_cycle: int | None = None
        self._vi = 0

    def add(self, t: np.ndarray, cyc: np.ndarray | None, rows: np.ndarray) -> None:
        """The valid stamps ``t`` (B,) s of the next batch, their cycles and file rows."""
        if t.size == 0:
            return
        k: np.ndarray | None = None
        if self.has_cycle:
            assert cyc is not None
            k = cyc.astype(np.int64)
            first = self._last_cycle if self._last_cycle is not None else int(k[0]) - 1
            prev = np.r_[first, k[:-1]]
            dk = k - prev
            bad = np.flatnonzero(dk < 1)
            if bad.size:
                i = int(bad[0])
                raise TimeBaseError(
                    f"the time base is too broken to identify from: column cycle is not "
                    f"strictly increasing over the valid rows at row {int(rows[i])} "
                    f"({int(prev[i])} then {int(k[i])}), so the samples cannot be placed on "
                    "the SYNC grid.")
            cuts = np.flatnonzero(dk > self.max_gap)
            if self._last_cycle is None:
                cuts = np.r_[0, cuts]
            gaps = dk[cuts].astype(float)
        else:
            dt = t - np.r_[self._last_t, t[:-1]]
            cuts = np.flatnonzero(~(dt <= self.max_gap * self.period))  # nan: the first
            # a hole followed by a burst (the next stamp less than half a period later) is
            # a stalled logger catching up, not lost samples: no cut
            nxt = np.minimum(cuts + 1, t.size - 1)
            burst = (cuts + 1 < t.size) & (dt[nxt] < 0.5 * self.period) & np.isfinite(dt[cuts])
            cuts = cuts[~burst]
            gaps = dt[cuts] / self.period
        lo = 0
        for j, c in enumerate([*cuts.tolist(), t.size]):
            if c > lo:
                self._extend(t[lo:c], None if k is None else k[lo:c])
            if c < t.size:
                self._close(self._vi + c)
                if self.segments and math.isfinite(gaps[j]):
                    self.gaps_periods.append(float(gaps[j]))
                self.segments.append(_Segment(self._vi + c, 0, float(t[c])))
            lo = c
        self._vi += t.size
        self._last_t = float(t[-1])
        if k is not None:
            self._last_cycle = int(k[-1])

    def _extend(self, t: np.ndarray, k: np.ndarray | None) -> None:
        self._t = np.r_[self._t, t]
        if k is not None:
            self._k = np.r_[self._k, k]
        full = (self._t.size // BLOCK) * BLOCK
        if full:
            self._blocks(self._t[:full], None if k is None else self._k[:full])
            self._t = self._t[full:]
            self._k = self._k[full:] if k is not None else self._k

    def _blocks(self, t: np.ndarray, k: np.ndarray | None) -> None:
        seg = self.segments[-1]
        if k is None:
            off = block_offsets(t, self.period, BLOCK, seg.last_offset)
            seg.last_offset = float(off[-1])
            k = grid_labels(t, off, self.period, BLOCK)
        if seg.last_k is None:
            seg.k0 = int(k[0])
            dk = np.diff(k)
        else:
            dk = np.diff(np.r_[seg.last_k, k])
        seg.collisions += int(np.count_nonzero(dk < 1))
        seg.lost += int(np.sum(np.maximum(dk - 1, 0)))
        seg.last_k = int(k[-1])
        km, med, size = fit_blocks(k - seg.k0, t, self.period, BLOCK)
        seg.k_mid.extend(km.tolist())
        seg.med.extend(med.tolist())
        seg.size.extend(size.tolist())

    def _close(self, stop: int) -> None:
        if not self.segments:
            return
        if self._t.size:
            self._blocks(self._t, self._k if self.has_cycle else None)
        self._t = np.empty(0)
        self._k = np.empty(0, dtype=np.int64)
        self.segments[-1].stop = stop

    def finish(self) -> list[_Segment]:
        """Close the last segment and fit every segment's grid."""
        self._close(self._vi)
        for seg in self.segments:
            seg.a, seg.b = fit_grid(np.asarray(seg.k_mid), np.asarray(seg.med),
                                    np.asarray(seg.size), self.period,
                                    declared=self.declared)
        return self.segments


def _slots(seg: _Segment, vi: np.ndarray, t: np.ndarray, cyc: np.ndarray | None,
           period: float) -> np.ndarray:
    """Slots ``k - k0`` (B,) of valid samples ``vi`` (valid indices) of segment ``seg``
    (after pass 1: the cycle column, else the nearest slot of the fitted grid)."""
    if cyc is not None:
        return cyc.astype(np.int64) - seg.k0
    if seg.decision == "order":  # no sample lost: the place in order is the slot
        return (vi - seg.start).astype(np.int64)
    # the nearest slot of the fitted grid (pass 1's local grids gave the fit its labels)
    return np.rint((t - seg.a) / seg.b).astype(np.int64)


def _pieces(starts: np.ndarray, vi0: int, count: int) -> Iterator[tuple[int, int, int]]:
    """``(segment, a, b)``: positions ``a..b`` of the batch's valid samples in one segment."""
    if count == 0:
        return
    vi = vi0 + np.arange(count)
    seg_of = np.searchsorted(starts, vi, side="right") - 1
    bounds = np.flatnonzero(np.diff(seg_of)) + 1
    for a, b in zip(np.r_[0, bounds], np.r_[bounds, count], strict=True):
        yield int(seg_of[a]), int(a), int(b)


class _Quality:
    """Data-quality counts over the valid samples, batch by batch (pass 2)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.rows = self.used = self.invalid = 0
        self.stale = self.stale_valid = self.clipped = self.clipped_valid = 0
        self.standstill = self.speed_samples = 0
        self.batch_max: list[np.ndarray] = []  # per batch: (n,) largest |tau|
        self.batch_at: list[np.ndarray] = []  # (n,) samples within CLIP_TOL of it
        self.batch_run: list[np.ndarray] = []  # (n,) longest run of those

    def rows_of(self, b: Batch, extra: dict[str, np.ndarray]) -> None:
        self.rows += b.t.shape[0]
        self.used += int(np.count_nonzero(b.valid))  # valid and in the phase asked for
        self.invalid += (int(np.count_nonzero(~extra["valid"].astype(bool)))
                         if "valid" in extra else 0)
        for name in ("stale", "clipped"):
            if name in extra:
                flag = extra[name].astype(bool)
                setattr(self, name, getattr(self, name) + int(flag.sum()))
                setattr(self, f"{name}_valid", getattr(self, f"{name}_valid")
                        + int((flag & b.valid).sum()))

    def torque(self, tau: np.ndarray) -> None:
        if tau.shape[0] == 0:
            return
        mag = np.abs(tau)
        m = mag.max(axis=0)
        at = mag >= m * (1.0 - CLIP_TOL)
        self.batch_max.append(m)
        self.batch_at.append(at.sum(axis=0))
        self.batch_run.append(np.array([_longest_run(at[:, j]) for j in range(self.n)]))

    def speed(self, dq: np.ndarray) -> None:
        self.speed_samples += dq.shape[0]
        self.standstill += int(np.count_nonzero(np.all(np.abs(dq) < STANDSTILL, axis=1)))

    def clip_figures(self) -> tuple[list[int], list[int]]:
        """Per joint: samples at its largest |tau|, longest run of them."""
        if not self.batch_max:
            return [0] * self.n, [0] * self.n
        mx = np.vstack(self.batch_max)
        top = mx.max(axis=0)
        near = mx >= top * (1.0 - CLIP_TOL)
        at = np.where(near, np.vstack(self.batch_at), 0).sum(axis=0)
        run = np.where(near, np.vstack(self.batch_run), 0).max(axis=0)
        return [int(x) for x in at], [int(x) for x in run]


def _longest_run(x: np.ndarray) -> int:
    if not x.any():
        return 0
    d = np.diff(np.r_[0, x.astype(np.int8), 0])
    return int((np.flatnonzero(d == -1) - np.flatnonzero(d == 1)).max())


def _pass2(source: Session | SessionFile, names: tuple[str, ...], segs: list[_Segment],
           period: float) -> tuple[np.ndarray, float, _Quality]:
    """Residual histogram and max over all valid samples, per-segment figures, quality."""
    starts = np.array([s.start for s in segs], dtype=np.int64)
    hist = np.zeros(_N_BINS + 1, dtype=np.int64)
    max_r = 0.0
    qual = _Quality(source.n)
    carry: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for b, extra, vi0 in _walk(source, names, data=True):
        qual.rows_of(b, extra)
        assert b.q is not None and b.tau is not None
        v = b.valid
        t, q = b.t[v], b.q[v]
        qual.torque(b.tau[v])
        cyc = extra["cycle"][v] if "cycle" in extra else None
        for si, a, c in _pieces(starts, vi0, t.shape[0]):
            seg = segs[si]
            tt, qq = t[a:c], q[a:c]
            kk = _slots(seg, vi0 + np.arange(a, c), tt, None if cyc is None else cyc[a:c],
                        period)
            g = seg.a + seg.b * kk
            seg.k_min = min(seg.k_min, int(kk.min()))
            seg.k_max = max(seg.k_max, int(kk.max()))
            r = tt - g
            hist += _hist(r / period)
            ar = np.abs(r)
            seg.max_r = max(seg.max_r, float(ar.max()))
            seg.off_grid += int(np.count_nonzero(ar >= BROKEN_SCATTER * period))
            seg.late += int(np.count_nonzero(r > LATE_FRACTION * period))
            if si in carry:
                pt, pg, pq = carry[si]
                tt, g, qq = np.r_[pt, tt], np.r_[pg, g], np.vstack([pq, qq])
            order = np.arange(qq.shape[0], dtype=float)  # a grid by sample order
            ms, mg, mo = motion_residual(qq, tt, g, order)
            seg.motion_stamps += ms
            seg.motion_grid += mg
            seg.motion_order += mo
            speeds = c - a - (0 if si in carry else 1)  # ending at this piece's samples
            if speeds > 0:
                qual.speed(np.diff(qq[-speeds - 1 :], axis=0)
                           / np.diff(tt[-speeds - 1 :])[:, None])
            carry = {si: (tt[-2:], g[-2:], qq[-2:])}
    max_r = max((s.max_r for s in segs), default=0.0)
    return hist, max_r, qual


def _decide(seg: _Segment, has_cycle: bool, period: float, tol: float) -> str:
    """``as_given`` (exact enough), ``grid`` (repaired), ``order`` (repaired by the
    samples' order), ``stamps`` (kept: the motion fits them better), ``broken`` or
    ``short`` (too few samples to fit)."""
    if seg.n < 2 * BLOCK:
        return "short"
    if seg.max_r <= tol * period:
        return "as_given"
    if not has_cycle and (seg.collisions or seg.off_grid > BROKEN_FRACTION * seg.n):
        # slots unknown stamp by stamp; the samples are regular if the motion fits their
        # order at least as well as their stamps: then, if they span exactly as many
        # slots as there are samples, none was lost and each one's place in order is its
        # slot; else where the lost ones were cannot be told
        if seg.motion_order > seg.motion_stamps:
            return "stamps"
        return "order" if seg.k_max - seg.k_min + 1 == seg.n else "broken"
    return "grid" if seg.motion_grid <= seg.motion_stamps else "stamps"


@dataclass(frozen=True)
class _Retime:
    """Which segments get their grid times, and how to compute them for a batch."""

    segs: tuple[_Segment, ...]
    starts: np.ndarray
    period: float
    names: tuple[str, ...]

    def times(self, b: Batch, extra: dict[str, np.ndarray], vi0: int) -> np.ndarray:
        v = b.valid
        t = b.t.copy()
        tv = t[v]
        cyc = extra["cycle"][v] if "cycle" in extra else None
        for si, a, c in _pieces(self.starts, vi0, tv.shape[0]):
            seg = self.segs[si]
            if seg.decision not in _REPAIRED:
                continue
            kk = _slots(seg, vi0 + np.arange(a, c), tv[a:c],
                        None if cyc is None else cyc[a:c], self.period)
            tv[a:c] = seg.a + seg.b * kk
        t[v] = tv
        return t


@dataclass(frozen=True)
class RetimedSessionFile(SessionFile):
    """A :class:`SessionFile` whose valid rows carry the repaired times, streamed."""

    retime: _Retime | None = None

    def batches(self, *, data: bool = True) -> Iterator[Batch]:
        assert self.retime is not None
        cols = _Columns(self.path, tuple(nm for nm in self.retime.names if nm == "cycle"))
        # (only the cycle column: the file's valid flags are in the batches already)
        vi = 0
        for b in super().batches(data=data):
            extra = cols.take(b.start, b.t.shape[0])
            t = self.retime.times(b, extra, vi)
            vi += int(np.count_nonzero(b.valid))
            yield dataclasses.replace(b, t=t)


def _retimed(source: Session | SessionFile, retime: _Retime) -> Session | SessionFile:
    if isinstance(source, SessionFile):
        fields = {f.name: getattr(source, f.name) for f in dataclasses.fields(SessionFile)}
        return RetimedSessionFile(**fields, retime=retime)
    t = source.t.copy()
    cols = _Columns(source.path, tuple(nm for nm in retime.names if nm == "cycle"))
    vi = 0
    for b in source.batches(data=False):
        extra = cols.take(b.start, b.t.shape[0])
        t[b.start : b.start + b.t.shape[0]] = retime.times(b, extra, vi)
        vi += int(np.count_nonzero(b.valid))
    return dataclasses.replace(source, t=t)


def _after_hist(source: Session | SessionFile, names: tuple[str, ...], segs: list[_Segment],
                period: float) -> np.ndarray:
    """Residual histogram of the times used: 0 in repaired segments (pass 3)."""
    starts = np.array([s.start for s in segs], dtype=np.int64)
    hist = np.zeros(_N_BINS + 1, dtype=np.int64)
    for b, extra, vi0 in _walk(source, names, data=False):
        t = b.t[b.valid]
        cyc = extra["cycle"][b.valid] if "cycle" in extra else None
        for si, a, c in _pieces(starts, vi0, t.shape[0]):
            seg = segs[si]
            if seg.decision in _REPAIRED:
                hist[0] += c - a
                continue
            kk = _slots(seg, vi0 + np.arange(a, c), t[a:c], None if cyc is None else cyc[a:c],
                        period)
            hist += _hist((t[a:c] - seg.a - seg.b * kk) / period)
    return hist


#: Decisions that replace the stamps by grid times.
_REPAIRED = ("grid", "order")

_STATEMENTS = {
    "as_given": "the stamps lie on a regular grid (within {tol:.0%} of a period) and are used "
                "exactly as recorded",
    "grid": "the stamps scatter around a regular grid that the recorded motion fits better; "
            "every sample was given its time on the grid fitted {how}",
    "order": "the stamps could not be placed slot by slot (stalls or bursts) but no "
             "sample was lost: every sample was given the time of its place in order on "
             "the regular grid fitted to the stamps",
    "stamps": "the stamps are not on a regular grid but the recorded motion fits them better "
              "than a grid: they are used as recorded (irregular samples are resampled)",
    "mixed": "segments differ (see 'segment_decisions'): {parts}",
    "off": "the time base was not checked (repair_time_base = false); t is used as recorded",
}


def scan_session(source: Session | SessionFile, period: float, max_gap_periods: float,
                 uniform_tolerance: float, *, repair: bool = True) -> Scan:
    """Check (and with ``repair`` repair) the time base; gather the data-quality counts.

    ``period``: the nominal sample interval (s); ``max_gap_periods``: longer gaps split
    segments; ``uniform_tolerance``: stamps within this fraction of a period of the
    fitted grid are left as they are. Raises :class:`TimeBaseError` (one sentence naming
    the file) when the time base is too broken to identify from (module doc).
    """
    names = _extra_names(source.path)
    has_cycle = "cycle" in names
    rate = source.meta.get("rate_hz")
    declared = (1.0 / float(rate) if isinstance(rate, int | float) and rate > 0
                and abs(1.0 / rate - period) < 0.05 * period else None)
    p1 = _Pass1(period, max_gap_periods, has_cycle, declared)
    try:
        for b, extra, _ in _walk(source, tuple(nm for nm in names if nm == "cycle"),
                                 data=False):
            v = b.valid
            p1.add(b.t[v], extra["cycle"][v] if has_cycle else None,
                   b.start + np.flatnonzero(v))
    except TimeBaseError as exc:
        raise TimeBaseError(f"{source.path}: {exc}") from None
    segs = p1.finish()
    hist, max_r, qual = _pass2(source, names, segs, period)
    for seg in segs:
        seg.decision = _decide(seg, has_cycle, period, uniform_tolerance) if repair else "off"
    broken = [s for s in segs if s.decision == "broken"]
    if broken:
        s = broken[0]
        raise TimeBaseError(
            f"{source.path}: the time base is too broken to identify from: without a cycle "
            f"column, {100 * (s.off_grid + s.collisions) / s.n:.0f} % of the {s.n} stamps "
            f"from t = {s.t_first:.6g} s lie {BROKEN_SCATTER:.0%} of a period or more off a "
            f"regular {1 / period:.6g} Hz grid or share a slot, so their slots cannot be "
            "told, the recorded motion does not fit the stamps better than regular samples "
            "in their order, and samples were lost, so their order does not place them.")
    regular = [s for s in segs if s.decision in _REPAIRED]
    if regular and len(regular) < len(segs):
        after = _after_hist(source, names, segs, period)
    elif regular:
        after = np.zeros_like(hist)
        after[0] = hist.sum()
    else:
        after = hist
    after_max = max((s.max_r for s in segs if s.decision not in _REPAIRED), default=0.0)
    retime = _Retime(tuple(segs), np.array([s.start for s in segs], dtype=np.int64), period,
                     names)
    used = _retimed(source, retime) if regular else source
    time_base = _time_base_info(source, segs, p1.gaps_periods, has_cycle, period,
                                uniform_tolerance, hist, max_r, after, after_max)
    for line in (time_base["statement"],):
        log.info("%s: %s", source.path.name, line)
    return Scan(used, time_base, _quality_info(qual, segs, source.meta, time_base))


def _method(segs: list[_Segment]) -> str:
    kinds = {s.decision for s in segs if s.decision != "short"} or {"as_given"}
    return kinds.pop() if len(kinds) == 1 else "mixed"


def _time_base_info(source: Session | SessionFile, segs: list[_Segment], gaps: list[float],
                    has_cycle: bool, period: float, tol: float, hist: np.ndarray,
                    max_r: float, after: np.ndarray, after_max: float) -> dict[str, Any]:
    method = _method(segs)
    how = ("to the cycle counter (t = t0 + cycle·T per segment)" if has_cycle
           else "by the nearest slot of the local grid (t = t0 + k·T per segment)")
    counts: dict[str, int] = {}
    for s in segs:
        counts[s.decision] = counts.get(s.decision, 0) + 1
    parts = ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
    statement = _STATEMENTS[method].format(tol=tol, how=how, parts=parts)
    timing = source.meta.get("timing")
    if isinstance(timing, dict):
        t_note = (f"t was obtained by the writer as {timing.get('t_source', 'unknown')!r} "
                  "(timing block)")
    else:
        t_note = "the session has no 'timing' block: t was taken as given"
    fitted = [s.b for s in segs if s.decision in _REPAIRED]
    return {
        "method": method,
        "statement": f"{t_note}; {statement}.",
        "slots_from": "cycle column" if has_cycle else "stamps (nearest grid slot)",
        "period_s": period,
        "fitted_period_s": (float(np.median(fitted)) if fitted else None),
        "segments": len(segs),
        "segment_decisions": counts,
        "gaps": len(gaps),
        "gap_periods_max": _round(max(gaps)) if gaps else 0.0,
        "lost_samples": int(sum(s.lost for s in segs)),
        "repaired_samples": int(sum(s.n for s in segs if s.decision in _REPAIRED)),
        "late_stamps": int(sum(s.late for s in segs)),
        "off_grid_stamps": int(sum(s.off_grid for s in segs)),
        "jitter_before": _figures(hist, max_r, period),
        "jitter_after": _figures(after, after_max, period),
        "motion_check": {
            "stamps_over_grid": _round(_ratio(sum(s.motion_stamps for s in segs),
                                              sum(s.motion_grid for s in segs)), 3),
            "meaning": "sum of squared neighbour-interpolation residuals of q with the "
                       "stamps over that with the fitted grid (> 1: the grid fits the "
                       "motion better)",
        },
        "timing": timing if isinstance(timing, dict) else None,
    }


def _ratio(a: float, b: float) -> float:
    if b > 0:
        return a / b
    return 1.0 if a == 0 else math.inf


def _quality_info(qual: _Quality, segs: list[_Segment], meta: dict[str, Any],
                  time_base: dict[str, Any]) -> dict[str, Any]:
    at, run = qual.clip_figures()
    timing = meta.get("timing") if isinstance(meta.get("timing"), dict) else {}
    assert isinstance(timing, dict)
    return {
        "rows": qual.rows,
        "used_rows": qual.used,
        "invalid_rows": qual.invalid,
        "skipped_sync_slots": timing.get("skipped_sync_slots"),
        "lost_samples": time_base["lost_samples"],
        "stale_rows_meta": timing.get("stale_rows"),
        "ambiguous_answers_meta": timing.get("ambiguous_answers"),
        "stale_rows": qual.stale,
        "stale_rows_valid": qual.stale_valid,
        "clipped_rows": qual.clipped,
        "clipped_rows_valid": qual.clipped_valid,
        "torque_at_max_samples": at,
        "torque_at_max_longest_run": run,
        "standstill_fraction": _round(qual.standstill / qual.speed_samples
                                      if qual.speed_samples else 0.0, 3),
    }
