"""Linux SocketCAN (``can0``, ``vcan0``); the bit rate is set with ``ip link``, not here."""

from __future__ import annotations

import can
from can.interfaces.socketcan import SocketcanBus

from drivers.interfaces.base import BusBackend


class SocketcanBackend(BusBackend):
    name = "socketcan"
    STAMPS = "host"
    OWN_ECHO = True

    def _open(self) -> can.BusABC:
        return SocketcanBus(channel=self.spec.channel, **self._kwargs())
