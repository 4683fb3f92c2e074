"""A setpoint that cannot reach the drives in its cycle stops the run as such
(:class:`drivers.errors.SetpointLate`, stop reason ``setpoint_late``), every sample kept."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.cell.drive_cell import CycleSample, DriveCell
from drivers.cycle.loop import SyncLoop
from drivers.errors import SetpointLate
from drivers.spec import BusSpec

from . import stampbus
from .conftest import GSK_EDS
from .test_cell import RATE, guard, joints, wave

sim_cell = pytest.importorskip("drivers.sim.cell")


@pytest.mark.parametrize("check", [True, False])
def test_a_link_that_cannot_carry_the_cycle_stops_the_run(channel, monkeypatch,
                                                           check: bool) -> None:
    """The master's link (a serial line to its adapter) slows down to less than one
    cycle's bytes per period at cycle 20: the frames of a cycle are still queued on the
    host when the next SYNC is due, so its setpoint reaches the drives late; the run
    stops with SetpointLate at once, and every sample handed out is kept, in order."""
    stampbus.register(monkeypatch)
    monkeypatch.setattr(DriveCell, "HEARTBEAT_TIMEOUT_S", 0.5)
    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 1.0)
    monkeypatch.setattr(SyncLoop, "CHECK_LINK", check)
    with sim_cell.SimCell(BusSpec("virtual", channel), joints(), GSK_EDS), \
            DriveCell(BusSpec("test_slowlink", channel), joints(), GSK_EDS,
                      guard=guard()) as cell:
        cell.start(RATE)
        link = cell.network.bus
        samples: list[CycleSample] = []

        def on_sample(s: CycleSample) -> None:
            samples.append(s)
            if len(samples) == 20:
                link._rate = 40.0 * RATE  # bytes/s: a third of a cycle's frames per period

        if not check:  # the check off: the run goes on, the backlog grows without bound
            cell.run(wave, 60, on_sample, RATE)
            assert len(samples) == 60 and link.tx_backlog() > 1000
            return
        with pytest.raises(SetpointLate) as err:
            cell.run(wave, 200, on_sample, RATE)
    assert 20 <= err.value.cycle < 25 and err.value.backlog_bytes > 0
    assert "had not left the host" in str(err.value)
    cycles = [s.cycle for s in samples]
    assert cycles == list(range(len(cycles))) and len(cycles) >= err.value.cycle
    assert all(s.valid for s in samples[:20])
    np.testing.assert_allclose(samples[10].q_cmd, wave(10))
