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
"""

from __future__ import annotations

import gc
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["realtime_active", "realtime_interpreter"]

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
