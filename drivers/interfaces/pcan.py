"""PEAK-System PCAN adapters (channel e.g. ``PCAN_USBBUS1``)."""

from __future__ import annotations

import can
from can.interfaces.pcan import PcanBus

from drivers.interfaces.base import BusBackend


class PcanBackend(BusBackend):
    name = "pcan"
    STAMPS = "adapter"
    OWN_ECHO = True

    def _open(self) -> can.BusABC:
        return PcanBus(channel=self.spec.channel, **self._kwargs(bitrate=self.spec.bitrate))
