"""CiA 305 layer setting services (LSS), slave side, for a simulated drive whose EDS says
``LSS_Supported=1``.

Requests arrive on 0x7E5, answers leave on 0x7E4 (8 bytes each). Implemented: switch state
global (0x04) and selective (0x40..0x43, answered 0x44 when all four identity parts match),
and in the configuration state: inquire identity parts (0x5A..0x5D) and node id (0x5E),
configure node id (0x11: 1..127 or 255 = unconfigured), configure bit timing (0x13, table
0), activate bit timing (0x15, no answer) and store configuration (0x17). A configured
node id or bit timing is *pending* until stored and takes effect at the next power-on, as
on a hardware drive; the simulator itself keeps running with the one it was built with.
"""

from __future__ import annotations

import contextlib
import logging
import struct
import threading
from collections.abc import Callable

import canopen

__all__ = ["BIT_TIMINGS", "LssSlave"]

logger = logging.getLogger(__name__)

REQUEST, RESPONSE = 0x7E5, 0x7E4
#: CiA 305 bit timing table 0: index -> bit/s
BIT_TIMINGS = {0: 1_000_000, 1: 800_000, 2: 500_000, 3: 250_000, 4: 125_000, 6: 50_000,
               7: 20_000, 8: 10_000}


class LssSlave:
    """The LSS slave of one simulated drive (see module docstring).

    :param identity: returns the drive's 0x1018 sub 1..4 (vendor, product, revision, serial).
    """

    def __init__(self, network: canopen.Network, node_id: int, bitrate: int,
                 identity: Callable[[], tuple[int, int, int, int]]) -> None:
        self._network = network
        self._identity = identity
        self._lock = threading.Lock()
        self.node_id = node_id  #: the node id in use
        self.configuration = False  #: LSS configuration state
        self.pending_node_id = node_id
        self.stored_node_id = node_id  #: what the drive will use from its next power-on
        self.pending_bitrate = bitrate
        self.stored_bitrate = bitrate
        self._matched: set[int] = set()
        network.subscribe(REQUEST, self._on_request)

    def close(self) -> None:
        with contextlib.suppress(KeyError, ValueError):
            self._network.unsubscribe(REQUEST, self._on_request)

    def _answer(self, data: bytes) -> None:
        self._network.send_message(RESPONSE, data.ljust(8, b"\0"))

    def _on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 1:
            return
        msg = bytes(data).ljust(8, b"\0")
        cs = msg[0]
        with self._lock:
            answer = self._handle(cs, msg)
        if answer is not None:
            self._answer(answer)

    def _handle(self, cs: int, msg: bytes) -> bytes | None:
        if cs == 0x04:  # switch state global
            self.configuration = msg[1] == 1
            self._matched.clear()
            return None
        if 0x40 <= cs <= 0x43:  # switch state selective, one identity part each
            part = cs - 0x40
            if struct.unpack_from("<I", msg, 1)[0] == self._identity()[part] and (
                    part == 0 or part - 1 in self._matched):
                self._matched.add(part)
            else:
                self._matched.clear()
            if part == 3 and len(self._matched) == 4:
                self._matched.clear()
                self.configuration = True
                return bytes([0x44])
            return None
        if not self.configuration:
            return None
        if 0x5A <= cs <= 0x5D:
            return bytes([cs]) + struct.pack("<I", self._identity()[cs - 0x5A])
        if cs == 0x5E:
            return bytes([cs, self.node_id & 0xFF])
        if cs == 0x11:
            nid = msg[1]
            if 1 <= nid <= 127 or nid == 255:
                self.pending_node_id = nid
                return bytes([cs, 0])
            return bytes([cs, 1])  # node id out of range
        if cs == 0x13:
            table, index = msg[1], msg[2]
            if table == 0 and index in BIT_TIMINGS:
                self.pending_bitrate = BIT_TIMINGS[index]
                return bytes([cs, 0])
            return bytes([cs, 1])  # bit timing not supported
        if cs == 0x15:
            return None  # activate bit timing: takes effect at the next power-on here
        if cs == 0x17:
            self.stored_node_id, self.stored_bitrate = self.pending_node_id, self.pending_bitrate
            logger.info("LSS: node %d stores node id %d, %d bit/s", self.node_id,
                        self.stored_node_id, self.stored_bitrate)
            return bytes([cs, 0])
        return None
