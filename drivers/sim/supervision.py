"""A simulated drive's watch on the master: consumer heartbeat (0x1016) and RPDO deadline.

CiA 301: a consumer heartbeat entry (0x1016 sub n: bits 16..23 the producer's node id,
bits 0..15 the time in ms) is active from the first heartbeat received from that producer;
when no next one comes within the time, the heartbeat event fires once, and the entry is
inactive again until the producer is heard anew. An RPDO's event timer (0x14xx sub 5, ms)
is its deadline: monitoring starts with the first RPDO received after it was configured,
and a gap longer than it is an RPDO timeout. :class:`ConnectionWatch` keeps both on one
thread (``Condition.wait`` until the earliest deadline; no polling) and calls ``on_lost``
with ``("heartbeat", producer_id)`` or ``("rpdo", cob_id)``, outside any lock of its own.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Mapping

import canopen

__all__ = ["ConnectionWatch"]

logger = logging.getLogger(__name__)


class ConnectionWatch:
    """Consumer heartbeats and RPDO deadlines of one simulated drive (see module docstring).

    :param network: where the heartbeats arrive.
    :param on_lost: called from the watch thread with ``(kind, id)``; may take the drive's lock.
    """

    JOIN_TIMEOUT_S: float = 1.0  #: how long :meth:`close` waits for the thread

    def __init__(self, network: canopen.Network, name: str,
                 on_lost: Callable[[str, int], None]) -> None:
        self._network = network
        self._on_lost = on_lost
        self._cond = threading.Condition()
        self._closed = False
        self._timeout: dict[tuple[str, int], float] = {}
        self._due: dict[tuple[str, int], float | None] = {}
        self._subscribed: set[int] = set()
        self._thread = threading.Thread(target=self._run, name=f"sim-watch-{name}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ configuration
    def set_consumers(self, entries: Mapping[int, float]) -> None:
        """Producer node id -> consumer time (s); replaces every heartbeat entry."""
        with self._cond:
            self._replace("heartbeat", entries)
            wanted = {0x700 + p for p in entries}
        for cob in self._subscribed - wanted:
            with contextlib.suppress(KeyError, ValueError):
                self._network.unsubscribe(cob, self._on_heartbeat)
        for cob in wanted - self._subscribed:
            self._network.subscribe(cob, self._on_heartbeat)
        self._subscribed = wanted

    def set_rpdo_deadlines(self, deadlines: Mapping[int, float]) -> None:
        """RPDO COB-ID -> event timer (s); replaces every RPDO entry (monitoring restarts)."""
        with self._cond:
            self._replace("rpdo", deadlines)

    def _replace(self, kind: str, entries: Mapping[int, float]) -> None:
        for key in [k for k in self._timeout if k[0] == kind]:
            if key[1] not in entries or self._timeout[key] != entries[key[1]]:
                del self._timeout[key]
                self._due.pop(key, None)
        for ident, seconds in entries.items():
            if seconds > 0 and (kind, ident) not in self._timeout:
                self._timeout[(kind, ident)] = float(seconds)
                self._due[(kind, ident)] = None  # inactive until first reception
        self._cond.notify_all()

    def stop_rpdo_monitoring(self) -> None:
        """Deactivate every RPDO deadline until the next RPDO (e.g. leaving OPERATIONAL)."""
        with self._cond:
            for key in self._due:
                if key[0] == "rpdo":
                    self._due[key] = None
            self._cond.notify_all()

    # ------------------------------------------------------------------ reception
    def _heard(self, key: tuple[str, int]) -> None:
        with self._cond:
            timeout = self._timeout.get(key)
            if timeout is None:
                return
            was = self._due.get(key)
            self._due[key] = time.monotonic() + timeout
            if was is None:  # newly active: the thread may wait for nothing or later
                self._cond.notify_all()
            # else the deadline only moved later: the thread, woken at the old one, waits
            # again (no wake-up per frame: six drives at 500 Hz would be 3000 a second)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._heard(("heartbeat", can_id - 0x700))

    def rpdo_received(self, cob_id: int) -> None:
        """The drive received an RPDO on ``cob_id`` (starts or renews its deadline)."""
        self._heard(("rpdo", cob_id))

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        while True:
            fired: list[tuple[str, int]] = []
            with self._cond:
                if self._closed:
                    return
                now = time.monotonic()
                active = [(d, k) for k, d in self._due.items() if d is not None]
                for due, key in active:
                    if due <= now:
                        self._due[key] = None  # once, until heard again
                        fired.append(key)
                if not fired:
                    pending = [d for d, _ in active]
                    self._cond.wait(min(pending) - now if pending else None)
                    continue
            for kind, ident in fired:
                try:
                    self._on_lost(kind, ident)
                except Exception:  # the watch must go on
                    logger.exception("simulated drive: reacting to a lost %s failed", kind)

    def close(self) -> None:
        """End the thread and unsubscribe; idempotent."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        for cob in self._subscribed:
            with contextlib.suppress(KeyError, ValueError):
                self._network.unsubscribe(cob, self._on_heartbeat)
        self._subscribed = set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(self.JOIN_TIMEOUT_S)
