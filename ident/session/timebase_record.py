"""The per-segment record of :mod:`ident.session.scan` and the result's ``time_base``.

:class:`Segment` holds what the scan keeps of one segment (a few numbers per block of
:data:`ident.session.timebase.BLOCK` samples, the fit, the figures of pass 2 and the decision);
:func:`residual_hist` and :func:`jitter_figures` turn stamp residuals into p50 / p99 /
max without holding them; :func:`time_base_info` writes the JSON-ready object the
result keeps under ``preprocessing.time_base``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ident.session.files import Session
from ident.session.stream import SessionFile

__all__ = [
    "N_BINS",
    "REPAIRED",
    "Segment",
    "jitter_figures",
    "residual_hist",
    "rounded",
    "time_base_info",
]

#: Histogram of |residual| / period: log bins, this many per decade, from 1e-12.
_BINS_PER_DECADE = 200
_LOG_MIN = -12.0
N_BINS = 16 * _BINS_PER_DECADE


@dataclass
class Segment:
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


def residual_hist(r_over_t: np.ndarray) -> np.ndarray:
    x = np.abs(r_over_t)
    with np.errstate(divide="ignore"):
        b = np.floor((np.log10(np.maximum(x, 1e-300)) - _LOG_MIN) * _BINS_PER_DECADE)
    b = np.clip(b, -1, N_BINS - 1).astype(np.int64) + 1  # bin 0: below 1e-12
    return np.bincount(b, minlength=N_BINS + 1)


def _quantile(hist: np.ndarray, p: float) -> float:
    """Upper edge of the bin holding the ``p`` quantile (fraction of a period)."""
    total = int(hist.sum())
    if total == 0:
        return 0.0
    j = int(np.searchsorted(np.cumsum(hist), math.ceil(p * total)))
    if j == 0:
        return 0.0
    return float(10.0 ** (_LOG_MIN + j / _BINS_PER_DECADE))


def jitter_figures(hist: np.ndarray, max_r: float, period: float) -> dict[str, Any]:
    p50, p99 = _quantile(hist, 0.5), _quantile(hist, 0.99)
    return {
        "p50_s": rounded(p50 * period), "p99_s": rounded(p99 * period), "max_s": rounded(max_r),
        "p50_pct": rounded(100 * p50), "p99_pct": rounded(100 * p99),
        "max_pct": rounded(100 * max_r / period),
    }


def rounded(x: float, digits: int = 4) -> float:
    if x == 0 or not math.isfinite(x):
        return float(x) if math.isfinite(x) else 0.0
    return float(f"{x:.{digits}g}")


#: Decisions that replace the stamps by grid times.
REPAIRED = ("grid", "order")

#: One clause per method for the result's ``statement``.
STATEMENTS = {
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


def _method(segs: list[Segment]) -> str:
    kinds = {s.decision for s in segs if s.decision != "short"} or {"as_given"}
    return kinds.pop() if len(kinds) == 1 else "mixed"


def time_base_info(source: Session | SessionFile, segs: list[Segment], gaps: list[float],
                    has_cycle: bool, period: float, tol: float, hist: np.ndarray,
                    max_r: float, after: np.ndarray, after_max: float) -> dict[str, Any]:
    method = _method(segs)
    how = ("to the cycle counter (t = t0 + cycle·T per segment)" if has_cycle
           else "by the nearest slot of the local grid (t = t0 + k·T per segment)")
    counts: dict[str, int] = {}
    for s in segs:
        counts[s.decision] = counts.get(s.decision, 0) + 1
    parts = ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
    statement = STATEMENTS[method].format(tol=tol, how=how, parts=parts)
    timing = source.meta.get("timing")
    if isinstance(timing, dict):
        t_note = (f"t was obtained by the writer as {timing.get('t_source', 'unknown')!r} "
                  "(timing block)")
    else:
        t_note = "the session has no 'timing' block: t was taken as given"
    fitted = [s.b for s in segs if s.decision in REPAIRED]
    return {
        "method": method,
        "statement": f"{t_note}; {statement}.",
        "slots_from": "cycle column" if has_cycle else "stamps (nearest grid slot)",
        "period_s": period,
        "fitted_period_s": (float(np.median(fitted)) if fitted else None),
        "segments": len(segs),
        "segment_decisions": counts,
        "gaps": len(gaps),
        "gap_periods_max": rounded(max(gaps)) if gaps else 0.0,
        "lost_samples": int(sum(s.lost for s in segs)),
        "repaired_samples": int(sum(s.n for s in segs if s.decision in REPAIRED)),
        "late_stamps": int(sum(s.late for s in segs)),
        "off_grid_stamps": int(sum(s.off_grid for s in segs)),
        "jitter_before": jitter_figures(hist, max_r, period),
        "jitter_after": jitter_figures(after, after_max, period),
        "motion_check": {
            "stamps_over_grid": rounded(_ratio(sum(s.motion_stamps for s in segs),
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
