"""Bus health: error frames and bus state are their own errors; a silent start-up says
what the bus carried, at which bitrate, and what to check."""

from __future__ import annotations

import threading

import can
import numpy as np
import pytest

from drivers.bus.health import BusHealth, Heard, decode_error_frame, error_frame
from drivers.cell.drive_cell import DriveCell
from drivers.errors import BusError, BusErrorPassive, BusOff, BusSilent
from drivers.spec import BusSpec

from .conftest import GSK_EDS, joint
from .test_cell import RATE, N, guard, joints, wave

sim_cell = pytest.importorskip("drivers.sim.cell")
sim_faults = pytest.importorskip("drivers.sim.faults")


@pytest.fixture
def fast(monkeypatch):
    monkeypatch.setattr(DriveCell, "HEARTBEAT_TIMEOUT_S", 0.3)
    monkeypatch.setattr(DriveCell, "SDO_TIMEOUT_S", 0.2)
    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 0.3)


def test_error_frames_decoded():
    off = decode_error_frame(error_frame("bus_off"))
    assert off.bus_off and not off.passive and "bus-off" in off.text
    passive = decode_error_frame(error_frame("error_passive"))
    assert passive.passive and not passive.bus_off and "error-passive" in passive.text
    ack = decode_error_frame(can.Message(arbitration_id=0x20, is_error_frame=True, data=b""))
    assert not ack.bus_off and "no acknowledge" in ack.text


def test_listener_reports_each_once_and_counts_nodes():
    faults = []
    h = BusHealth(None, faults.append)
    h.on_message_received(can.Message(arbitration_id=0x703, data=b"\x7f", is_extended_id=False))
    h.on_message_received(can.Message(arbitration_id=0x185, data=b"\0" * 8, is_extended_id=False))
    h.on_message_received(error_frame("bus_off"))
    h.on_message_received(error_frame("bus_off"))
    assert len(faults) == 1 and isinstance(faults[0], BusOff)
    heard = h.heard()
    assert heard.nodes == (3, 5) and heard.frames == 2 and heard.error_frames == 2
    assert Heard((), 0, 0, ()).describe() == "nothing"


class _StateBus:
    def __init__(self, state):
        self.state = state


@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_failed_read_is_one_bus_error_and_ends_the_reader_quietly():
    faults = []
    health = BusHealth(None, faults.append, "the CAN bus (virtual 'x')")
    gone = can.CanOperationError("Cannot operate on a closed bus")
    health.on_error(gone)
    health.on_error(can.CanOperationError("again"))  # reported once
    assert len(faults) == 1 and type(faults[0]) is BusError
    assert "reading the CAN bus (virtual 'x') failed" in str(faults[0])
    assert faults[0].__cause__ is gone
    # python-can's notifier: a listener that takes the error ends the thread quietly
    bus = can.Bus(interface="virtual", channel="health-read-fails")
    seen = []
    reported = threading.Event()
    health = BusHealth(bus, lambda e: (seen.append(e), reported.set()))
    notifier = can.Notifier(bus, [health], timeout=0.01)
    bus.shutdown()
    assert reported.wait(5.0)
    notifier.stop()
    assert len(seen) == 1 and isinstance(seen[0].__cause__, can.CanError)


def test_poll_reads_the_bus_state():
    faults = []
    BusHealth(_StateBus(can.BusState.PASSIVE), faults.append).poll(0.0)  # type: ignore[arg-type]
    BusHealth(_StateBus(can.BusState.ERROR), faults.append).poll(0.0)  # type: ignore[arg-type]
    BusHealth(_StateBus(can.BusState.ACTIVE), faults.append).poll(0.0)  # type: ignore[arg-type]
    assert [type(f) for f in faults] == [BusErrorPassive, BusOff]


@pytest.mark.parametrize(("kind", "error"), [("bus_off", BusOff),
                                              ("error_passive", BusErrorPassive)])
def test_injected_error_frame_stops_the_cell_with_its_own_error(channel, fast, kind, error):
    bus = BusSpec("virtual", channel)
    plan = sim_faults.FaultPlan([sim_faults.Fault(kind, 1, 30)])
    with sim_cell.SimCell(bus, joints(), GSK_EDS, faults=plan) as sim, \
            DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
        cell.start(RATE)
        samples = []
        with pytest.raises(error):
            cell.run(wave, 200, samples.append, RATE)
        assert 10 < len(samples) < 200
        assert all(d.state.name in ("QUICK_STOP_ACTIVE", "SWITCH_ON_DISABLED")
                   for d in sim.drives)


def test_bus_state_passive_during_run_stops(channel, fast):
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, joints(), GSK_EDS), \
            DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
        cell.start(RATE)
        raw = cell.network.bus  # type: ignore[union-attr]
        state = {"now": can.BusState.ACTIVE}
        raw.__class__ = type("StateBus", (type(raw),),
                             {"state": property(lambda self: state["now"])})

        def on_sample(s):
            if s.cycle == 10:
                state["now"] = can.BusState.PASSIVE

        with pytest.raises(BusErrorPassive, match="adapter bus state PASSIVE"):
            cell.run(wave, 200, on_sample, RATE)


def test_nothing_on_the_bus_says_so(channel, fast):
    cell = DriveCell(BusSpec("virtual", channel, bitrate=500_000), joints(), GSK_EDS,
                     guard=guard())
    with cell, pytest.raises(BusSilent) as e:
        cell.connect()
    text = str(e.value)
    assert text.startswith("no drive answered on virtual channel")
    assert "500000 bit/s" in text and "carried nothing" in text and "termination" in text


def test_a_missing_node_is_named_with_what_was_heard(channel, fast):
    bus = BusSpec("virtual", channel)
    present = joints()[:5]
    wanted = [*present, joint(N + 1)]
    g = guard()
    g2 = type(g)(np.full(6, -3.0), np.full(6, 3.0), np.full(6, 2.0), np.full(6, 20.0), 1 / RATE)
    with sim_cell.SimCell(bus, present, GSK_EDS), \
            DriveCell(bus, wanted, GSK_EDS, guard=g2) as cell, pytest.raises(BusSilent) as e:
        cell.connect()
    text = str(e.value)
    assert text.startswith(f"drive {N + 1} did not answer")
    assert "nodes 1, 2, 3, 4, 5" in text and "daq bus scan" in text
    assert e.value.node_id == N + 1
