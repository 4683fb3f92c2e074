"""The frames a SYNC master sends: the SYNC (with its counter) and each drive's RPDO.

:class:`MasterFrames` is shared by the SYNC loop (a setpoint per cycle) and the cell's stop
path (quick-stop RPDOs and the SYNCs that pace the ramps): one place keeps the SYNC counter's
value and each drive's target in raw counts, so the stop goes on from where the loop was.

Feed-forward (:mod:`daq.feedforward`): :attr:`MasterFrames.torque_offsets` and
:attr:`MasterFrames.velocity_offsets` are tables planned with the setpoints (row i goes with
setpoint i); :meth:`MasterFrames.select` takes a row, a look-up in the loop. A drive whose
RPDO1 maps 0x60B2 gets its torque offset (the quick-stop RPDOs keep the last one: the
holding torque at the last target); one whose RPDO2 maps 0x60B1 gets its velocity offset
(0 in a quick stop, whose ramp is the drive's own). A layout without them packs the frames
of before, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import can
import numpy as np

from drivers.cycle.producer import SYNC_COB_ID
from drivers.drive.states import Controlword
from drivers.errors import BusError

if TYPE_CHECKING:
    from drivers.bus.candump import LoggedNetwork
    from drivers.drive.cia402 import Cia402Drive

__all__ = ["MasterFrames"]


class MasterFrames:
    """SYNC and RPDO frames of one cell (see module docstring).

    :param sync_counter: 0: SYNC without data; 2..240: the CiA 301 counter's overflow value.
    """

    def __init__(self, sync_counter: int = 0) -> None:
        self.sync_counter = int(sync_counter)
        #: the counter byte of the last SYNC sent (0: none yet)
        self.sync_value = 0
        #: per drive, the target (raw counts) its next RPDO carries
        self.targets: list[int] = []
        #: feed-forward tables, ``(N, n)`` int: 0x60B2 per-mille of rated torque and 0x60B1
        #: increments per second, row i with setpoint i; None: 0
        self.torque_offsets: np.ndarray | None = None
        self.velocity_offsets: np.ndarray | None = None
        #: per drive, the torque / velocity offset its next RPDOs carry
        self.offsets: list[int] = []
        self.voffsets: list[int] = []
        #: called after each round of RPDOs (the master watch's setpoint clock), or None
        self.rpdos_sent: Callable[[], None] | None = None
        #: called before each SYNC this master sends (the cell's watch for another master:
        #: the SYNC's echo, where one comes, is ours), or None
        self.before_sync: Callable[[], None] | None = None
        #: called with the period when the bus's own producer starts sending the SYNC
        #: (``sync_producer = "bus"``: those SYNCs are ours too), or None
        self.bus_sync: Callable[[float], None] | None = None
        self.network: LoggedNetwork | None = None
        self.drives: Sequence[Cia402Drive] = ()

    def attach(self, network: LoggedNetwork, drives: Sequence[Cia402Drive]) -> None:
        """The bus and the drives the frames go to (after the cell connected)."""
        self.network, self.drives = network, drives

    def send(self, can_id: int, data: bytes) -> None:
        """:raises BusError: the bus refused the frame."""
        assert self.network is not None
        try:
            self.network.send_message(can_id, data)
        except (can.CanError, OSError) as exc:
            raise BusError(f"cannot send frame 0x{can_id:03X} on the CAN bus: {exc}") from exc

    def sync(self) -> None:
        """One SYNC, with the next counter value where the counter is on."""
        if self.before_sync is not None:
            self.before_sync()
        if self.sync_counter:
            self.sync_value = self.sync_value % self.sync_counter + 1
            self.send(SYNC_COB_ID, bytes([self.sync_value]))
        else:
            self.send(SYNC_COB_ID, b"")

    def select(self, k: int) -> None:
        """The feed-forward of setpoint ``k`` (row ``k`` of the tables, the last past them)."""
        for name, table in (("offsets", self.torque_offsets),
                            ("voffsets", self.velocity_offsets)):
            if table is not None:
                setattr(self, name, [int(v) for v in table[min(k, len(table) - 1)]])

    def rpdos(self, controlword: int) -> None:
        """Every drive's RPDO: its :attr:`targets` entry and ``controlword`` (and, where its
        layout maps them, the offsets; see the module docstring)."""
        n = len(self.drives)
        offsets = self.offsets if len(self.offsets) == n else [0] * n
        for d, target, offset in zip(self.drives, self.targets, offsets, strict=True):
            assert d.layout is not None
            self.send(d.layout.rpdo_cob_id, d.layout.encode_rpdo(target, controlword, offset))
        moving = controlword == Controlword.ENABLE_OPERATION
        voffsets = self.voffsets if len(self.voffsets) == n else [0] * n
        for d, v in zip(self.drives, voffsets, strict=True):
            assert d.layout is not None
            if d.layout.velocity_offset is not None:
                self.send(d.layout.rpdo2_cob_id, d.layout.encode_rpdo2(v if moving else 0))
        if self.rpdos_sent is not None:
            self.rpdos_sent()
