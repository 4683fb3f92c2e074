"""python-can's in-process ``virtual`` bus (tests and the simulated cell).

:class:`LeanVirtualBus` is python-can's :class:`~can.interfaces.virtual.VirtualBus` with
one change: :meth:`~LeanVirtualBus.send` builds each receiver's copy of the frame with the
:class:`can.Message` constructor instead of :func:`copy.deepcopy`. The frames a receiver
gets are the same (own copy, own ``data`` bytearray, the send time as timestamp, the
channel id, ``is_rx``); the deepcopy machinery (memo dict, ``__reduce_ex__`` of the
bytearray) was half of all CPU time the SYNC master and the simulated drives spent per
cycle at 500 Hz (profiled: 13 frames per cycle, each copied once). It shares python-can's
channel registry, so it talks to plain ``VirtualBus`` instances on the same channel.

Each :meth:`~LeanVirtualBus.send` hands the frame to every receiver under one lock of the
sending bus, so frames sent from two threads of one master (a setpoint from the loop, a SYNC
from python-can's periodic sender) reach every receiver, the sender's own echo included
(``receive_own_messages``), in one order, as on one wire. The backend echoes on request only
(:attr:`VirtualBackend.ECHO_BY_DEFAULT` false): the simulated cell's answers are filed by
host time unless the SYNC comes from the bus.

With ``preserve_timestamps=True`` a frame sent with a time stamp keeps it and a frame
without one (``timestamp == 0``, as canopen sends them) gets the send time; python-can's
bus would pass the 0 on. The simulated drives use this to stamp their answers with the
time they would have been on the wire (:class:`drivers.sim.cell.SimCell`).

:meth:`~LeanVirtualBus.send` relies on ``VirtualBus`` internals python-can offers no public
way to (``_check_if_open``, ``channel``, ``queue``, ``channel_id``, ``preserve_timestamps``,
``receive_own_messages``); ``tests/drivers/test_interfaces.py`` fails loudly when they move.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Any, ClassVar

import can
from can.exceptions import CanOperationError
from can.interfaces.virtual import VirtualBus

from drivers.bus.base import BusBackend

__all__ = ["LeanVirtualBus", "VirtualBackend"]


class LeanVirtualBus(VirtualBus):
    """A :class:`VirtualBus` whose :meth:`send` copies frames without ``deepcopy``."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self._wire = threading.Lock()  # one order for every receiver

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        with self._wire:
            self._fan_out(msg, timeout)

    def _fan_out(self, msg: can.Message, timeout: float | None) -> None:
        stamp = msg.timestamp if self.preserve_timestamps and msg.timestamp else time.time()
        data = bytes(msg.data)
        full = False
        for rx in list(self.channel):  # a snapshot: buses may join or leave meanwhile
            own = rx is self.queue
            if own and not self.receive_own_messages:
                continue
            frame = can.Message(
                timestamp=stamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                channel=self.channel_id,
                dlc=msg.dlc,
                data=bytearray(data),
                is_fd=msg.is_fd,
                is_rx=not own,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator,
            )
            try:
                rx.put(frame, block=True, timeout=timeout)
            except queue.Full:
                full = True
        if full:
            raise CanOperationError("Could not send message to one or more recipients")


class VirtualBackend(BusBackend):
    name = "virtual"
    OWN_ECHO: ClassVar[bool] = True  # python-can's receive_own_messages
    ECHO_BY_DEFAULT: ClassVar[bool] = False

    def _open(self) -> can.BusABC:
        # the bit rate means nothing on a virtual channel
        return LeanVirtualBus(channel=self.spec.channel, **self._kwargs())
