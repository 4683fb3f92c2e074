"""Range and finiteness of every number ``daq`` takes, and of the work it implies.

A flag, an environment variable, a config value or a trajectory file can ask for
absurd work (``--rest 1e9`` is 1.46 TiB of setpoints, a Fourier file with
``wf = 1e-9`` a 6e9 s trajectory, a sequence nested 5000 deep a recursion crash).
Every such number is checked here, against the documented bounds below, before any
bus is opened or any large array allocated; a value outside them is bad input
(:class:`daq.errors.InputError`, exit status 2, one sentence naming the value).
"""

from __future__ import annotations

import math
from typing import Any

from daq.errors import InputError, TrajectoryError

__all__ = [
    "MAX_BITRATE",
    "MAX_CHECK_RATE_HZ",
    "MAX_CHECK_SAMPLES",
    "MAX_COUNTS",
    "MAX_DURATION_S",
    "MAX_FILE_RATE_HZ",
    "MAX_HEARTBEAT_MS",
    "MAX_NESTING",
    "MAX_PARTS",
    "MAX_PERIODS",
    "MAX_RATE_HZ",
    "MAX_REST_S",
    "MAX_STREAM_CYCLES",
    "MAX_TRAJ_FILE_BYTES",
    "MIN_BITRATE",
    "MIN_RATE_HZ",
    "check_check_rate",
    "check_config_numbers",
    "check_number",
    "check_record_numbers",
    "check_recording_work",
    "check_trajectory_tree",
]

#: SYNC rate of a recording, Hz (CiA 402 interpolation periods of 0.25 ms .. 1 s)
MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 4000.0
#: closing rest after the trajectory, s
MAX_REST_S = 600.0
#: repetitions of a trajectory (``--periods``, a file's ``periods``)
MAX_PERIODS = 10_000
#: longest trajectory or recording (approach excluded), s: 4 h
MAX_DURATION_S = 4 * 3600.0
#: most SYNC cycles of one setpoint stream (its (N, n) arrays: 96 MB each for 6 joints)
MAX_STREAM_CYCLES = 2_000_000
#: rate of a dense limit check (``daq traj check --rate``, ``design --check-rate``), Hz
MAX_CHECK_RATE_HZ = 100_000.0
#: most samples of one dense limit check (q, dq, ddq of 6 joints: 96 MB each)
MAX_CHECK_SAMPLES = 2_000_000
#: knot rate of a sampled trajectory file, Hz
MAX_FILE_RATE_HZ = 100_000.0
#: size of a trajectory file, bytes
MAX_TRAJ_FILE_BYTES = 64 * 1024 * 1024
#: nesting depth of ``sequence`` trajectories in a file, and their parts in all
MAX_NESTING = 16
MAX_PARTS = 10_000


