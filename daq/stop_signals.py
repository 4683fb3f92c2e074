"""SIGINT/SIGTERM during a recording: one controlled stop, then acknowledgements only.

A recording installs :func:`shield_signals` for its whole run, the stop and the session
write included: Python's default SIGINT handler would raise ``KeyboardInterrupt`` at a
second Ctrl-C anywhere -- in the middle of the quick stop or of the Parquet write -- and
the session would be lost with "nothing was moving" printed while the robot moved.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["shield_signals"]


@contextlib.contextmanager
def shield_signals(first: Callable[[str], None], again: Callable[[str], None]) -> Iterator[None]:
    """SIGINT/SIGTERM for the whole recording, stop and save included (main thread only):
    the first one calls ``first(reason)`` (a controlled stop); every further one calls
    ``again(reason)`` (an acknowledgement) and can interrupt nothing, so no
    ``KeyboardInterrupt`` ever cuts the stop or the session write."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    names = {signal.SIGINT: "Ctrl-C (SIGINT)", signal.SIGTERM: "SIGTERM"}
    old: dict[signal.Signals, Any] = {}
    seen = [0]

    def handler(signum: int, _frame: Any) -> None:
        reason = names.get(signal.Signals(signum), f"signal {signum}")
        seen[0] += 1
        (first if seen[0] == 1 else again)(reason)

    for sig in names:
        old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
