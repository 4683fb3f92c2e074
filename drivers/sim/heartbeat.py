"""CiA 301 heartbeat producer of a simulated drive: one timer thread, stoppable."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import canopen

__all__ = ["HeartbeatProducer"]

logger = logging.getLogger(__name__)


class HeartbeatProducer:
    """Sends ``0x700 + node_id`` with the NMT state byte every ``period_s`` seconds.

    The period comes from 0x1017 (:meth:`set_period`; 0 stops it). :meth:`suspend`
    silences it for fault injection until :meth:`resume`. :meth:`close` ends the thread.
    """

    JOIN_TIMEOUT_S: float = 1.0  #: how long :meth:`close` waits for the thread

    def __init__(self, network: canopen.Network, node_id: int, state: Callable[[], int]) -> None:
        self._network = network
        self._cob_id = 0x700 + node_id
        self._state = state
        self._cond = threading.Condition()
        self._period = 0.0
        self._suspended = False
        self._closed = False
        self._due = 0.0
        self.sent = 0  #: heartbeat frames sent so far
        self._thread = threading.Thread(
            target=self._run, name=f"sim-heartbeat-{node_id}", daemon=True
        )
        self._thread.start()

    @property
    def period_s(self) -> float:
        return self._period

    @property
    def suspended(self) -> bool:
        return self._suspended

    def set_period(self, period_s: float) -> None:
        """Produce every ``period_s`` s from now on (first frame at once); 0 stops."""
        with self._cond:
            self._period = max(0.0, float(period_s))
            self._due = time.monotonic()
            self._cond.notify_all()

    def suspend(self) -> None:
        """Stop producing (the drive 'goes silent') until :meth:`resume`."""
        with self._cond:
            self._suspended = True
            self._cond.notify_all()

    def resume(self) -> None:
        with self._cond:
            self._suspended = False
            self._due = time.monotonic()
            self._cond.notify_all()

    def close(self) -> None:
        """End the thread; idempotent."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(self.JOIN_TIMEOUT_S)

    def _run(self) -> None:
        while True:
            with self._cond:
                if self._closed:
                    return
                if self._period <= 0.0 or self._suspended:
                    self._cond.wait()
                    continue
                delay = self._due - time.monotonic()
                if delay > 0.0:
                    self._cond.wait(delay)
                    continue
                self._due += self._period
                if self._due < time.monotonic():  # fell behind: no burst of frames
                    self._due = time.monotonic() + self._period
            try:
                self._network.send_message(self._cob_id, bytes([self._state() & 0x7F]))
                self.sent += 1
            except Exception as exc:  # bus gone while shutting down: stop quietly
                logger.debug("heartbeat 0x%X not sent: %s", self._cob_id, exc)
                with self._cond:
                    if self._closed:
                        return
