"""Heartbeat consumer watchdog over canopen's heartbeat reception.

canopen 2.4 records heartbeats (``node.nmt.timestamp``, heartbeat callbacks) but has no
consumer timeout. :class:`HeartbeatWatchdog` remembers when each node was last heard
(master :func:`time.perf_counter` clock) and, once armed, reports a node silent for
longer than :attr:`HeartbeatWatchdog.TIMEOUT_S` with :class:`HeartbeatLost`, and a node
that leaves NMT OPERATIONAL with :class:`DriveError`, through the ``on_fault`` callback
(once per node). A small thread checks on a timer (``Event.wait``); :meth:`check` can
also be called from the cycle loop.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence

import canopen

from drivers.errors import DriveError, HeartbeatLost

__all__ = ["NMT_OPERATIONAL", "HeartbeatWatchdog"]

log = logging.getLogger(__name__)

NMT_BOOTUP = 0
NMT_OPERATIONAL = 5
_NMT_NAMES = {0: "BOOT-UP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}


class HeartbeatWatchdog:
    """Watches the heartbeats of ``nodes``.

    :param nodes: the remote nodes (their ``nmt`` objects get a heartbeat callback).
    :param on_fault: called with the error, from the notifier or watchdog thread; must not block.
    :param timeout_s: silence allowed (default :attr:`TIMEOUT_S`).
    """

    TIMEOUT_S: float = 0.2  #: a node silent longer than this is lost

    def __init__(
        self,
        nodes: Sequence[canopen.RemoteNode],
        on_fault: Callable[[DriveError], None],
        timeout_s: float | None = None,
    ) -> None:
        self.timeout_s = self.TIMEOUT_S if timeout_s is None else float(timeout_s)
        self._on_fault = on_fault
        self._lock = threading.Lock()
        self._ids = [int(n.nmt.id) for n in nodes]
        self._last: dict[int, float | None] = {i: None for i in self._ids}
        self._state: dict[int, int | None] = {i: None for i in self._ids}
        self._seen_operational: dict[int, bool] = {i: False for i in self._ids}
        self._reported: set[int] = set()
        self._booted = {i: threading.Event() for i in self._ids}
        self._armed = False
        self._closed = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        for node in nodes:
            node.nmt.add_heartbeat_callback(self._callback(int(node.nmt.id)))

    def _callback(self, node_id: int) -> Callable[[int], None]:
        def beat(state: int) -> None:
            self._beat(node_id, state)

        return beat

    def _beat(self, node_id: int, state: int) -> None:
        """canopen notifier thread: record, never block."""
        if self._closed:
            return
        now = time.perf_counter()
        error: DriveError | None = None
        with self._lock:
            self._last[node_id] = now
            self._state[node_id] = state
            if state == NMT_BOOTUP:
                self._booted[node_id].set()
            if state == NMT_OPERATIONAL:
                self._seen_operational[node_id] = True
            elif self._armed and self._seen_operational[node_id] and node_id not in self._reported:
                self._reported.add(node_id)
                name = _NMT_NAMES.get(state, f"state {state}")
                error = DriveError(f"drive {node_id} left NMT OPERATIONAL (heartbeat says {name})",
                                   node_id=node_id)
        if error is not None:
            self._on_fault(error)

    def wait_bootup(self, timeout_s: float) -> list[int]:
        """Wait for every node's boot-up; return the ids not heard within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        for i in self._ids:
            self._booted[i].wait(max(0.0, deadline - time.monotonic()))
        return [i for i in self._ids if not self._booted[i].is_set()]

    def clear_bootup(self) -> None:
        for ev in self._booted.values():
            ev.clear()

    def nmt_state(self, node_id: int) -> int | None:
        """Last NMT state heard from ``node_id`` (None before any heartbeat)."""
        return self._state[node_id]

    def arm(self) -> None:
        """Start watching: every node must be heard within the timeout from now on."""
        now = time.perf_counter()
        with self._lock:
            for i in self._ids:
                self._last[i] = now
            self._reported.clear()
            self._armed = True
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="dynid-heartbeat", daemon=True)
            self._thread.start()

    def disarm(self) -> None:
        with self._lock:
            self._armed = False

    def check(self, now: float | None = None) -> HeartbeatLost | None:
        """Report (through ``on_fault``, once per node) and return the first node lost, if any."""
        t = time.perf_counter() if now is None else now
        lost: HeartbeatLost | None = None
        with self._lock:
            if not self._armed:
                return None
            for i in self._ids:
                last = self._last[i]
                if i in self._reported or last is None:
                    continue
                silent = t - last
                if silent > self.timeout_s:
                    self._reported.add(i)
                    lost = HeartbeatLost(
                        f"drive {i} sent no heartbeat for {silent * 1000:.0f} ms "
                        f"(timeout {self.timeout_s * 1000:.0f} ms)",
                        node_id=i, timeout_s=self.timeout_s,
                    )
                    break
        if lost is not None:
            self._on_fault(lost)
        return lost

    def _run(self) -> None:
        period = max(self.timeout_s / 4.0, 0.005)
        while not self._stop.wait(period):
            self.check()

    def close(self) -> None:
        """Stop the watchdog thread; idempotent."""
        self._closed = True
        self.disarm()
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=1.0)
