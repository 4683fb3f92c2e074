"""Filtering, resampling, differentiation and trimming of a session.

First the time base is checked and, where the stamps scatter around a regular grid,
repaired (:mod:`ident.session.scan`; reported in ``info["time_base"]``).

Steps, per segment (a run of valid samples with no gap longer than
``max_gap_periods`` nominal periods; segments are never interpolated across):

1. resample onto a uniform grid at ``rate_hz`` with a cubic spline through the
   true sample times (skipped when the samples are already uniform);
2. zero-phase Butterworth low-pass (``scipy.signal.butter`` SOS + ``sosfiltfilt``)
   on q and tau (and the drive's dq when used);
3. dq and ddq by second-order central differences on the uniform grid
   (``numpy.gradient``), or dq from the drive and ddq from its differences;
4. trim ``trim_s`` from both ends of the segment (filter and difference edges);
5. keep every ``decimate``-th sample.

The stages are the free functions of :mod:`ident.prep.filters` (tested there against noise
and known signals); the derived settings (nominal period, cutoff from the trajectory's
bandwidth, trim) are :mod:`ident.prep.cutoff`, the friction columns built on the grid
:mod:`ident.prep.friction_columns`. The raw file is never altered. Every setting used, including the
derived ones, is returned in :attr:`Prepared.info` for the result's ``preprocessing`` object.

The input may be a :class:`ident.session.files.Session` in memory or a
:class:`ident.session.files.SessionFile` streamed: the plan takes a few passes over the
times only (exact median interval, segment bounds; the velocity spectrum for the
default cutoff on at most :data:`ident.session.stats.SPECTRUM_POINTS` grid samples), then
:meth:`PrepPlan.chunks` streams the samples once more through a sliding buffer.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ident.config import PreprocessSettings
from ident.errors import ConfigError, SessionError
from ident.model.friction import HOLD_WINDOW_S, coulomb_sign, position_held
from ident.prep import filters
from ident.prep.cutoff import (
    cutoff_source,
    nominal_period,
    resolve_settings,
    trajectory_bandwidth_hz,
)
from ident.prep.friction_columns import coulomb_column, sign_text
from ident.session.files import min_samples
from ident.session.scan import scan_session
from ident.session.stats import SessionData, segment_bounds

__all__ = [
    "CHUNK",
    "PrepPlan",
    "Prepared",
    "PreprocessSettings",
    "plan_preprocess",
    "preprocess",
    "resolve_settings",
    "segments_of",
    "trajectory_bandwidth_hz",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Prepared:
    """Preprocessed samples on a uniform grid, concatenated over segments.

    ``t`` (M,) s; ``q`` rad, ``dq`` rad/s, ``ddq`` rad/s², ``tau`` N·m, each (M, n);
    ``coulomb`` (M, n) the Coulomb friction regressor ``sign(dq)``, low-pass filtered
    exactly like tau when ``filter_coulomb`` (parallel filtering: a filtered torque
    step is matched by a filtered model step); ``segment`` (M,) index of the segment
    each sample came from.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tau: np.ndarray
    coulomb: np.ndarray
    segment: np.ndarray
    settings: PreprocessSettings
    info: dict[str, Any]
    notes: list[str] = field(default_factory=list)
    #: ``|s(dq)|`` treated like ``coulomb`` (direction-dependent Coulomb levels need it).
    coulomb_abs: np.ndarray | None = None
    #: ``s(dq)·exp(-(dq/vs)²)`` treated like ``coulomb``, when ``settings.stribeck_vs``.
    stribeck: np.ndarray | None = None

    @property
    def samples(self) -> int:
        return int(self.t.shape[0])


def segments_of(t: np.ndarray, period: float, max_gap_periods: float) -> list[slice]:
    """Split sorted times at gaps longer than ``max_gap_periods`` periods."""
    if t.shape[0] == 0:
        return []
    cuts = np.flatnonzero(np.diff(t) > max_gap_periods * period) + 1
    bounds = [0, *cuts.tolist(), t.shape[0]]
    return [slice(a, b) for a, b in itertools.pairwise(bounds) if b > a]


