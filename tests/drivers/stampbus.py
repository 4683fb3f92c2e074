"""Test bus backends whose time stamps are not the simulator's ideal wire times.

* ``test_arrival`` (:class:`ArrivalBackend`): like a serial-line adapter, every frame
  reaches the master some time after it was on the wire (seeded: uniform in
  ``delay_min_s .. delay_max_s``; with probability ``hiccup_p`` per frame uniform in
  ``hiccup_min_s .. hiccup_max_s``, a host that did not read the port for a while; in
  order, never overtaking the frame before) and is stamped with the host's clock when it
  arrives; no echo of the master's own frames.
* ``test_skew`` (:class:`SkewBackend`): like PCAN / Kvaser, stamps come from the
  adapter's own clock, ``t_open + offset_s + (1 + drift_ppm * 1e-6) * (wire time -
  t_open)`` with ``t_open`` the host's clock when the bus opened (an epoch at boot:
  ``offset_s`` about ``-t_open``; set at open and since slipped: a small ``offset_s``),
  and the master's own frames come back as echoes
  (``receive_own_messages``) stamped by the same clock.

Both sit on python-can's virtual channel, so the simulated drives (on a plain
``virtual`` bus of the same channel) talk to them. :func:`register` adds them to
:data:`drivers.bus.BACKENDS` (tests monkeypatch that dict).
"""

from __future__ import annotations

import random
import threading
import time
from typing import Any, ClassVar

import can

from drivers.bus.base import BusBackend
from drivers.bus.virtual import LeanVirtualBus

BACKENDS = {
    "test_arrival": ("tests.drivers.stampbus", "ArrivalBackend"),
    "test_skew": ("tests.drivers.stampbus", "SkewBackend"),
}


def register(monkeypatch: Any) -> None:
    """Add :data:`BACKENDS` to :data:`drivers.bus.BACKENDS` for one test."""
    from drivers import bus as interfaces
    monkeypatch.setattr(interfaces, "BACKENDS", {**interfaces.BACKENDS, **BACKENDS})


class ArrivalBus(LeanVirtualBus):
    """Frames delivered late and stamped on arrival (see module docstring)."""

    def __init__(self, *args: Any, delay_min_s: float = 0.0, delay_max_s: float = 0.0,
                 hiccup_p: float = 0.0, hiccup_min_s: float = 0.0, hiccup_max_s: float = 0.0,
                 seed: int = 0, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self._rng = random.Random(seed)
        self._lo, self._hi = float(delay_min_s), float(delay_max_s)
        self._p, self._hlo, self._hhi = float(hiccup_p), float(hiccup_min_s), float(hiccup_max_s)
        self._pace = threading.Event()  # never set: only waits out the delay
        self._due = 0.0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg, filtered = super()._recv_internal(timeout)
        if msg is None:
            return msg, filtered
        rng = self._rng
        delay = (rng.uniform(self._hlo, self._hhi) if rng.random() < self._p
                 else rng.uniform(self._lo, self._hi))
        due = max(self._due, msg.timestamp + delay)
        self._due = due
        wait = due - time.time()
        if wait > 0:
            self._pace.wait(wait)
        msg.timestamp = time.time()
        return msg, filtered


class SkewBus(LeanVirtualBus):
    """Stamps from an adapter clock with offset and drift (see module docstring)."""

    def __init__(self, *args: Any, offset_s: float = -1.7e9, drift_ppm: float = 0.0,
                 **kw: Any) -> None:
        super().__init__(*args, **kw)
        self._open = time.time()
        self._offset, self._scale = float(offset_s), 1.0 + float(drift_ppm) * 1e-6

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg, filtered = super()._recv_internal(timeout)
        if msg is not None:
            msg.timestamp = (self._open + self._offset
                             + self._scale * (msg.timestamp - self._open))
        return msg, filtered


class ArrivalBackend(BusBackend):
    name = "test_arrival"
    STAMPS: ClassVar[str] = "arrival"

    def _open(self) -> can.BusABC:
        return ArrivalBus(channel=self.spec.channel, **self._kwargs())


class SkewBackend(BusBackend):
    name = "test_skew"
    STAMPS: ClassVar[str] = "adapter"
    OWN_ECHO: ClassVar[bool] = True

    def _open(self) -> can.BusABC:
        return SkewBus(channel=self.spec.channel, **self._kwargs())
