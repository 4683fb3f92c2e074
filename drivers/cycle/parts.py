"""What a :class:`~drivers.cycle.loop.SyncLoop` uses of its cell: :class:`CellParts`.

The cell makes these parts while it connects and starts (the bus, the drives, the watchdogs,
its stop path) and hands them to its loop once (:meth:`~drivers.cycle.loop.SyncLoop.bind`).
The supervision parts are typed by what the loop calls on them (:class:`MasterClock`,
:class:`Watchdog`), so this folder needs nothing of :mod:`drivers.cell`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from drivers.bus.candump import LoggedNetwork
    from drivers.bus.health import BusHealth
    from drivers.drive.cia402 import Cia402Drive

__all__ = ["CellParts", "MasterClock", "Watchdog"]


class MasterClock(Protocol):
    """The master's side of supervision as the loop sees it
    (:class:`drivers.cell.supervision.MasterWatch`)."""

    def tick(self, now: float | None = None) -> object:
        """A SYNC went out: the master heartbeat is due now or later."""

    def check(self, now: float | None = None) -> None:
        """:raises MasterStalled: the master fell silent past the drives' patience."""


class Watchdog(Protocol):
    """The drives' heartbeats as the loop sees them
    (:class:`drivers.cell.heartbeat.HeartbeatWatchdog`)."""

    def check(self) -> object:
        """Post a drive that fell silent to the cell's inbox (the loop raises it next)."""


@dataclass(frozen=True)
class CellParts:
    """What the loop uses of its cell once the cell is started (:meth:`SyncLoop.bind`).

    ``quick_stop(by_rpdo=..., fault=...)`` stops every drive and ``finish_ramps()`` paces
    their stop ramps until done: the cell's stop path, called by the loop at a run's end.
    """

    drives: Sequence[Cia402Drive]
    network: LoggedNetwork
    watchdog: Watchdog
    master: MasterClock
    health: BusHealth
    quick_stop: Callable[..., None]
    finish_ramps: Callable[[], None]
