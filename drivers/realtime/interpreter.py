"""Interpreter settings for the SYNC master loop: no garbage-collector pauses, short GIL turns.

Two CPython behaviours stall a cycle loop by far more than a 2 ms SYNC period:

* the cyclic garbage collector: a full (generation 2) collection walks every object
  the process holds (pinocchio, pyarrow, canopen's object dictionaries ...), 40-60 ms
  measured on the cell PC class of machine; generation 1 takes 1-2 ms.
* the GIL switch interval (:func:`sys.getswitchinterval`, 5 ms by default): a thread
  woken by a TPDO or by its cycle timer waits up to that long for the GIL while another
  thread (simulated drives, journal writer) computes.

:func:`realtime_interpreter` is a context manager: on entry it moves every object alive
then into the permanent generation (:func:`gc.freeze`, so a collection never walks them),
disables automatic collection (:func:`gc.disable`) and sets a short switch interval; on
exit, also by an exception, it restores all three as they were. The loop allocates
almost no cyclic garbage (measured: about 300 objects in 10 000 cycles at 500 Hz), so
nothing accumulates noticeably even over a long recording; whatever there is gets
collected after the exit.

These settings are process-wide. Nested or concurrent users (two cells in one process)
are counted: the settings of the first entry are restored by the last exit.

A short switch interval bounds how long the loop waits for the lock, not how often: a
background thread of the same process (the journal writer) that wakes while the loop is
sending takes the lock at each of the loop's system calls, and the loop waits for it
after every frame sent. :data:`quiet_windows` (:class:`QuietWindows`) lets the loop
offer the stretches it waits for its next slot anyway; the journal writer does its
Python work in those, not while the loop needs the lock.
"""

from __future__ import annotations

import gc
import math
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["QuietWindows", "quiet_windows", "realtime_active", "realtime_interpreter"]

_lock = threading.Lock()
_users = 0
_saved: tuple[float, bool, bool] | None = None  # switch interval, gc enabled, we froze


def realtime_active() -> bool:
    """A :func:`realtime_interpreter` body is running (a SYNC loop's cycles, somewhere in
    this process)."""
    return _users > 0


@contextmanager
def realtime_interpreter(switch_interval_s: float | None, freeze_gc: bool) -> Iterator[None]:
    """Run the body with ``switch_interval_s`` (None: unchanged) and, with ``freeze_gc``, the
    garbage collector frozen and disabled; everything is restored on exit."""
    global _users, _saved
    with _lock:
        if _users == 0:
            froze = freeze_gc and gc.get_freeze_count() == 0  # never unfreeze someone else's
            _saved = (sys.getswitchinterval(), gc.isenabled(), froze)
            if switch_interval_s is not None:
                sys.setswitchinterval(switch_interval_s)
            if freeze_gc:
                gc.disable()
            if froze:
                gc.freeze()
        _users += 1
    try:
        yield
    finally:
        with _lock:
            _users -= 1
            if _users == 0 and _saved is not None:
                interval, enabled, froze = _saved
                _saved = None
                sys.setswitchinterval(interval)
                if froze:
                    gc.unfreeze()
                if enabled:
                    gc.enable()


class QuietWindows:
    """The SYNC loop's waits for its next slot, offered to the process's background
    threads (see the module docstring); thread-safe.

    The loop, while it :meth:`offers` them, calls :meth:`open` before each such wait
    (``time.perf_counter()`` at which it ends) and :meth:`close` after it. A background
    thread calls :meth:`wait` before each piece of its work.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition(threading.Lock())
        self._until = -math.inf  # perf_counter end of the open window; -inf: none open
        self._offering = 0  # loops offering their waits now

    @contextmanager
    def offers(self) -> Iterator[None]:
        """The body (a SYNC loop's cycles) opens windows."""
        with self._cond:
            self._offering += 1
        try:
            yield
        finally:
            with self._cond:
                self._offering -= 1
                self._until = -math.inf
                self._cond.notify_all()  # a waiting thread need not wait for a window now

    def open(self, until: float) -> None:
        """The loop waits until ``until`` (``time.perf_counter()`` s) from now on."""
        with self._cond:
            self._until = until
            self._cond.notify_all()

    def close(self) -> None:
        """The loop's wait ended (it needs the interpreter lock again)."""
        with self._cond:
            self._until = -math.inf

    def wait(self, min_s: float, max_s: float) -> bool:
        """Block until the loop waits with ``min_s`` (s) or more of its wait left: True.
        False at once where no loop offers its waits, else after ``max_s`` without one."""
        deadline = time.perf_counter() + max_s
        with self._cond:
            while self._offering:
                now = time.perf_counter()
                if self._until - now >= min_s:
                    return True
                if now >= deadline:
                    return False
                self._cond.wait(deadline - now)
            return False


#: the process's one :class:`QuietWindows` (the SYNC loop offers, the journal writer waits)
quiet_windows = QuietWindows()
