"""The frames a SYNC master sends: the SYNC (with its counter) and each drive's RPDO.

:class:`MasterFrames` is shared by the SYNC loop (a setpoint per cycle) and the cell's stop
path (quick-stop RPDOs and the SYNCs that pace the ramps): one place keeps the SYNC counter's
value and each drive's target in raw counts, so the stop goes on from where the loop was.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import can

from drivers.cycle.producer import SYNC_COB_ID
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
        #: called after each round of RPDOs (the master watch's setpoint clock), or None
        self.rpdos_sent: Callable[[], None] | None = None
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
        if self.sync_counter:
            self.sync_value = self.sync_value % self.sync_counter + 1
            self.send(SYNC_COB_ID, bytes([self.sync_value]))
        else:
            self.send(SYNC_COB_ID, b"")

    def rpdos(self, controlword: int) -> None:
        """Every drive's RPDO: its :attr:`targets` entry and ``controlword``."""
        for d, target in zip(self.drives, self.targets, strict=True):
            assert d.layout is not None
            self.send(d.layout.rpdo_cob_id, d.layout.encode_rpdo(target, controlword))
        if self.rpdos_sent is not None:
            self.rpdos_sent()
