"""Journal -> ``dynid.session/1`` Parquet file.

Decisions (documented in the session's metadata too):

* ``t`` is the instant the drives latched the sample, 0 at the first sample, as
  SESSION_FORMAT.md asks, from the best clock the journal has: the drives' own latch
  time (a drive sending its 0x1013 time stamp, journal header ``t_source =
  "drive_latch"``); else the SYNC's echo stamp on the bus (the adapter's clock,
  ``"bus_sync_stamp"``); else the master's monotonic clock at each cycle's SYNC
  (``"master_clock"``), where a SYNC slot the master skipped shows as a gap in ``t``.
  A row whose latch or echo time is missing gets it interpolated over the cycle
  counter (and, at the ends, extrapolated by the period). The master's clock is kept
  in the extra column ``t_master``, the SYNC-counter time ``(cycle - cycle_0) /
  rate_hz`` in ``t_cycle``. Should the chosen clock not be strictly increasing (a
  journal from a broken clock), ``t`` falls back to ``t_cycle`` and ``t_source`` says
  ``"sync_counter"``. ``meta["timing"]`` is the contract's timing block (skipped SYNC
  slots from ``t_master``, stamp jitter of ``t`` against ``k * period``, stale rows,
  and from the recorder ambiguous answers and the adapter clock).
* every recorded cycle goes into the session, the slow approach to the start pose
  and the closing rest included; the extra column ``phase`` (``approach``,
  ``trajectory``, ``rest``) tells them apart and ``meta["phases"]`` gives the first
  and last cycle of each. ``ident`` ignores unknown columns (the data of every phase
  obey the same dynamic model).
* rows where a drive did not answer have ``valid = false`` and NaN (null for
  ``enc``/``status``) in that drive's columns; so have rows whose position or torque is
  not finite (a drive without a torque reading, a positions-only recording). The extra
  column ``invalid_reason`` says why per row (null in valid rows), ``meta["invalid_reasons"]``
  counts them: whatever the journal holds becomes a session.

The Parquet file is written by ``ident.session.files.write_session`` (atomic, validated
against the contract). The journal is removed only after that succeeded.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from daq.journal import Phase, read_journal
from daq.journal_format import CYCLE_KEY, CYCLE_SYNC_SLOT
from ident.session.files import write_session as _ident_write_session
from ident.session.rules import SESSION_FORMAT  # the one spelling of the format name

__all__ = [
    "SESSION_FORMAT",
    "frame_from_table",
    "robot_info",
    "session_from_journal",
    "session_stop_reason",
    "skipped_slots",
    "timing_block",
    "utc_now",
    "write_session",
]

log = logging.getLogger(__name__)

_SESSION_COLUMNS = ("q", "tau", "q_cmd", "enc", "cur", "status")


def utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def robot_info(urdf: str | os.PathLike[str]) -> dict[str, str]:
    """``{"name", "urdf", "urdf_sha256"}`` of a URDF file (name from ``<robot name=>``)."""
    urdf = Path(urdf)
    data = urdf.read_bytes()
    try:
        name = ET.fromstring(data).get("name") or urdf.stem
    except ET.ParseError:
        name = urdf.stem
    return {"name": name, "urdf": urdf.name, "urdf_sha256": hashlib.sha256(data).hexdigest()}


def _fill_latch(latch: np.ndarray, cycle: np.ndarray, rate_hz: float) -> np.ndarray | None:
    """Latch times (N,) s with NaN where missing -> all filled, over the cycle counter
    (interpolated inside, one period per cycle beyond the ends); None when none is known."""
    ok = np.isfinite(latch)
    if not ok.any():
        return None
    if ok.all():
        return latch
    c, known = cycle[ok].astype(float), latch[ok]
    out = np.interp(cycle.astype(float), c, known)
    before, after = cycle < c[0], cycle > c[-1]
    out[before] = known[0] - (c[0] - cycle[before]) / rate_hz
    out[after] = known[-1] + (cycle[after] - c[-1]) / rate_hz
    return out


def frame_from_table(table: pa.Table, rate_hz: float, *, latch_clock: bool = True
                     ) -> pd.DataFrame:
    """Journal rows (any order, maybe repeated) -> session columns, sorted by cycle.

    Returns a DataFrame with ``t, q{i}, tau{i}, q_cmd{i}, enc{i}, cur{i}, status{i},
    cycle, valid, phase, t_cycle, t_master, stale, clipped, invalid_reason`` (see
    :func:`_validity`); ``frame.attrs["t_source"]``
    says where ``t`` came from. ``latch_clock``: take ``t`` from the journal's ``t_latch``
    where it has one (see the module docstring).
    """
    names = set(table.column_names)
    n = 0
    while f"q{n + 1}" in names:
        n += 1
    cycle = table.column("cycle").to_numpy().astype(np.int64)
    order = np.argsort(cycle, kind="stable")
    keep = order[np.concatenate(([True], np.diff(cycle[order]) > 0))] if len(order) else order
    if len(keep) != len(cycle):
        log.warning("journal holds %d repeated cycles; first kept", len(cycle) - len(keep))
    cyc = cycle[keep]
    cols: dict[str, Any] = {}
    t_cycle = (cyc - cyc[0]) / float(rate_hz) if len(cyc) else np.zeros(0)
    t_master = table.column("t_master").to_numpy(zero_copy_only=False)[keep].astype(float)
    if len(t_master):
        t_master = t_master - t_master[0]
    t, source = t_master, "master_clock"
    if "t_bus" in names and len(cyc):  # the SYNC's own stamp on the bus (adapter clock)
        bus = table.column("t_bus").to_numpy(zero_copy_only=False)[keep].astype(float)
        filled = _fill_latch(bus, cyc, float(rate_hz))
        if filled is not None and np.isfinite(bus).mean() > 0.5:
            t, source = filled - filled[0], "bus_sync_stamp"
    if latch_clock and "t_latch" in names and len(cyc):
        latch = table.column("t_latch").to_numpy(zero_copy_only=False)[keep].astype(float)
        filled = _fill_latch(latch, cyc, float(rate_hz))
        if filled is not None:
            t, source = filled - filled[0], "drive_latch"
    if len(t) and not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        log.warning("%s not strictly increasing; t from the SYNC counter", source)
        t, source = t_cycle, "sync_counter"
    cols["t"] = t
    for base in _SESSION_COLUMNS:
        for i in range(1, n + 1):
            col = table.column(f"{base}{i}").take(pa.array(keep))
            if base == "enc":
                cols[f"{base}{i}"] = pd.array(col.to_pylist(), dtype="Int64")
            elif base == "status":
                cols[f"{base}{i}"] = pd.array(col.to_pylist(), dtype="UInt16")
            else:
                cols[f"{base}{i}"] = col.to_numpy(zero_copy_only=False).astype(np.float64)
    cols["cycle"] = cyc
    cols["valid"] = table.column("valid").to_numpy(zero_copy_only=False)[keep].astype(bool)
    phases = table.column("phase").to_numpy(zero_copy_only=False)[keep]
    cols["phase"] = [Phase(int(p)).name.lower() for p in phases]
    cols["t_cycle"] = t_cycle
    cols["t_master"] = t_master
    for i in range(1, n + 1):  # feed-forward (daq.feedforward): only where it was on
        for name, dtype in (("tau_ff", np.float64), ("ff_clipped", bool)):
            if f"{name}{i}" in names:
                cols[f"{name}{i}"] = table.column(f"{name}{i}").to_numpy(
                    zero_copy_only=False)[keep].astype(dtype)
    for flag in ("stale", "clipped"):
        if flag in names:
            cols[flag] = table.column(flag).to_numpy(zero_copy_only=False)[keep].astype(bool)
        else:
            cols[flag] = np.zeros(len(cyc), dtype=bool)
    cols["valid"], cols["invalid_reason"] = _validity(cols, n)
    frame = pd.DataFrame(cols)
    frame.attrs["t_source"] = source
    return frame


def _first_bad(cols: dict[str, Any], base: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows where some ``{base}{i}`` is not finite (N,) and the first such joint (1-based)."""
    if n == 0:
        return np.zeros(len(cols["cycle"]), bool), np.zeros(len(cols["cycle"]), int)
    bad = ~np.isfinite(np.column_stack([cols[f"{base}{i}"] for i in range(1, n + 1)]))
    return bad.any(axis=1), bad.argmax(axis=1) + 1


