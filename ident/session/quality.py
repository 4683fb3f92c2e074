"""Data-quality thresholds of a session and the warnings they raise.

The figures come from :func:`ident.session.scan.scan_session` (``quality`` and
``time_base``); :func:`assess` compares them with the thresholds below and returns one
sentence per figure beyond its threshold. ``ident run`` writes the figures to
``result.json`` (``data_quality``, with the thresholds) and the sentences to its
``warnings`` list and the report's data-quality section.

Thresholds (each warns when exceeded):

- invalid rows (``valid == false`` in the file: a drive did not answer): more than
  :data:`INVALID_FRACTION` of the rows (rows outside the ``--phase`` asked for are not
  invalid; ``used_rows`` counts the valid rows of that phase);
- skipped SYNC slots (the ``timing`` block) or lost samples (gaps in ``cycle`` or on the
  fitted grid inside segments): more than :data:`LOST_FRACTION` of the rows;
- stale or ambiguous answers: any stale row marked valid (the contract makes them
  invalid), or stale rows plus ambiguous answers over :data:`STALE_FRACTION` of the rows;
- stamp jitter: p99 of the stamps' residual against the fitted grid over
  :data:`JITTER_P99` of a period, or any stamp later than half a period (a stall);
- clipped torque: rows flagged ``clipped`` over :data:`CLIPPED_FRACTION` of the valid
  rows, or a joint whose torque sits at its largest magnitude for
  :data:`CLIP_RUN` consecutive samples or more (flat top);
- standstill: more than :data:`STANDSTILL_FRACTION` of the samples with every joint
  slower than :data:`STANDSTILL` (rad/s): they excite nothing but
  gravity and friction's sign.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ident.session.files import Batch
from ident.session.timebase_record import Segment, rounded

__all__ = [
    "CLIPPED_FRACTION",
    "CLIP_RUN",
    "INVALID_FRACTION",
    "JITTER_P99",
    "LOST_FRACTION",
    "STALE_FRACTION",
    "STANDSTILL",
    "STANDSTILL_FRACTION",
    "QualityCounts",
    "assess",
    "quality_figures",
    "thresholds",
]

#: Joint speed (rad/s or m/s) below which a joint is at rest; a sample is at standstill
#: when every joint is.
STANDSTILL = 0.01
#: Torque at a joint's largest magnitude for this many consecutive samples is clipped.
CLIP_RUN = 10
#: Relative tolerance of "at the largest magnitude".
CLIP_TOL = 1e-9
INVALID_FRACTION = 0.01
LOST_FRACTION = 0.001
STALE_FRACTION = 0.01
JITTER_P99 = 0.05
CLIPPED_FRACTION = 0.001
STANDSTILL_FRACTION = 0.2


def thresholds() -> dict[str, float]:
    """The thresholds as recorded in the result."""
    return {
        "invalid_fraction": INVALID_FRACTION,
        "lost_fraction": LOST_FRACTION,
        "stale_fraction": STALE_FRACTION,
        "jitter_p99_fraction_of_period": JITTER_P99,
        "clipped_fraction": CLIPPED_FRACTION,
        "clip_run_samples": CLIP_RUN,
        "standstill_fraction": STANDSTILL_FRACTION,
        "standstill_speed": STANDSTILL,
    }


def _num(x: Any) -> float:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) else 0.0


def assess(quality: dict[str, Any], time_base: dict[str, Any],
           joints: Sequence[str]) -> list[str]:
    """One warning sentence per figure of ``quality`` / ``time_base`` over its threshold."""
    out: list[str] = []
    rows = max(int(quality.get("rows", 0)), 1)
    valid = max(int(quality.get("used_rows", 0)), 1)
    invalid = int(quality.get("invalid_rows", 0))
    if invalid > INVALID_FRACTION * rows:
        out.append(f"{invalid} of {rows} rows ({100 * invalid / rows:.1f} %) are invalid "
                   f"(threshold {100 * INVALID_FRACTION:g} %).")
    skipped = _num(quality.get("skipped_sync_slots"))
    if skipped > LOST_FRACTION * rows:
        out.append(f"the master skipped {skipped:g} SYNC slots "
                   f"({100 * skipped / rows:.2f} % of the rows; threshold "
                   f"{100 * LOST_FRACTION:g} %).")
    lost = int(quality.get("lost_samples", 0))
    if lost > LOST_FRACTION * rows:
        out.append(f"{lost} samples are missing inside segments ({100 * lost / rows:.2f} % "
                   f"of the rows; threshold {100 * LOST_FRACTION:g} %).")
    stale_valid = int(quality.get("stale_rows_valid", 0))
    if stale_valid:
        out.append(f"{stale_valid} rows marked stale are also marked valid (the contract "
                   "makes stale rows invalid).")
    stale = max(int(quality.get("stale_rows", 0)), int(_num(quality.get("stale_rows_meta"))))
    stale += int(_num(quality.get("ambiguous_answers_meta")))
    if stale > STALE_FRACTION * rows:
        out.append(f"{stale} stale rows or ambiguous answers ({100 * stale / rows:.1f} % of "
                   f"the rows; threshold {100 * STALE_FRACTION:g} %).")
    before = time_base.get("jitter_before", {})
    p99 = _num(before.get("p99_pct")) / 100.0
    if p99 > JITTER_P99:
        what = {"grid": "replaced by the fitted grid", "mixed": "repaired in part",
                "order": "replaced by the fitted grid in the samples' order",
                "stamps": "kept: the motion fits them better than a grid",
                "off": "used as recorded (repair off)"}.get(time_base.get("method", ""),
                                                             "used as recorded")
        out.append(f"stamp jitter p99 is {100 * p99:.3g} % of the period (threshold "
                   f"{100 * JITTER_P99:g} %); the stamps were {what}.")
    late = int(time_base.get("late_stamps", 0))
    if late:
        out.append(f"{late} stamps lie more than half a period after their slot on the "
                   "fitted grid (a stalled master or logger).")
    clipped = int(quality.get("clipped_rows_valid", 0))
    if clipped > CLIPPED_FRACTION * valid:
        out.append(f"{clipped} valid rows are flagged clipped ({100 * clipped / valid:.2f} %; "
                   f"threshold {100 * CLIPPED_FRACTION:g} %).")
    runs = quality.get("torque_at_max_longest_run", [])
    for name, run in zip(joints, runs, strict=False):
        if int(run) >= CLIP_RUN:
            out.append(f"the torque of {name} sits at its largest magnitude for {int(run)} "
                       f"consecutive samples (flat top: clipped? threshold {CLIP_RUN}).")
    still = _num(quality.get("standstill_fraction"))
    if still > STANDSTILL_FRACTION:
        out.append(f"{100 * still:.0f} % of the samples are at standstill (every joint "
                   f"slower than {STANDSTILL:g} rad/s; threshold "
                   f"{100 * STANDSTILL_FRACTION:g} %).")
    return out


class QualityCounts:
    """Data-quality counts over a session, batch by batch (the scan's pass 2)."""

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


def quality_figures(qual: QualityCounts, segs: list[Segment], meta: dict[str, Any],
                  time_base: dict[str, Any]) -> dict[str, Any]:
    """The result's ``data_quality`` figures (without the thresholds)."""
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
        "standstill_fraction": rounded(qual.standstill / qual.speed_samples
                                      if qual.speed_samples else 0.0, 3),
    }
