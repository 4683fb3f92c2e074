"""python-can's in-process ``virtual`` bus (tests and the simulated cell)."""

from __future__ import annotations

import can
from can.interfaces.virtual import VirtualBus

from drivers.interfaces.base import BusBackend


class VirtualBackend(BusBackend):
    name = "virtual"

    def _open(self) -> can.BusABC:
        # the bit rate means nothing on a virtual channel
        return VirtualBus(channel=self.spec.channel, **self._kwargs())
