"""The session's time base checked and repaired, and its data-quality figures, streamed.

:func:`scan_session` makes three streamed passes (memory does not grow with the
session's length; per segment and per block of :data:`ident.session.timebase.BLOCK` samples
only a few numbers are kept):

1. times (and the ``cycle`` column): segments split at real gaps (more than
   ``max_gap_periods`` periods between consecutive valid samples: in ``cycle`` when
   the session has it, else in ``t`` unless a burst of stamps follows), every
   sample's slot ``k`` on a regular grid (the cycle counter, else
   :func:`ident.session.timebase.grid_labels`), block medians of
   ``t - k·T`` for the robust per-segment fit ``t = a + b·k``
   (:func:`ident.session.timebase.fit_grid`; its slope is held at the metadata's ``rate_hz``
   when the fit strays further from it than any clock drifts);
2. the data: stamp residuals against the fitted grid (p50 / p99 / max), the motion
   check of both time bases (:func:`ident.session.timebase.motion_residual`), and the
   data-quality counts (``stale`` and ``clipped`` columns, torque sitting at its
   largest magnitude, standstill);
3. (only when some segments are repaired and others not) the residuals of the times
   used.

Decision per segment (documented in the result's ``preprocessing.time_base``):

- stamps within ``uniform_tolerance`` of a period of the fitted grid are exact enough
  and left exactly as they are;
- otherwise the grid replaces the stamps when the recorded motion fits it at least as
  well as the stamps (:func:`ident.session.timebase.motion_residual`), else the stamps are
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
from dataclasses import dataclass
from typing import Any

import numpy as np

from ident.errors import TimeBaseError
from ident.session.files import Batch, Session
from ident.session.quality import QualityCounts, quality_figures
from ident.session.stats import valid_diffs
from ident.session.stream import SessionFile
from ident.session.timebase import (
    BLOCK,
    block_offsets,
    fit_blocks,
    fit_grid,
    grid_labels,
    motion_residual,
)
from ident.session.timebase_record import (
    N_BINS,
    REPAIRED,
    Segment,
    residual_hist,
    time_base_info,
)

__all__ = [
    "BROKEN_FRACTION",
    "BROKEN_SCATTER",
    "LATE_FRACTION",
    "RetimedSessionFile",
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
    """The optional columns the scan reads that the file has; none for a session built
    from arrays (its ``path`` names no file)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        names = set(pq.ParquetFile(path).schema_arrow.names)
    except (OSError, ValueError, pa.ArrowException):
        return ()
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


class _Pass1:
    """Segments, slots and block medians from the valid stamps (and cycles), in order."""

    def __init__(self, period: float, max_gap: float, has_cycle: bool,
                 declared: float | None) -> None:
        self.period, self.max_gap, self.has_cycle = period, max_gap, has_cycle
        self.declared = declared
        self.segments: list[Segment] = []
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
                self.segments.append(Segment(self._vi + c, 0, float(t[c])))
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

    def finish(self) -> list[Segment]:
        """Close the last segment and fit every segment's grid."""
        self._close(self._vi)
        for seg in self.segments:
            seg.a, seg.b = fit_grid(np.asarray(seg.k_mid), np.asarray(seg.med),
                                    np.asarray(seg.size), self.period,
                                    declared=self.declared)
        return self.segments


def _slots(seg: Segment, vi: np.ndarray, t: np.ndarray, cyc: np.ndarray | None,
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


def _pass2(source: Session | SessionFile, names: tuple[str, ...], segs: list[Segment],
           period: float) -> tuple[np.ndarray, float, QualityCounts]:
    """Residual histogram and max over all valid samples, per-segment figures, quality."""
    starts = np.array([s.start for s in segs], dtype=np.int64)
    hist = np.zeros(N_BINS + 1, dtype=np.int64)
    max_r = 0.0
    qual = QualityCounts(source.n)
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
            hist += residual_hist(r / period)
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


def _decide(seg: Segment, has_cycle: bool, period: float, tol: float) -> str:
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

    segs: tuple[Segment, ...]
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
            if seg.decision not in REPAIRED:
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


def _afterresidual_hist(source: Session | SessionFile, names: tuple[str, ...], segs: list[Segment],
                period: float) -> np.ndarray:
    """Residual histogram of the times used: 0 in repaired segments (pass 3)."""
    starts = np.array([s.start for s in segs], dtype=np.int64)
    hist = np.zeros(N_BINS + 1, dtype=np.int64)
    for b, extra, vi0 in _walk(source, names, data=False):
        t = b.t[b.valid]
        cyc = extra["cycle"][b.valid] if "cycle" in extra else None
        for si, a, c in _pieces(starts, vi0, t.shape[0]):
            seg = segs[si]
            if seg.decision in REPAIRED:
                hist[0] += c - a
                continue
            kk = _slots(seg, vi0 + np.arange(a, c), t[a:c], None if cyc is None else cyc[a:c],
                        period)
            hist += residual_hist((t[a:c] - seg.a - seg.b * kk) / period)
    return hist


def _mean_interval(source: Session | SessionFile, period: float) -> float:
    """Mean of the intervals between consecutive valid stamps within half a period of
    ``period`` (s): lost samples (whole periods) left out, symmetric jitter cancels.

    Sharper than the median interval, which lost samples bias (2 % lost, ±30 % jitter:
    +0.7 %), and the local grids of :func:`ident.session.timebase.block_offsets` need the
    period to a few 1e-3.
    """
    total, count = 0.0, 0
    for d in valid_diffs(source):
        near = d[np.abs(d - period) < 0.5 * period]
        total += float(near.sum())
        count += near.size
    return total / count if count else period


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
    if declared is None:
        period = _mean_interval(source, period)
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
    regular = [s for s in segs if s.decision in REPAIRED]
    if regular and len(regular) < len(segs):
        after = _afterresidual_hist(source, names, segs, period)
    elif regular:
        after = np.zeros_like(hist)
        after[0] = hist.sum()
    else:
        after = hist
    after_max = max((s.max_r for s in segs if s.decision not in REPAIRED), default=0.0)
    retime = _Retime(tuple(segs), np.array([s.start for s in segs], dtype=np.int64), period,
                     names)
    used = _retimed(source, retime) if regular else source
    time_base = time_base_info(source, segs, p1.gaps_periods, has_cycle, period,
                                uniform_tolerance, hist, max_r, after, after_max)
    for line in (time_base["statement"],):
        log.info("%s: %s", source.path.name, line)
    return Scan(used, time_base, quality_figures(qual, segs, source.meta, time_base))