def check_number(value: Any, what: str, lo: float, hi: float, *,
                 lo_open: bool = False) -> float:
    """``value`` as a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, not {value!r}.") from None
    if not math.isfinite(v):
        raise InputError(f"{what} must be a finite number, not {value!r}.")
    if v < lo or (lo_open and v <= lo) or v > hi:
        left = "(" if lo_open else "["
        raise InputError(f"{what} must be in {left}{lo:g}, {hi:g}], not {v:g}.")
    return v


def check_record_numbers(*, rate_hz: float, periods: int, rest_s: float) -> None:
    """The numbers of a ``daq record`` request."""
    check_number(rate_hz, "the SYNC rate (--rate, cell.rate_hz) in Hz", MIN_RATE_HZ, MAX_RATE_HZ)
    if isinstance(periods, bool) or not isinstance(periods, int):
        raise InputError(f"--periods must be a whole number, not {periods!r}.")
    check_number(periods, "--periods", 1, MAX_PERIODS)
    check_number(rest_s, "the closing rest (--rest) in s", 0.0, MAX_REST_S)


#: CAN bitrate, bit/s (classic CAN)
MIN_BITRATE = 10_000
MAX_BITRATE = 1_000_000
#: heartbeat producer period and consumer timeout, ms
MAX_HEARTBEAT_MS = 60_000
#: encoder counts and offsets: CiA 402 positions are 32-bit
MAX_COUNTS = 2**31 - 1


def check_config_numbers(cfg: Any) -> None:
    """The cell configuration's numbers that ``daq.config`` checks only for sign: bitrate,
    heartbeat times, encoder counts and offsets (each names its key)."""
    where = str(cfg.path)
    check_number(cfg.bus.bitrate, f"{where}: bus.bitrate (bit/s)", MIN_BITRATE, MAX_BITRATE)
    check_number(cfg.heartbeat_period_ms, f"{where}: cell.heartbeat_period_ms", 1,
                 MAX_HEARTBEAT_MS)
    check_number(cfg.heartbeat_timeout_ms, f"{where}: cell.heartbeat_timeout_ms", 1,
                 MAX_HEARTBEAT_MS)
    for i, j in enumerate(cfg.joints):
        check_number(j.counts_per_rev, f"{where}: joints[{i}].counts_per_rev", 1, MAX_COUNTS)
        check_number(j.offset_counts, f"{where}: joints[{i}].offset_counts", -MAX_COUNTS,
                     MAX_COUNTS)


def check_recording_work(duration_s: float, periods: int, rest_s: float,
                         rate_hz: float) -> None:
    """Refuse a recording whose length or setpoint stream exceeds the bounds (before the
    trajectory is repeated, checked or sampled)."""
    total = float(duration_s) * periods
    if not math.isfinite(total) or total > MAX_DURATION_S:
        raise InputError(
            f"the trajectory lasts {duration_s:g} s x {periods} periods = {total:g} s, "
            f"longer than the {MAX_DURATION_S:g} s a recording may last."
        )
    cycles = (total + rest_s) * rate_hz
    if cycles > MAX_STREAM_CYCLES:
        raise InputError(
            f"the recording would take {cycles:.3g} SYNC cycles at {rate_hz:g} Hz, more "
            f"than the {MAX_STREAM_CYCLES} one recording may hold; lower --periods or --rate."
        )


def check_check_rate(rate_hz: Any, duration_s: float | None = None,
                     what: str = "--rate") -> float:
    """A dense-check rate in ``(0, MAX_CHECK_RATE_HZ]``, and with ``duration_s`` the
    samples it implies within :data:`MAX_CHECK_SAMPLES`."""
    r = check_number(rate_hz, f"{what} (Hz)", 0.0, MAX_CHECK_RATE_HZ, lo_open=True)
    if duration_s is not None and duration_s * r > MAX_CHECK_SAMPLES:
        raise InputError(
            f"checking {duration_s:g} s at {r:g} Hz takes {duration_s * r:.3g} samples, more "
            f"than {MAX_CHECK_SAMPLES}; lower {what}."
        )
    return r


def check_trajectory_tree(d: Any) -> None:
    """Bounds of a trajectory file's JSON before anything is built from it: nesting of
    ``sequence`` parts, their number, a Fourier file's ``wf``/``periods``, a sampled
    file's ``rate_hz``. Raises :class:`TrajectoryError`."""
    count = 0
    stack: list[tuple[Any, int]] = [(d, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_NESTING:
            raise TrajectoryError(f"sequences are nested deeper than {MAX_NESTING} levels.")
        count += 1
        if count > MAX_PARTS:
            raise TrajectoryError(f"the trajectory has more than {MAX_PARTS} parts.")
        if not isinstance(node, dict):
            continue
        kind = node.get("kind")
        if kind == "fourier":
            wf = node.get("wf")
            if isinstance(wf, (int, float)) and not isinstance(wf, bool):
                _traj_number(wf, "wf (rad/s)", 2 * math.pi / MAX_DURATION_S, 2 * math.pi * 1e3)
            _periods(node.get("periods", 1))
        elif kind == "sampled":
            r = node.get("rate_hz")
            if isinstance(r, (int, float)) and not isinstance(r, bool):
                _traj_number(r, "rate_hz", 0.0, MAX_FILE_RATE_HZ, lo_open=True)
        parts = node.get("parts")
        if isinstance(parts, list):
            stack.extend((p, depth + 1) for p in parts)


def _traj_number(v: float, what: str, lo: float, hi: float, lo_open: bool = False) -> None:
    try:
        check_number(v, what, lo, hi, lo_open=lo_open)
    except InputError as exc:
        raise TrajectoryError(str(exc)) from None


def _periods(p: Any) -> None:
    if isinstance(p, (int, float)) and not isinstance(p, bool):
        _traj_number(p, "periods", 1, MAX_PERIODS)