def _resample(t: np.ndarray, x: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return filters.resample(t, x, grid)


#: Samples per preprocessed block (see :meth:`PrepPlan.chunks`).
CHUNK = 8192
#: Blocks are filtered over windows reaching this many filter time scales
#: (``1 / cutoff``) beyond them: a Butterworth's transient has died out by then.
PAD_CYCLES = 10.0


@dataclass(frozen=True)
class _Segment:
    index: int  # segment number among all segments (skipped ones included)
    start: int  # index of its first sample among the session's valid samples
    stop: int  # one past its last
    t0: float  # time of its first sample (s)
    n_grid: int  # samples of its uniform grid
    uniform: bool  # already uniform: the grid is the samples themselves
    n_keep: int  # samples kept after trimming and decimation


class _Buffer:
    """The session's valid samples, streamed, held from a moving first index on.

    ``lo``: index (among valid samples) of ``t[0]``; :meth:`pull` reads the next batch
    and drops the samples before ``keep_from``.
    """

    def __init__(self, source: SessionData, use_dq: bool) -> None:
        n = source.n
        self._path = source.path
        self._it = iter(source.batches())
        self.lo = 0
        self.t = np.empty(0)
        self.q, self.tau = np.empty((0, n)), np.empty((0, n))
        self.dq = np.empty((0, n)) if use_dq else None

    @property
    def hi(self) -> int:
        return self.lo + int(self.t.shape[0])

    def pull(self, keep_from: int) -> None:
        b = next(self._it, None)
        if b is None:
            raise SessionError(f"{self._path}: the file ended before the samples it held when "
                               "it was checked (was it replaced meanwhile?).")
        assert b.q is not None and b.tau is not None
        cut = min(max(0, keep_from - self.lo), int(self.t.shape[0]))
        v = b.valid
        self.t = np.concatenate([self.t[cut:], b.t[v]])
        self.q = np.concatenate([self.q[cut:], b.q[v]])
        self.tau = np.concatenate([self.tau[cut:], b.tau[v]])
        if self.dq is not None:
            assert b.dq is not None
            self.dq = np.concatenate([self.dq[cut:], b.dq[v]])
        self.lo += cut


@dataclass(frozen=True)
class PrepPlan:
    """What :func:`preprocess` will do to a session, computed before any filtering.

    :meth:`chunks` yields the preprocessed samples block by block (each block a
    :class:`Prepared` of at most ``chunk`` samples), streaming the session again, so a
    caller can process a long session with memory bounded by the block size;
    :func:`preprocess` concatenates them. Every block is filtered over a window reaching
    :attr:`pad` grid samples beyond it on both sides (or to the segment's edge), far
    enough for the filter's and the spline's edge effects to have died out, so blocks
    equal the whole-segment result to rounding.
    """

    session: SessionData
    settings: PreprocessSettings
    segments: tuple[_Segment, ...]
    samples: int
    pad: int
    info: dict[str, Any]
    notes: list[str]
    quality: dict[str, Any] = field(default_factory=dict)  # ident.session.scan figures

    def chunks(self, chunk: int | None = None) -> Iterator[Prepared]:
        """Preprocessed blocks of at most ``chunk`` samples (default :data:`CHUNK`)."""
        s, session = self.settings, self.session
        assert s.rate_hz is not None and s.cutoff_hz is not None and s.trim_s is not None
        period = 1.0 / s.rate_hz
        sos = filters.butterworth(s.filter_order, s.cutoff_hz, s.rate_hz)
        lowpass, derivative = filters.lowpass, filters.differentiate
        padlen = _padlen(sos)
        n_trim = _n_trim(s)
        n = session.n
        step = max(1, int(CHUNK if chunk is None else chunk)) * s.decimate
        buf = _Buffer(session, s.use_drive_velocity)
        for seg in self.segments:
            first, stop = n_trim, seg.n_grid - n_trim  # kept grid indices: first..stop by dec
            keep_from = seg.start  # no later window needs a sample before this one
            for g0 in range(first, stop, step):
                g1 = min(g0 + step, stop)  # this block keeps grid g0, g0+dec, ... < g1
                w0, w1 = max(0, g0 - self.pad), min(seg.n_grid, g1 + self.pad)
                grid: np.ndarray
                if seg.uniform:
                    a, b = seg.start + w0, seg.start + w1
                    while buf.hi < b:
                        buf.pull(a)
                    grid = buf.t[a - buf.lo : b - buf.lo]
                else:  # raw samples spanning the window, plus a few for the spline
                    grid = seg.t0 + np.arange(w0, w1) * period
                    # first far enough to know where the window starts, then drop before it
                    while buf.hi < seg.stop and not (
                        buf.hi - 1 >= max(buf.lo, seg.start) and buf.t[-1] > grid[0]
                    ):
                        buf.pull(keep_from)
                    s0 = max(buf.lo, seg.start)
                    ts_seg = buf.t[s0 - buf.lo : min(buf.hi, seg.stop) - buf.lo]
                    keep_from = max(seg.start, s0 + int(np.searchsorted(ts_seg, grid[0], "right"))
                                    - 4)
                    while buf.hi < seg.stop and not (
                        buf.hi - 4 >= max(buf.lo, seg.start)
                        and buf.t[buf.hi - 4 - buf.lo] >= grid[-1]
                    ):
                        buf.pull(keep_from)
                    s0 = max(buf.lo, seg.start)
                    ts_seg = buf.t[s0 - buf.lo : min(buf.hi, seg.stop) - buf.lo]
                    # as searchsorted over the whole segment: samples before s0 lie before
                    # this window (no earlier window's start is after this one's)
                    a = max(seg.start, s0 + int(np.searchsorted(ts_seg, grid[0], "right")) - 4)
                    b = min(seg.stop, s0 + int(np.searchsorted(ts_seg, grid[-1], "left")) + 4)
                keep_from = a
                raw = slice(a - buf.lo, b - buf.lo)
                ts = buf.t[raw]

                def on_grid(x: np.ndarray, ts: np.ndarray = ts, grid: np.ndarray = grid,
                            uniform: bool = seg.uniform) -> np.ndarray:
                    return x if uniform else _resample(ts, x, grid)

                keep = slice(g0 - w0, g1 - w0, s.decimate)
                size = len(range(g0, g1, s.decimate))
                out = {key: np.empty((size, n))
                       for key in ("q", "dq", "ddq", "tau", "sgn", "abs", "str")}
                vs_all = s.stribeck_vs
                kind, v0 = s.coulomb_sign, s.coulomb_v0
                for j in range(n):  # one joint at a time: temporaries stay 1-D
                    held = (position_held(ts, buf.q[raw, j], held_before=a == seg.start)
                            if kind == "threshold" else None)  # at the raw samples
                    qf = lowpass(on_grid(buf.q[raw, j]), sos, padlen=padlen)
                    if s.use_drive_velocity:
                        assert buf.dq is not None
                        dqf = lowpass(on_grid(buf.dq[raw, j]), sos, padlen=padlen)
                    else:
                        dqf = derivative(qf, period)
                    ddqf = derivative(dqf, period)
                    if s.filter_coulomb:
                        sgn, sgn_abs = (
                            lowpass(coulomb_column(grid, dqf, ts, resampled=not seg.uniform,
                                                   kind=kind, v0=v0, absolute=ab, held=held),
                                    sos, padlen=padlen)
                            for ab in (False, True))
                    else:
                        held_g = (None if held is None or seg.uniform
                                  else position_held(grid, on_grid(buf.q[raw, j]),
                                                     held_before=a == seg.start))
                        sgn = coulomb_sign(dqf, kind, v0, held if seg.uniform else held_g)
                        sgn_abs = np.abs(sgn)
                    if vs_all is not None:
                        raw_str = coulomb_column(grid, dqf, ts, resampled=not seg.uniform,
                                                 kind=kind, v0=v0, vs=vs_all[j], held=held)
                        out["str"][:, j] = (lowpass(raw_str, sos, padlen=padlen)
                                            if s.filter_coulomb else raw_str)[keep]
                    tauf = lowpass(on_grid(buf.tau[raw, j]), sos, padlen=padlen)
                    out["q"][:, j] = qf[keep]
                    out["dq"][:, j] = dqf[keep]
                    out["ddq"][:, j] = ddqf[keep]
                    out["sgn"][:, j] = sgn[keep]
                    out["abs"][:, j] = sgn_abs[keep]
                    out["tau"][:, j] = tauf[keep]
                yield Prepared(
                    t=grid[keep].copy(),
                    q=out["q"],
                    dq=out["dq"],
                    ddq=out["ddq"],
                    tau=out["tau"],
                    coulomb=out["sgn"],
                    segment=np.full(size, seg.index, dtype=np.int64),
                    settings=s,
                    info=self.info,
                    notes=self.notes,
                    coulomb_abs=out["abs"],
                    stribeck=out["str"] if vs_all is not None else None,
                )


def _padlen(sos: np.ndarray) -> int:
    return filters.padlen_of(sos)


def _n_trim(s: PreprocessSettings) -> int:
    assert s.trim_s is not None and s.rate_hz is not None
    return math.ceil(s.trim_s * s.rate_hz - 1e-9)


def plan_preprocess(session: SessionData, settings: PreprocessSettings | None = None) -> PrepPlan:
    """Resolve the settings and lay out the segments; raise before any filtering if the
    session cannot work (:class:`SessionError` for too few samples, :class:`ConfigError`
    for a cutoff at or above the Nyquist rate or drive velocity that is absent).

    ``session``: a :class:`ident.session.files.Session` or, to stream a long one, a
    :class:`ident.session.files.SessionFile`; only a few passes over its times are made here.
    """
    given = settings or PreprocessSettings()
    nominal = nominal_period(session)
    scan = scan_session(session, nominal, given.max_gap_periods, given.uniform_tolerance,
                        repair=given.repair_time_base)
    if scan.source is not session:  # stamps repaired: the grid's own median interval
        session = scan.source
        nominal = nominal_period(session)
    s = resolve_settings(session, given, nominal)
    assert s.rate_hz is not None and s.cutoff_hz is not None and s.trim_s is not None
    rate, period = s.rate_hz, 1.0 / s.rate_hz
    if s.use_drive_velocity and not session.has_dq:
        raise ConfigError(
            f"{session.path}: drive velocity was asked for but the file has no dq columns."
        )
    padlen = _padlen(filters.butterworth(s.filter_order, s.cutoff_hz, rate))
    n_trim = _n_trim(s)
    segs = segment_bounds(session, nominal, s.max_gap_periods, period, s.uniform_tolerance)
    n = session.n
    plan: list[_Segment] = []
    for k, (start, stop, t_first, t_last, uniform_dt) in enumerate(segs):
        n_grid = math.floor((t_last - t_first) / period + 1e-9) + 1
        if n_grid - 2 * n_trim <= max(padlen, 3):
            continue
        uniform = uniform_dt and stop - start == n_grid
        n_keep = len(range(n_trim, n_grid - n_trim, s.decimate))
        plan.append(_Segment(k, start, stop, t_first, n_grid, uniform, n_keep))
    dropped = len(segs) - len(plan)
    notes: list[str] = []
    if dropped:
        notes.append(
            f"{session.path.name}: {dropped} of {len(segs)} segments were too short for the "
            f"filter and the {s.trim_s:g} s trim and were skipped."
        )
    if not plan:
        raise SessionError(
            f"{session.path}: no segment is longer than twice the {s.trim_s:g} s edge trim; "
            "too few samples to identify the base parameters."
        )
    used = int(sum(seg.n_keep for seg in plan))
    if used < min_samples(n):
        raise SessionError(
            f"{session.path}: only {used} samples remain after trimming and decimation, too few "
            f"to identify the base parameters (at least {min_samples(n)} needed)."
        )
    resampled = not all(seg.uniform for seg in plan)
    derivative = (
        "drive dq (filtered); ddq by central differences of dq on the uniform grid"
        if s.use_drive_velocity
        else "central differences (numpy.gradient, 2nd order) of filtered q on the uniform grid"
    )
    info: dict[str, Any] = {
        "filter": "butterworth",
        "order": s.filter_order,
        "cutoff_hz": s.cutoff_hz,
        "zero_phase": True,
        "derivative": derivative,
        "trim_s": s.trim_s,
        "decimate": s.decimate,
        "rate_hz": rate,
        "resample": "cubic spline onto a uniform grid" if resampled else "none (uniform samples)",
        "max_gap_periods": s.max_gap_periods,
        "coulomb_regressor": (
            f"{sign_text(s)} low-pass filtered like tau (parallel filtering)"
            if s.filter_coulomb
            else sign_text(s)
        ),
        "segments": len(plan),
        "samples_used": used,
        "valid_rows": session.valid_samples,
        "cutoff_source": cutoff_source(session, given, s),
        "time_base": scan.time_base,
    }
    for note in notes:
        log.info("%s", note)
    # the hold test of the threshold sign looks back HOLD_WINDOW_S: inside the pad too
    pad = max(math.ceil(PAD_CYCLES / s.cutoff_hz * rate), 4 * padlen, 64,
              math.ceil(HOLD_WINDOW_S * rate) + 2)
    return PrepPlan(session, s, tuple(plan), used, pad, info, notes, scan.quality)


def preprocess(
    session: SessionData, settings: PreprocessSettings | None = None, *, chunk: int = CHUNK
) -> Prepared:
    """Filter, resample, differentiate, trim and decimate a session (see the module doc).

    ``settings`` with ``None`` fields are resolved from the data first
    (:func:`resolve_settings`). The work is done in blocks of ``chunk`` samples
    (:meth:`PrepPlan.chunks`) and concatenated. Raises :class:`SessionError` when too
    few samples remain, :class:`ConfigError` for a cutoff at or above the Nyquist rate.
    """
    plan = plan_preprocess(session, settings)
    n, used = session.n, plan.samples
    keys = ["q", "dq", "ddq", "tau", "coulomb", "coulomb_abs"]
    if plan.settings.stribeck_vs is not None:
        keys.append("stribeck")
    arr = {key: np.empty((used, n)) for key in keys}
    t = np.empty(used)
    segment = np.empty(used, dtype=np.int64)
    pos = 0
    for block in plan.chunks(chunk):
        rows = slice(pos, pos + block.samples)
        t[rows], segment[rows] = block.t, block.segment
        for key in arr:
            arr[key][rows] = getattr(block, key)
        pos += block.samples
    assert pos == used
    return Prepared(
        t=t,
        q=arr["q"],
        dq=arr["dq"],
        ddq=arr["ddq"],
        tau=arr["tau"],
        coulomb=arr["coulomb"],
        segment=segment,
        settings=plan.settings,
        info=plan.info,
        notes=plan.notes,
        coulomb_abs=arr["coulomb_abs"],
        stribeck=arr.get("stribeck"),
    )
