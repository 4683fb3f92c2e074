"""``simlink``: the CAN link to a simulated cell in another process of this machine.

``daq sim serve --link`` runs a :class:`drivers.sim.cell.SimCell` whose bus is the
*listening* end of a simlink; a recorder configured with ``interface = "simlink"``,
``channel = "127.0.0.1:PORT"`` is the other end. Each CAN frame is one UDP datagram on
loopback (:data:`FRAME`: the wire time, the identifier, flags, DLC and eight data bytes).

Why not the ``virtual`` bus: python-can's virtual channels live in one process, so the
simulated drives there share the master's CPU and interpreter lock, and a cycle lost to
the simulator is counted against the recorder. Over a simlink the drives run in their own
process, as hardware drives run on their own processors, and what the recorder process
loses is its own (``bench/daq_bench.py``'s ``link`` rows).

Time stamps: a frame carries the time at which its sender put it on the wire, in the
host's wall clock (``time.time()``, the same clock in every process of the host): a frame
sent with a non-zero ``timestamp`` keeps it (the simulated drives stamp their answers with
the time a hardware drive's would be on the wire), one sent with 0 (as canopen sends
them) gets the send time. So its stamps are ``"host"`` stamps, as the in-process virtual
bus's (:class:`drivers.cycle.answers.StampMode.HOST`). No echo of the sender's own frames.

Each frame also carries when its sender really sent it. A simulated drive whose process
was late sends an answer after the wire time it claims; the receiving end keeps the frames
sent more than :attr:`SimLinkBus.LATE_SEND_S` after their stamp (:attr:`SimLinkBus.late_sends`),
so that a cycle the *simulator* lost is not counted against the recorder
(``bench/daq_bench.py``).

It is a link of two ends, not a bus: no arbitration; the listening end answers the last
peer it heard from and drops what it sends before any peer was heard (frames on a bus
nobody listens to). Loopback addresses only. Frames of a wrong size are dropped and
counted (:attr:`SimLinkBus.malformed`).
"""

from __future__ import annotations

import collections
import ipaddress
import logging
import select
import socket
import struct
import time
from typing import Any

import can

from drivers.bus.base import BusBackend

__all__ = ["FRAME", "SimLinkBackend", "SimLinkBus", "parse_channel"]

log = logging.getLogger(__name__)

#: one frame: wire time and send time (s, wall clock), identifier, flags (1 extended,
#: 2 remote, 4 error frame), DLC, eight data bytes (zero padded)
FRAME = struct.Struct("<ddIBB8s")
_EXT, _RTR, _ERR = 1, 2, 4


def parse_channel(channel: str) -> tuple[str, int]:
    """``"host:port"`` -> ``(host, port)``; the host must be a loopback address.

    :raises ValueError: not ``host:port``, a port out of range, or not loopback.
    """
    host, sep, port_s = channel.strip().rpartition(":")
    if not sep or not host or not port_s.isdigit():
        raise ValueError(f"channel {channel!r} is not HOST:PORT")
    host = host.strip("[]")
    port = int(port_s)
    if not 0 <= port <= 65535:
        raise ValueError(f"port {port} is not a UDP port number")
    try:
        loop = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loop = host == "localhost"
    if not loop:
        raise ValueError(f"host {host!r} is not a loopback address "
                         "(a simlink stays on this machine)")
    return host, port


class SimLinkBus(can.BusABC):
    """One end of a simlink (see the module docstring).

    :param channel: ``"127.0.0.1:PORT"``: the listening end's address (for the listening end
        itself, PORT 0 picks a free port: :attr:`port`).
    :param listen: this is the listening end (the simulated cell).
    """

    #: receive buffer asked of the OS (bytes): some hundred ms of frames at 1 kHz
    RCVBUF_BYTES: int = 1 << 20
    #: a received frame sent this long (s) after its stamp goes to :attr:`late_sends`
    LATE_SEND_S: float = 0.5e-3
    #: at most this many :attr:`late_sends` are kept (the newest)
    MAX_LATE_SENDS: int = 100_000

    def __init__(self, channel: str = "127.0.0.1:0", listen: bool = False,
                 **kwargs: Any) -> None:
        host, port = parse_channel(channel)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.RCVBUF_BYTES)
            if listen:
                self._sock.bind((host, port))
                self._peer: Any = None
            else:
                self._sock.bind((host, 0))
                self._peer = (host, port)
        except OSError:
            self._sock.close()
            raise
        self.listen = listen
        self.port: int = int(self._sock.getsockname()[1])
        self.malformed = 0  #: datagrams dropped for their size
        #: ``(stamp, send time - stamp, CAN id)`` of received frames sent late (s)
        self.late_sends: collections.deque[tuple[float, float, int]] = collections.deque(
            maxlen=self.MAX_LATE_SENDS)
        self._closed = False
        role = "listening on" if listen else "to"
        self.channel_info = f"simlink {role} {host}:{port or self.port}"
        kwargs.pop("bitrate", None)  # a link has no bit rate
        super().__init__(channel=channel, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._closed:
            raise can.CanOperationError("the simlink is closed")
        if self._peer is None:
            return  # nobody has spoken to the listening end yet: nobody to hear it
        flags = ((_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
                 | (_ERR if msg.is_error_frame else 0))
        now = time.time()
        stamp = msg.timestamp or now
        frame = FRAME.pack(stamp, now, msg.arbitration_id, flags, msg.dlc, bytes(msg.data))
        try:
            self._sock.sendto(frame, self._peer)
        except OSError as exc:
            raise can.CanOperationError(f"simlink send failed: {exc}") from exc

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._closed:
            raise can.CanOperationError("the simlink is closed")
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return None, False
            data, addr = self._sock.recvfrom(64)
        except (OSError, ValueError) as exc:
            if self._closed:
                return None, False
            raise can.CanOperationError(f"simlink receive failed: {exc}") from exc
        if len(data) != FRAME.size:
            self.malformed += 1
            return None, False
        if self.listen:
            self._peer = addr
        stamp, sent, can_id, flags, dlc, payload = FRAME.unpack(data)
        if sent - stamp > self.LATE_SEND_S:
            self.late_sends.append((stamp, sent - stamp, can_id))
        msg = can.Message(
            timestamp=stamp,
            arbitration_id=can_id,
            is_extended_id=bool(flags & _EXT),
            is_remote_frame=bool(flags & _RTR),
            is_error_frame=bool(flags & _ERR),
            dlc=dlc,
            data=b"" if flags & _RTR else payload[: min(dlc, 8)],
            channel=self.channel_info,
            is_rx=True,
        )
        return msg, False

    def shutdown(self) -> None:
        if self._closed:
            return
        self._closed = True
        super().shutdown()
        self._sock.close()


class SimLinkBackend(BusBackend):
    name = "simlink"
    STAMPS = "host"
    OWN_ECHO = False

    def _open(self) -> can.BusABC:
        return SimLinkBus(channel=self.spec.channel, **self._kwargs())
