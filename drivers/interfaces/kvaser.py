"""Kvaser CANlib adapters (channel: the CANlib channel number, e.g. ``0``)."""

from __future__ import annotations

import can
from can.interfaces.kvaser import KvaserBus

from drivers.interfaces.base import BusBackend


class KvaserBackend(BusBackend):
    name = "kvaser"
    STAMPS = "adapter"
    OWN_ECHO = True

    def _open(self) -> can.BusABC:
        return KvaserBus(channel=int(self.spec.channel), **self._kwargs(bitrate=self.spec.bitrate))
