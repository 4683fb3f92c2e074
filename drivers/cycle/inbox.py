"""What other threads tell a running cell: its first fault, a stop request, each drive's EMCY.

The notifier thread (EMCY, heartbeat, bus health), a signal handler or an operator's thread
post here; the SYNC loop looks in at every cycle and wakes early when something came in
(:attr:`FaultInbox.wake`). The first fault wins: the run ends with the cause that came first,
not with a consequence that followed it.
"""

from __future__ import annotations

import threading

from drivers.errors import DriveError, EmergencyReceived, StopRequested

__all__ = ["FaultInbox"]


class FaultInbox:
    """One cell's inbox of faults and stop requests; every method is thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        #: set whenever a fault or stop request comes in: the loop's waits end early
        self.wake = threading.Event()
        self._fault: DriveError | None = None
        self._stop_reason: str | None = None
        self._emcy: dict[int, EmergencyReceived] = {}

    def set_fault(self, error: DriveError) -> None:
        """Post a fault (kept only if it is the first) and wake the loop."""
        with self._lock:
            if self._fault is None:
                self._fault = error
        self.wake.set()

    def request_stop(self, reason: str) -> None:
        """Ask the loop to stop at its next cycle with :class:`StopRequested`."""
        with self._lock:
            if self._stop_reason is None:
                self._stop_reason = reason
        self.wake.set()

    def note_emcy(self, node_id: int, error: EmergencyReceived) -> None:
        """Keep drive ``node_id``'s first EMCY (the checks name it when its drive faults)."""
        with self._lock:
            self._emcy.setdefault(node_id, error)

    def emcy_of(self, node_id: int) -> EmergencyReceived | None:
        """The first EMCY drive ``node_id`` sent since :meth:`clear_faults`, or None."""
        with self._lock:
            return self._emcy.get(node_id)

    def clear_faults(self) -> None:
        """Forget faults and EMCYs (a cell starting anew); a stop request stays."""
        with self._lock:
            self._fault, self._emcy = None, {}

    @property
    def fault(self) -> DriveError | None:
        """The first fault posted, or None."""
        with self._lock:
            return self._fault

    def pending(self) -> bool:
        """A fault or a stop request came in."""
        with self._lock:
            return self._fault is not None or self._stop_reason is not None

    def raise_pending(self) -> None:
        """:raises DriveError: the first fault posted, else :class:`StopRequested` if a
        stop was requested; nothing when neither came in."""
        with self._lock:
            fault, reason = self._fault, self._stop_reason
        if fault is not None:
            raise fault
        if reason is not None:
            raise StopRequested(f"stop requested: {reason}")
