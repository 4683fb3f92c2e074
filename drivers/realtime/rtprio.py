"""Optional real-time scheduling (SCHED_FIFO) for the SYNC loop and the receive threads.

``rt_priority`` 0 (the default) changes nothing. 1..99 puts the calling thread (the cycle
loop) and the given threads (python-can's receive thread) under SCHED_FIFO at that
priority for the body of :func:`fifo_priority`, and restores their policies on exit.

Every other Python thread of the process (the journal writer, the heartbeat watchdog, an
in-process simulator's threads) goes to SCHED_FIFO one priority lower for the same time.
They all take the interpreter lock, and the lock knows no priorities: a thread under the
normal policy that holds it when another process preempts it keeps the real-time loop
waiting until the kernel gives that thread its CPU back, several milliseconds on a busy
machine (measured with ``bench/daq_bench.py``: such cycles were most of the recorder's own
losses at 500 Hz). Under SCHED_FIFO no normal process preempts them; one lower, they
never delay the loop while it is runnable itself. Threads started during the body inherit
their creator's policy (Linux); at the end they get the loop thread's original one.
Where the system does not permit it (no ``CAP_SYS_NICE``, no rtprio limit, not Linux),
:func:`check_permitted` says so in one sentence, before any drive is enabled.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

from drivers.errors import ConfigurationError

__all__ = ["check_permitted", "fifo_priority"]

log = logging.getLogger(__name__)

_HOW = ("give the process CAP_SYS_NICE (setcap cap_sys_nice+ep on the Python binary) or an "
        "rtprio limit (/etc/security/limits.conf), or set cell.rt_priority = 0")


def _range_check(priority: int) -> None:
    if not hasattr(os, "sched_setscheduler"):
        raise ConfigurationError(
            "rt_priority needs Linux scheduling (os.sched_setscheduler), which this system "
            "lacks; set cell.rt_priority = 0")
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        raise ConfigurationError(f"rt_priority must be {lo}..{hi} (SCHED_FIFO), not {priority}")


def _set(tids: Sequence[int], priority: int) -> list[tuple[int, int, int]]:
    """Apply SCHED_FIFO; returns what to restore. On failure, restores and raises."""
    saved: list[tuple[int, int, int]] = []
    try:
        for tid in tids:
            try:
                saved.append((tid, os.sched_getscheduler(tid),
                              os.sched_getparam(tid).sched_priority))
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:  # the thread ended meanwhile: nothing to schedule
                if saved and saved[-1][0] == tid:
                    saved.pop()
    except PermissionError as exc:
        _restore(saved)
        raise ConfigurationError(
            f"SCHED_FIFO priority {priority} is not permitted for this process: {_HOW}"
        ) from exc
    except OSError as exc:
        _restore(saved)
        raise ConfigurationError(f"cannot set SCHED_FIFO priority {priority}: {exc}") from exc
    return saved


def _restore(saved: Sequence[tuple[int, int, int]]) -> None:
    for tid, policy, prio in reversed(saved):
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(prio))
        except OSError as exc:  # the thread may have ended
            log.debug("cannot restore the scheduling of thread %d: %s", tid, exc)


def _is_fifo(tid: int) -> bool:
    try:
        return os.sched_getscheduler(tid) == os.SCHED_FIFO
    except OSError:
        return False


def check_permitted(priority: int) -> None:
    """Raise :class:`ConfigurationError` (one sentence) unless SCHED_FIFO at ``priority`` can
    be set; changes nothing. 0: nothing to check."""
    if priority == 0:
        return
    _range_check(priority)
    _restore(_set([threading.get_native_id()], priority))


def _native_ids(threads: Sequence[threading.Thread]) -> list[int]:
    return [t.native_id for t in threads if t.native_id is not None and t.is_alive()]


@contextmanager
def fifo_priority(priority: int, threads: Sequence[threading.Thread] = (),
                  *, others: bool = True) -> Iterator[None]:
    """SCHED_FIFO at ``priority`` for the calling thread and ``threads`` during the body;
    with ``others``, every other live Python thread of the process at ``priority - 1``
    (at least 1; see the module docstring)."""
    if priority == 0:
        yield
        return
    _range_check(priority)
    tids = [threading.get_native_id(), *_native_ids(threads)]
    rest = [tid for tid in _native_ids(threading.enumerate()) if tid not in tids] \
        if others else []
    lower = max(priority - 1, os.sched_get_priority_min(os.SCHED_FIFO))
    saved = _set(tids, priority)
    try:
        saved += _set(rest, lower)
    except ConfigurationError:
        _restore(saved)
        raise
    log.info("SCHED_FIFO priority %d for threads %s, %d for %s", priority, tids, lower, rest)
    known = {tid for tid, _, _ in saved}
    try:
        yield
    finally:
        _restore(saved)
        # threads started during the body inherited their creator's policy (a receive
        # thread restarted by the loop): they get the loop thread's own back
        _, policy, prio = saved[0]
        born = [t for t in _native_ids(threading.enumerate()) if t not in known]
        _restore([(tid, policy, prio) for tid in born if _is_fifo(tid)])
