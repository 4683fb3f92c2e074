"""Serial-line CAN (Lawicel SLCAN) adapters.

The channel is a serial port (``/dev/ttyACM0``, ``COM8``, optionally ``@baud``) or any
pyserial URL, e.g. ``socket://127.0.0.1:PORT`` for an adapter behind a TCP bridge:
python-can opens it with ``serial.serial_for_url``. Options are passed through
(``tty_baudrate``, ``sleep_after_open``, ``rtscts``, ...).

For ``socket://`` channels two serial-port habits are turned off: python-can's 2 s wait
after opening (a TCP peer is ready once connected) and Nagle's algorithm, which would
hold the several small writes of one cycle (RPDOs, then SYNC) for the peer's delayed ACK
so that most TPDOs miss their deadline on loopback.
"""

from __future__ import annotations

import logging
import socket

import can
from can.interfaces.slcan import slcanBus

from drivers.errors import ConfigurationError
from drivers.interfaces.base import BusBackend

log = logging.getLogger(__name__)


def _is_socket_url(channel: str) -> bool:
    return channel.lower().startswith("socket://")


def _tcp_nodelay(bus: can.BusABC) -> None:
    """Turn Nagle off on the TCP socket under pyserial's ``socket://`` handler."""
    sock = getattr(getattr(bus, "serialPortOrig", None), "_socket", None)
    if isinstance(sock, socket.socket) and sock.family in (socket.AF_INET, socket.AF_INET6):
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError as exc:
            log.warning("cannot set TCP_NODELAY on the slcan socket: %s", exc)
    else:
        log.warning("slcan over %s: no TCP socket found to turn Nagle off", bus.channel_info)


class SlcanBackend(BusBackend):
    name = "slcan"
    STAMPS = "arrival"
    OWN_ECHO = False

    def _open(self) -> can.BusABC:
        rates = slcanBus._BITRATES
        if "timing" not in self.spec.options and self.spec.bitrate not in rates:
            raise ConfigurationError(
                f"slcan cannot run at {self.spec.bitrate} bit/s; choose one of "
                f"{', '.join(str(r) for r in sorted(rates))}"
            )
        tcp = _is_socket_url(self.spec.channel)
        defaults: dict[str, object] = {"bitrate": self.spec.bitrate}
        if tcp:
            defaults["sleep_after_open"] = 0.0
        bus = slcanBus(channel=self.spec.channel, **self._kwargs(**defaults))
        if tcp:
            _tcp_nodelay(bus)
        return bus