def _validity(cols: dict[str, Any], n: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows' ``valid`` (N,) bool and ``invalid_reason`` (N,) object (None where valid).

    A row is invalid when the recorder said so (a drive did not answer: ``missing
    answer``), when it is ``stale`` (SESSION_FORMAT: stale rows are also invalid), or when a
    position or torque it holds is not finite (``q3 not finite``, ``tau1 not finite``: a
    drive without a torque reading, a reading beyond any number): whatever the journal
    holds becomes a session, such rows are kept and marked, never a reason to lose the rest.
    """
    valid = np.asarray(cols["valid"], bool)
    stale = np.asarray(cols["stale"], bool)
    q_bad, q_joint = _first_bad(cols, "q", n)
    tau_bad, tau_joint = _first_bad(cols, "tau", n)
    reason = np.full(len(valid), None, dtype=object)
    for mask, text in (
        (tau_bad, np.char.add(np.char.add("tau", tau_joint.astype(str)), " not finite")),
        (q_bad, np.char.add(np.char.add("q", q_joint.astype(str)), " not finite")),
        (stale, np.full(len(valid), "stale")),
        (~valid, np.full(len(valid), "missing answer")),
    ):  # the last that applies wins: the recorder's own reason first
        reason = np.where(mask, text.astype(object) if len(valid) else reason, reason)
    ok = valid & ~stale & ~q_bad & ~tau_bad
    return ok, reason


def invalid_reasons(frame: pd.DataFrame) -> dict[str, int]:
    """How many rows each ``invalid_reason`` holds (``{"tau1 not finite": 2100, ...}``)."""
    if "invalid_reason" not in frame or not len(frame):
        return {}
    counts = frame["invalid_reason"].dropna().value_counts()
    return {str(k): int(v) for k, v in counts.items()}


def skipped_slots(t: np.ndarray, rate_hz: float) -> int:
    """SYNC slots the master skipped (it was late by whole periods), from sample times
    ``t`` (N,) s: every gap longer than 1.5 periods counts ``round(gap * rate) - 1``."""
    if len(t) < 2:
        return 0
    gaps = np.diff(np.asarray(t, dtype=float)) * float(rate_hz)
    late = gaps > 1.5
    return int(np.sum(np.round(gaps[late]) - 1))


def skipped_sync_slots(frame: pd.DataFrame, rate_hz: float) -> int:
    """SYNC slots the master skipped: the gaps in ``cycle``, the slot of the SYNC grid
    (SESSION_FORMAT; the master's SYNC loop never loses a row, so every gap is a skipped
    slot). A journal whose ``cycle`` counts SYNCs sent (its header lacks
    :data:`daq.journal_format.CYCLE_SYNC_SLOT`: ``frame.attrs["cycle_is_slot"]`` False)
    and shows no gap falls back to the master's clock, :func:`skipped_slots`; a slot
    journal never does (a SYNC sent late by more than half a period would count as a
    skipped slot there)."""
    if len(frame) < 2:
        return 0
    gaps = int(np.sum(np.diff(frame["cycle"].to_numpy()) - 1))
    if gaps > 0 or frame.attrs.get("cycle_is_slot", False):
        return gaps
    master = frame["t_master"].to_numpy(dtype=float) if "t_master" in frame else frame["t"]
    return skipped_slots(np.asarray(master, dtype=float), rate_hz)


def timing_block(frame: pd.DataFrame, rate_hz: float) -> dict[str, Any]:
    """SESSION_FORMAT's ``timing`` object for a session frame (:func:`frame_from_table`).

    ``stamp_jitter_s``: p50 / p99 / max of ``|t - k * period|`` with ``k`` the cycle
    counter from the first row; ``skipped_sync_slots`` from the gaps in ``cycle``
    (:func:`skipped_sync_slots`).
    """
    period = 1.0 / float(rate_hz)
    t = frame["t"].to_numpy(dtype=float)
    cyc = frame["cycle"].to_numpy()
    k = (cyc - cyc[0]).astype(float) if len(cyc) else np.zeros(0)  # (an empty session)
    dev = np.abs(t - k * period) if len(t) else np.zeros(1)
    return {
        "t_source": frame.attrs.get("t_source", "master_clock"),
        "period_s": period,
        "skipped_sync_slots": skipped_sync_slots(frame, rate_hz),
        "stamp_jitter_s": {"p50": float(np.percentile(dev, 50)),
                           "p99": float(np.percentile(dev, 99)), "max": float(dev.max())},
        "stale_rows": int(frame["stale"].sum()) if "stale" in frame else 0,
        "clipped_rows": int(frame["clipped"].sum()) if "clipped" in frame else 0,
    }


def _phase_ranges(frame: pd.DataFrame) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for name, grp in frame.groupby("phase", sort=False):
        out[str(name)] = [int(grp["cycle"].min()), int(grp["cycle"].max())]
    return out


def _journal_rate(journal: Path, given: Any, table: pa.Table) -> float:
    """The journal's SYNC rate (Hz): its header's, else (a header without a usable one) the
    median interval of the master's clock, else 1 Hz for a journal without two rows (no
    times to scale); logged, so a header never keeps the samples from becoming a session."""
    try:
        rate = float(given)
    except (TypeError, ValueError):
        rate = math.nan
    if math.isfinite(rate) and rate > 0:
        return rate
    t = np.sort(table.column("t_master").to_numpy(zero_copy_only=False).astype(float)) \
        if "t_master" in table.column_names else np.zeros(0)
    steps = np.diff(t[np.isfinite(t)])
    steps = steps[steps > 0]
    rate = 1.0 / float(np.median(steps)) if len(steps) else 1.0
    log.warning("%s: the journal header has no usable rate_hz (%r); %.6g Hz taken from the "
                "master's clock", journal, given, rate)
    return rate


def _named(joints: Any, n: int) -> bool:
    """``joints`` is a list of ``n`` objects with distinct, non-empty ``name`` strings."""
    if not isinstance(joints, list) or len(joints) != n or n == 0:
        return False
    names = [j.get("name") if isinstance(j, dict) else None for j in joints]
    return all(isinstance(x, str) and x for x in names) and len(set(names)) == n


def _session_joints(joints: Any, joint_names: Any, n: int) -> list[dict[str, Any]]:
    """The session's ``joints``: the header's when they name the journal's ``n`` joints
    properly, else ones named from ``joint_names``, else ``joint1..n`` (logged): a journal's
    metadata never keeps its samples from becoming a session."""
    if _named(joints, n):
        return list(joints)
    names = joint_names if isinstance(joint_names, list) else []
    fallback = [{"name": str(x)} for x in names]
    if not _named(fallback, n):
        fallback = [{"name": f"joint{i}"} for i in range(1, n + 1)]
    if joints is not None:
        log.warning("the journal's joints metadata does not name its %d joints; using %s",
                    n, ", ".join(j["name"] for j in fallback))
    return fallback


def session_stop_reason(path: str | os.PathLike[str]) -> str:
    """The ``stop_reason`` in a session file's metadata (``"unknown"`` when absent)."""
    import pyarrow.parquet as pq

    md = pq.read_schema(path).metadata or {}
    try:
        return str(json.loads(md[b"dynid"]).get("stop_reason") or "unknown")
    except (KeyError, ValueError, AttributeError):
        return "unknown"


