"""Which SYNC a TPDO answers: decided by the frame's bus time stamp, not its arrival."""

from __future__ import annotations

import numpy as np

from drivers.cell import DriveCell
from drivers.guard import SetpointGuard
from drivers.pdo import TpdoValues
from drivers.spec import BusSpec

from .conftest import GSK_EDS, joint

N = 2


def _open_cycle(cell: DriveCell, k: int, sync_wall: float) -> None:
    with cell._cycle:
        cell._got = [None] * N
        cell._n_got = 0
        cell._accepting = k
        cell._sync_wall = sync_wall


def _cell() -> DriveCell:
    guard = SetpointGuard(-np.ones(N), np.ones(N), np.ones(N), np.ones(N), 0.005)
    return DriveCell(BusSpec("virtual", "attribution"), [joint(1), joint(2)], GSK_EDS,
                     guard=guard)


def test_tpdo_sent_before_this_cycles_sync_is_not_its_answer() -> None:
    cell = _cell()
    stale, fresh = TpdoValues(100, 5, 0x1237), TpdoValues(200, 6, 0x1237)
    _open_cycle(cell, 7, sync_wall=1000.0)
    cell._on_tpdo(0, stale, 999.998)  # answered SYNC 6, arrived late
    assert cell._got[0] is None and cell._n_got == 0
    cell._on_tpdo(0, fresh, 1000.0004)
    cell._on_tpdo(1, fresh, 1000.0006)
    assert cell._got == [fresh, fresh] and cell._n_got == N


def test_closed_cycle_takes_nothing_and_foreign_clocks_fall_back_to_arrival() -> None:
    cell = _cell()
    values = TpdoValues(1, 2, 0x1237)
    cell._on_tpdo(0, values, 1000.0)  # no cycle open
    assert cell._n_got == 0
    # an adapter whose stamps count from its own start (not wall-clock time)
    _open_cycle(cell, 0, sync_wall=1.7e9)
    cell._on_tpdo(0, values, 12.5)
    assert cell._got[0] is values
