"""The SYNC loop's own receiver: while a run's cycles go out, the loop thread reads the bus.

Outside :meth:`drivers.cycle.loop.SyncLoop.run`, python-can's :class:`can.Notifier` thread
reads the bus and hands each frame to the canopen network's listeners. During the cycles
that thread and the loop thread would share the interpreter lock, and the lock knows no
priorities: every frame the loop sends (each RPDO, the SYNC) releases it for the system
call, the receive thread takes it to file an answer, and the loop waits for it back, up to
the switch interval, per frame. Measured at 500 Hz with the simulated cell in its own
process (``bench/daq_bench.py`` link rows): writing six RPDOs, normally 0.2 ms, then took up
to 1.6 ms, and most of the recorder's remaining skipped slots came from such cycles.

:class:`LoopReceiver` stops the notifier for the cycles and lets the loop thread read
instead, whenever it would wait anyway (for its next slot, for a cycle's answers): each
frame goes to the same listeners in the same order, in the loop thread; nothing reads the
bus meanwhile, and nothing else contends for the lock but the journal writer.
:meth:`LoopReceiver.resume` starts a new notifier (before the controlled stop at the end
of a run, which waits on SDO answers and statuswords). A waiting loop still sees a stop or
fault raised by another thread (heartbeat watchdog, signal handler) through ``wake``.

A receive error is offered to the listeners' ``on_error`` as the notifier does; one that
none of them takes is raised as :class:`~drivers.errors.BusError` from it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import can

from drivers.errors import BusError

__all__ = ["LoopReceiver"]

log = logging.getLogger(__name__)


class LoopReceiver:
    """Reads ``network``'s bus in the calling thread while active (see the module docstring).

    :param network: a connected canopen network (``bus``, ``listeners``, ``notifier``).
    :param wake: set by other threads when the loop must look at a stop or fault now.
    """

    #: the longest single read (s): bounds how late a ``wake`` is seen while waiting
    MAX_READ_S: float = 0.002
    #: at most this many frames already queued are filed when a wait ends
    MAX_DRAIN: int = 256

    def __init__(self, network: Any, wake: threading.Event) -> None:
        self.network = network
        self.wake = wake
        self.active = False
        self.frames = 0  #: frames dispatched by the loop thread
        self._listeners: list[Any] = []  #: the notifier's listeners, in its order

    def __enter__(self) -> LoopReceiver:
        notifier = getattr(self.network, "notifier", None)
        if notifier is not None:
            self._listeners = list(notifier.listeners)
            # Notifier.stop() would also stop every listener (close the CAN log, ...): it
            # stops a forwarder instead, which hands on every frame until its thread ends
            notifier.listeners = [_Forward(self._listeners)]
            notifier.stop(getattr(self.network, "NOTIFIER_SHUTDOWN_TIMEOUT", 5.0))
            self.network.notifier = None
        else:
            self._listeners = list(self.network.listeners)
        self.active = True
        return self

    def __exit__(self, *exc: object) -> None:
        self.resume()

    def resume(self) -> None:
        """A notifier thread reads the bus again; idempotent."""
        if not self.active:
            return
        self.active = False
        net = self.network
        if getattr(net, "bus", None) is not None:
            net.notifier = can.Notifier(net.bus, self._listeners,
                                        getattr(net, "NOTIFIER_CYCLE", 1.0))

    def wait(self, until: float, done: Callable[[], bool] | None = None) -> bool:
        """Read and dispatch frames until ``done()`` (then True), ``until``
        (``time.perf_counter()``; then ``done()``'s value, False without one) or ``wake``;
        the frames already queued when it ends are dispatched first.

        :raises BusError: the bus failed and no listener took the error.
        """
        while True:
            if done is not None and done():
                return True
            remaining = until - time.perf_counter()
            if remaining <= 0.0 or self.wake.is_set():
                # what has arrived by now is filed, as a notifier thread would have
                for _ in range(self.MAX_DRAIN):
                    if (done is not None and done()) or not self._read(0.0):
                        break
                return done() if done is not None else False
            self._read(min(remaining, self.MAX_READ_S))

    def _read(self, timeout: float) -> bool:
        """One frame, if one comes within ``timeout``, to every listener; True if one did."""
        try:
            msg = self.network.bus.recv(timeout)
        except Exception as exc:  # the notifier's rule: the listeners may take it
            if not self._on_error(exc):
                raise BusError(f"reading the CAN bus failed: {exc}") from exc
            return False
        if msg is None:
            return False
        self.frames += 1
        for listener in self._listeners:
            listener(msg)
        return True

    def _on_error(self, exc: Exception) -> bool:
        handled = False
        for listener in self._listeners:
            on_error = getattr(listener, "on_error", None)
            if on_error is None:
                continue
            try:
                on_error(exc)
            except NotImplementedError:
                continue
            handled = True
        if handled:
            log.debug("receive error taken by a listener: %s", exc)
        return handled


class _Forward(can.Listener):
    """Hands every frame to ``listeners``; its :meth:`stop` stops none of them."""

    def __init__(self, listeners: list[Any]) -> None:
        self.listeners = listeners

    def on_message_received(self, msg: can.Message) -> None:
        for listener in self.listeners:
            listener(msg)

    def stop(self) -> None:
        pass
