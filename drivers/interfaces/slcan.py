"""Serial-line CAN (Lawicel SLCAN) adapters.

The channel is a serial port (``/dev/ttyACM0``, ``COM8``, optionally ``@baud``) or any
pyserial URL, e.g. ``socket://127.0.0.1:PORT`` for an adapter behind a TCP bridge:
python-can opens it with ``serial.serial_for_url``. Options are passed through
(``tty_baudrate``, ``sleep_after_open``, ``rtscts``, ...).
"""

from __future__ import annotations

import can
from can.interfaces.slcan import slcanBus

from drivers.errors import ConfigurationError
from drivers.interfaces.base import BusBackend


class SlcanBackend(BusBackend):
    name = "slcan"

    def _open(self) -> can.BusABC:
        rates = slcanBus._BITRATES
        if "timing" not in self.spec.options and self.spec.bitrate not in rates:
            raise ConfigurationError(
                f"slcan cannot run at {self.spec.bitrate} bit/s; choose one of "
                f"{', '.join(str(r) for r in sorted(rates))}"
            )
        return slcanBus(channel=self.spec.channel, **self._kwargs(bitrate=self.spec.bitrate))
