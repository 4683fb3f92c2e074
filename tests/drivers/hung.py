"""A hung master for supervision tests: ``DriveCell.run`` in a thread whose sample hook
blocks at a chosen cycle, so the master's heartbeat and setpoint stream stop while the
process lives on."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator
from typing import Any


@contextlib.contextmanager
def hung_master(cell: Any, setpoints: Callable[[int], Any], n_cycles: int, at_cycle: int,
                rate: float, hang_s: float = 10.0) -> Iterator[list[BaseException]]:
    """Run ``cell.run(setpoints, n_cycles, ...)`` in a thread that hangs in its sample hook
    at cycle ``at_cycle`` for up to ``hang_s`` s. The body runs while it hangs; on leaving,
    the hook is released and the thread joined. Yields the list that then holds what
    ``run`` raised."""
    hang, hung = threading.Event(), threading.Event()

    def on_sample(s: Any) -> None:
        if s.setpoint_index == at_cycle:
            hung.set()
            hang.wait(hang_s)

    errors: list[BaseException] = []

    def master() -> None:
        try:
            cell.run(setpoints, n_cycles, on_sample, rate)
        except BaseException as exc:
            errors.append(exc)

    thread = threading.Thread(target=master)
    thread.start()
    try:
        assert hung.wait(5.0), f"the master never reached the cycle it hangs at: {errors!r}"
        yield errors
    finally:
        hang.set()
        thread.join(10.0)
