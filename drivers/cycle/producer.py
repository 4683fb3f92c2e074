"""Who puts the SYNC frames on the bus: :class:`SyncProducer`, and the bus's own periodic
sender of them, :class:`PeriodicSync`.

``LOOP`` (the default): the master's Python loop sends each SYNC at its slot
(:class:`drivers.cycle.loop.SyncLoop`). ``BUS``: the SYNC comes from python-can's
:meth:`can.BusABC.send_periodic` (on SocketCAN the kernel's broadcast manager, free of the
GIL and of the loop's scheduling; elsewhere python-can's ``ThreadBasedCyclicSendTask``),
and the loop is locked to each SYNC's echo (:mod:`drivers.cycle.echo_loop`), so the bus
must hand the master's own frames back (:attr:`drivers.bus.base.BusBackend.OWN_ECHO`,
:func:`check_echo`). With a SYNC counter (0x1019 overflow ``N``) the sender is given the
sequence of the N frames with counter bytes 1..N, which it cycles.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from enum import IntEnum

import can

from drivers.cycle.answers import StampMode
from drivers.errors import BusError, ConfigurationError
from drivers.spec import BusSpec

__all__ = ["SYNC_COB_ID", "PeriodicSync", "SyncProducer", "check_echo", "sync_frames"]

log = logging.getLogger(__name__)

SYNC_COB_ID = 0x80


class SyncProducer(IntEnum):
    """Who sends the SYNC frames (see module docstring)."""

    LOOP = 0  #: the master's loop, each at its slot
    BUS = 1  #: the bus's periodic sender; the loop follows the echoes

    @classmethod
    def parse(cls, value: str | int) -> SyncProducer:
        """``"loop"`` / ``"bus"`` (any case) or a member.

        :raises ConfigurationError: anything else (one sentence).
        """
        if isinstance(value, cls):
            return value
        if isinstance(value, str) and value.strip().upper() in cls.__members__:
            return cls[value.strip().upper()]
        raise ConfigurationError(
            f"the SYNC producer must be 'loop' or 'bus', not {value!r}")

    @property
    def label(self) -> str:
        """The configuration's name of it (``"loop"``, ``"bus"``)."""
        return self.name.lower()


def check_echo(producer: SyncProducer, mode: StampMode, bus: BusSpec, own_echo: bool) -> None:
    """Refuse a bus-produced SYNC on a bus whose echoes the cell will not get.

    ``mode``: how the cell files TPDOs on this bus (:func:`drivers.cell.bringup.stamp_mode_of`,
    which asks for the echo when the bus produces SYNC); ``own_echo``: the backend can echo.

    :raises ConfigurationError: the loop could not see the SYNCs (one sentence).
    """
    if producer != SyncProducer.BUS or mode == StampMode.BUS:
        return
    where = f"CAN interface {bus.interface!r}"
    if not own_echo:
        why = f"{where} cannot hand the master's own frames back"
    else:
        why = f"the bus option receive_own_messages is off for {where}"
    raise ConfigurationError(
        f"sync_producer 'bus' needs the echo of every SYNC (the loop is locked to it), but "
        f"{why}; use sync_producer 'loop'")


def sync_frames(counter: int) -> list[can.Message]:
    """The SYNC frames the periodic sender cycles: one without data, or with a SYNC counter
    of overflow ``counter`` (2..240) the ``counter`` frames carrying 1..counter."""
    if not counter:
        return [can.Message(arbitration_id=SYNC_COB_ID, is_extended_id=False, data=b"")]
    return [can.Message(arbitration_id=SYNC_COB_ID, is_extended_id=False, data=bytes([v]))
            for v in range(1, counter + 1)]


class PeriodicSync:
    """The bus's periodic SYNC sender of one run: started with :meth:`start`, stopped with
    :meth:`stop` (idempotent, from any thread).

    :meth:`stop` returns only once no further SYNC can leave: python-can's thread-based
    task only raises a flag, so its thread is joined (at most :attr:`JOIN_TIMEOUT_S`); the
    kernel's task is deleted by its own stop.
    """

    #: how long :meth:`stop` waits for a thread-based sender to finish its last frame (s)
    JOIN_TIMEOUT_S: float = 1.0
    #: of the period: python-can's thread-based sender catches up after a late wake-up
    #: with its missed SYNCs back to back (measured here at 500 Hz: gaps of 12 µs, whose
    #: answers no stamp can tell apart); it is held to at least this gap instead
    MIN_GAP_FRACTION: float = 0.5

    def __init__(self) -> None:
        self._task: can.broadcastmanager.CyclicSendTaskABC | None = None
        self._lock = threading.Lock()
        self.period_s = 0.0  #: the period it was started with (s)
        self._release = threading.Event()

    def start(self, bus: can.BusABC, frames: list[can.Message], period_s: float) -> None:
        """Start sending ``frames`` cyclically, one every ``period_s``, first at once.

        :raises BusError: the bus cannot send periodically (from python-can's error).
        """
        with self._lock:
            if self._task is not None:
                raise BusError("the periodic SYNC is already running")
            try:
                task = bus.send_periodic(frames, period_s, store_task=True)
            except (can.CanError, OSError, ValueError, NotImplementedError) as exc:
                raise BusError(f"the bus cannot send the SYNC periodically: {exc}") from exc
            self._task = task
            self.period_s = float(period_s)
            self._release = threading.Event()
            if isinstance(task, can.broadcastmanager.ThreadBasedCyclicSendTask):
                task.modifier_callback = self._pacer(self.MIN_GAP_FRACTION * period_s)
                log.warning(
                    "the SYNC comes from python-can's sender thread on this bus (%s), which "
                    "waits for the interpreter lock like the SYNC loop would; "
                    "sync_producer 'bus' is meant for SocketCAN (the kernel's broadcast "
                    "manager)", type(bus).__name__)
        log.info("SYNC produced by the bus every %.3f ms (%s, %d frame(s))", period_s * 1e3,
                 type(task).__name__, len(frames))

    def _pacer(self, gap_s: float) -> Callable[[can.Message], None]:
        """python-can's ``modifier_callback``, called by its thread before each frame: waits
        until ``gap_s`` after the one before (released at once by :meth:`stop`)."""
        last: list[float] = []
        release = self._release

        def pace(msg: can.Message) -> None:
            if last and (wait := last[0] + gap_s - time.perf_counter()) > 0:
                release.wait(wait)
            last[:] = [time.perf_counter()]

        return pace

    @property
    def running(self) -> bool:
        return self._task is not None

    def stop(self) -> None:
        """Stop the sender; when this returns, it sends no more SYNC. Never raises (a
        failure is logged: the cell is stopping anyway)."""
        with self._lock:  # held to the end: a second caller returns only once it is over
            task, self._task = self._task, None
            if task is None:
                return
            try:
                task.stop()
                self._release.set()
            except (can.CanError, OSError, ValueError) as exc:
                log.error("stopping the periodic SYNC failed: %s", exc)
            thread = getattr(task, "thread", None)  # ThreadBasedCyclicSendTask's sender
            if isinstance(thread, threading.Thread) and thread is not threading.current_thread():
                thread.join(self.JOIN_TIMEOUT_S)
                if thread.is_alive():
                    log.error("the periodic SYNC sender did not stop within %.1f s",
                              self.JOIN_TIMEOUT_S)
        log.info("periodic SYNC stopped")
