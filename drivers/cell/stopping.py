"""The stop path: what the cell does to its drives after a fault, a stop or at the end.

:func:`quick_stop_drives` quick-stops EVERY drive (by RPDO + SYNC where it can, then by SDO);
:func:`pace_stop_ramps` keeps SYNC, the quick-stop RPDOs and the master heartbeat going until
each drive says its stop is done (:func:`drivers.cell.supervision.stop_settled`), so that
disabling voltage does not cut the ramp; :func:`disable_drives` then disables each drive,
switches off its consumer heartbeat entry (an orderly end leaves no heartbeat error) and
sends it to PRE-OPERATIONAL. None of them raises: a lost drive cannot be reached anyway,
failures are logged. :class:`drivers.cell.drive_cell.DriveCell` calls them from ``quick_stop_all``
and
``shutdown``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence

import can

from drivers.cell.supervision import release_consumer, stop_settled
from drivers.drive.cia402 import Cia402Drive
from drivers.errors import DriveError

__all__ = ["disable_drives", "pace_stop_ramps", "quick_stop_drives"]

log = logging.getLogger(__name__)


def quick_stop_drives(drives: Sequence[Cia402Drive], rpdo_stop: Callable[[], None] | None,
                      *, fault: bool) -> None:
    """Quick stop every drive: ``rpdo_stop()`` first (RPDOs with controlword 0x02 and a
    SYNC; None: skipped), then 0x6040 = 0x02 by SDO to each. ``fault=False``: the orderly
    stop at the end of a run (logged at INFO, not as a warning). Never raises."""
    try:
        if rpdo_stop is not None:
            rpdo_stop()
    except DriveError as exc:
        log.error("quick stop by RPDO failed: %s", exc)
    for d in drives:
        try:
            d.quick_stop()
        except DriveError as exc:
            log.error("quick stop of drive %d by SDO failed: %s", d.node_id, exc)
    log.log(logging.WARNING if fault else logging.INFO, "all drives quick-stopped")


def pace_stop_ramps(drives: Sequence[Cia402Drive], period_s: float, timeout_s: float,
                    pace: Callable[[], None]) -> bool:
    """Call ``pace()`` (quick-stop RPDOs, SYNC, master heartbeat) every ``period_s`` until
    every drive's stop is done by its own word, at most ``timeout_s``. Never raises: a
    ``pace`` that fails (:class:`DriveError`) ends it, logged, and False is returned (the
    ramps may be tried again); True once they are done or the time is up."""
    ticker = threading.Event()  # never set: only paces the SYNC frames
    t0 = time.perf_counter()
    deadline = t0 + timeout_s
    while time.perf_counter() < deadline:
        if all(stop_settled(d.statusword) for d in drives):
            log.info("every drive stopped after %.3f s", time.perf_counter() - t0)
            return True
        try:
            pace()
        except DriveError as exc:
            log.error("cannot pace the quick stop with SYNC: %s", exc)
            return False
        ticker.wait(period_s)
    stuck = [d.node_id for d in drives if not stop_settled(d.statusword)]
    log.warning("drives %s did not report their stop done after %g s; disabling them "
                "anyway", stuck, timeout_s)
    return True


def disable_drives(drives: Sequence[Cia402Drive], tick: Callable[[], object] | None,
                   consumer_subs: dict[int, int]) -> None:
    """Per drive: ``tick()`` the master heartbeat (it is still watched until released),
    disable voltage, switch its consumer heartbeat entry (``consumer_subs[node_id]``, popped)
    off, NMT PRE-OPERATIONAL. Never raises; a drive that fails is logged and skipped."""
    for d in drives:
        try:
            if tick is not None:  # still here until released
                tick()
            d.disable()
            sub = consumer_subs.pop(d.node_id, None)
            if sub is not None:  # leaving on purpose: no heartbeat error
                release_consumer(d, sub)
            d.node.nmt.state = "PRE-OPERATIONAL"
        except (DriveError, can.CanError, OSError) as exc:
            log.warning("drive %d: disabling failed: %s", d.node_id, exc)