def write_session(path: str | os.PathLike[str], frame: pd.DataFrame, meta: dict[str, Any]) -> None:
    """Write one session file through ``ident.session.files.write_session``."""
    _ident_write_session(Path(path), frame, meta)


def session_from_journal(
    journal: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    stop_reason: str | None,
    stop_detail: str = "",
    remove_journal: bool = True,
    extra_meta: dict[str, Any] | None = None,
) -> int:
    """Turn a journal (complete, cut, or header only) into the session file ``out``;
    returns its rows (0: an empty session, the recording stopped before its first sample).

    The session metadata is the journal header's ``session`` object plus ``format``,
    ``created``, ``stop_reason``, ``stop_detail``, ``phases`` and ``t_source``.
    ``stop_reason=None`` (recovery): the reason in the journal's end marker when the
    recording got that far (its detail then precedes ``stop_detail``), else
    ``"recovered"``. The journal is deleted only after the Parquet file is in place
    (``remove_journal``).
    """
    journal = Path(journal)
    out = Path(out)
    contents = read_journal(journal)
    header = contents.header
    rate = _journal_rate(journal, header.get("rate_hz"), contents.table)
    end = contents.end or {}
    if stop_reason is None:
        stop_reason = str(end.get("stop_reason") or "recovered")
        if end.get("stop_detail"):
            stop_detail = f"{end['stop_detail']}; {stop_detail}" if stop_detail else str(
                end["stop_detail"])
    start = contents.start or {}
    t_source = header.get("t_source") or start.get("t_source")
    frame = frame_from_table(contents.table, rate, latch_clock=t_source == "drive_latch")
    frame.attrs["cycle_is_slot"] = header.get(CYCLE_KEY) == CYCLE_SYNC_SLOT
    rows = len(frame)
    meta: dict[str, Any] = dict(header.get("session") or {})
    meta.update(
        {
            "format": SESSION_FORMAT,
            "created": meta.get("created") or utc_now(),
            "rate_hz": rate,
            "source": meta.get("source", "daq"),
            "stop_reason": stop_reason,
            "stop_detail": stop_detail,
            "phases": _phase_ranges(frame),
            "t_source": frame.attrs.get("t_source", "master_clock"),
            "lost_cycles": int(frame["cycle"].iloc[-1] - frame["cycle"].iloc[0] + 1 - rows)
            if rows else 0,
            "invalid_rows": int((~frame["valid"]).sum()),
            "invalid_reasons": invalid_reasons(frame),
            "skipped_sync_slots": skipped_sync_slots(frame, rate),
        }
    )
    timing = timing_block(frame, rate)
    meta["joints"] = _session_joints(meta.get("joints"), header.get("joint_names"),
                                     sum(1 for c in frame.columns if c[:1] == "q"
                                         and c[1:].isdigit()))
    for key in ("n_cycles_planned",):
        for marker in (end, start):
            if key in marker and key not in meta:
                meta[key] = marker[key]
    if extra_meta:
        extra = dict(extra_meta)
        timing.update(extra.pop("timing", None) or {})  # the recorder's counts join ours
        meta.update(extra)
    meta["timing"] = timing
    write_session(out, frame, meta)
    if remove_journal:
        journal.unlink()
    return rows
