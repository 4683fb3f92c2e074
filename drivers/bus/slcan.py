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
import os
import socket
from typing import Any

import can

from drivers.bus.base import BusBackend

log = logging.getLogger(__name__)


def _is_socket_url(channel: str) -> bool:
    return channel.lower().startswith("socket://")


def _tcp_nodelay(bus: can.BusABC) -> None:
    """Turn Nagle off on the TCP connection under pyserial's ``socket://`` handler.

    Through public ways only: the slcan bus's ``serialPortOrig`` and pyserial's
    ``fileno()``; the option is set on a duplicate of the descriptor (socket options
    belong to the connection, not to one descriptor of it), which is closed again.
    """
    port = getattr(bus, "serialPortOrig", None)
    try:
        fd = port.fileno() if port is not None else -1
        with socket.socket(fileno=os.dup(fd)) as sock:
            if sock.family in (socket.AF_INET, socket.AF_INET6):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return
    except (OSError, ValueError, AttributeError) as exc:
        log.warning("slcan over %s: cannot turn Nagle off (%s)", bus.channel_info, exc)
        return
    log.warning("slcan over %s: not a TCP connection; Nagle left on", bus.channel_info)


class SlcanBackend(BusBackend):
    name = "slcan"
    STAMPS = "arrival"
    OWN_ECHO = False

    def _open(self) -> can.BusABC:
        tcp = _is_socket_url(self.spec.channel)
        defaults: dict[str, Any] = {"bitrate": self.spec.bitrate}
        if tcp:
            defaults["sleep_after_open"] = 0.0
        # python-can refuses a bit rate slcan cannot run at (ValueError, raised as
        # CanInitializationError from it: BusBackend.open makes it a ConfigurationError)
        bus = can.Bus(interface="slcan", channel=self.spec.channel, **self._kwargs(**defaults))
        if tcp:
            _tcp_nodelay(bus)
        return bus
