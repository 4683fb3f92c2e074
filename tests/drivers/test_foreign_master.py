"""One master per bus (issue 19): another master heard before our first frame refuses the
cell, nothing sent; a SYNC we did not send during the run stops it; our own echoes and the
bus-produced SYNC are no foreign master."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import can
import canopen
import pytest

from drivers.bus.identity import channel_identities
from drivers.cell.drive_cell import CycleSample, DriveCell
from drivers.cell.foreign_master import BusWatch
from drivers.errors import ForeignMaster
from drivers.spec import BusSpec

from .conftest import GSK_EDS
from .test_cell import RATE, Sniffer, assert_all_quick_stopped, guard, joints, wave

sim_cell = pytest.importorskip("drivers.sim.cell")


@pytest.fixture
def quick(monkeypatch):
    monkeypatch.setattr(canopen.Network, "NOTIFIER_CYCLE", 0.05)
    monkeypatch.setattr(DriveCell, "HEARTBEAT_TIMEOUT_S", 0.3)
    monkeypatch.setattr(DriveCell, "SDO_TIMEOUT_S", 0.5)
    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 1.0)
    # a short window (tests): the foreign master below sends every 10 ms
    monkeypatch.setattr(DriveCell, "LISTEN_MIN_S", 0.1)


@contextlib.contextmanager
def foreign_master(channel: str, *, sync: bool = True, rpdo: bool = True,
                   heartbeat: bool = False) -> Iterator[canopen.Network]:
    """A bare canopen master on ``channel`` that holds no lock of ours: SYNC every 10 ms,
    RPDO1 to drive 1, or only a heartbeat on node 127."""
    net = canopen.Network()
    net.connect(interface="virtual", channel=channel)
    tasks = []
    try:
        if sync:
            net.sync.start(0.01)
        if rpdo:
            tasks.append(net.send_periodic(0x201, b"\x00\x00\x00\x00\x0f\x00", 0.01))
        if heartbeat:
            tasks.append(net.send_periodic(0x77F, b"\x05", 0.02))
        yield net
    finally:
        for t in tasks:
            t.stop()
        if sync:
            net.sync.stop()
        net.disconnect()


@pytest.mark.parametrize(("kind", "words"), [
    ({"sync": True, "rpdo": True}, "SYNC frame"),
    ({"sync": False, "rpdo": True}, "RPDOs to our drive 1 (0x201)"),
    ({"sync": False, "rpdo": False, "heartbeat": True}, "master heartbeat on node 127"),
])
def test_another_master_is_heard_and_nothing_is_sent(channel, quick, kind, words) -> None:
    sniffer = Sniffer(channel)
    cell = DriveCell(BusSpec("virtual", channel), joints(), GSK_EDS, guard=guard())
    try:
        with foreign_master(channel, **kind), pytest.raises(ForeignMaster) as e:
            cell.connect()
        sniffer.settle()
        theirs = {0x080, 0x201, 0x77F}
        ours = {cob for cob, _ in sniffer.frames} - theirs
        assert not ours, [hex(c) for c in ours]  # no NMT, SDO, SYNC, heartbeat of ours
        text = str(e.value)
        assert "another master is active" in text and words in text, text
        assert "nothing was sent" in text and "\n" not in text
        assert cell.network is None
    finally:
        cell.shutdown()
        sniffer.close()


def test_drives_left_operational_without_sync_are_taken_back(channel, quick) -> None:
    """A master that died left its drives OPERATIONAL but sends no SYNC: no refusal, the NMT
    reset takes them back and the run goes."""
    bus = BusSpec("virtual", channel)
    sim = sim_cell.SimCell(bus, joints(), GSK_EDS)
    try:
        with foreign_master(channel, sync=False, rpdo=False) as net:
            net.nmt.send_command(0x01)  # start every node: OPERATIONAL, then it dies
        with DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
            cell.start(RATE)
            samples: list[CycleSample] = []
            cell.run(wave, 10, samples.append, RATE)
            assert len(samples) == 10
    finally:
        sim.shutdown()


def test_a_sync_we_did_not_send_stops_the_run(channel, quick) -> None:
    bus = BusSpec("virtual", channel)
    sim = sim_cell.SimCell(bus, joints(), GSK_EDS)
    sniffer = Sniffer(channel)
    intruder = can.Bus(interface="virtual", channel=channel)
    try:
        with DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
            cell.start(RATE)
            samples: list[CycleSample] = []

            def on_sample(s: CycleSample) -> None:
                samples.append(s)
                if len(samples) == 5:
                    intruder.send(can.Message(arbitration_id=0x80, data=b"",
                                              is_extended_id=False))

            with pytest.raises(ForeignMaster) as e:
                cell.run(wave, 200, on_sample, RATE)
            assert "did not send" in str(e.value)
            assert 5 <= len(samples) < 200
            assert_all_quick_stopped(sniffer)
    finally:
        intruder.shutdown()
        sniffer.close()
        sim.shutdown()


@pytest.mark.parametrize("producer", ["loop", "bus"])
def test_a_sync_we_did_not_send_stops_a_run_whose_bus_echoes(channel, quick, producer) -> None:
    """With echoes on (the SYNC's own stamp; the SYNC from the bus's sender): our SYNCs come
    back marked as ours, one from elsewhere does not, and stops the run."""
    bus = BusSpec("virtual", channel, options={"receive_own_messages": True})
    sim = sim_cell.SimCell(BusSpec("virtual", channel), joints(), GSK_EDS)
    intruder = can.Bus(interface="virtual", channel=channel)
    try:
        with DriveCell(bus, joints(), GSK_EDS, guard=guard(), sync_producer=producer) as cell:
            cell.start(RATE)
            samples: list[CycleSample] = []

            def on_sample(s: CycleSample) -> None:
                samples.append(s)
                if len(samples) == 8:
                    intruder.send(can.Message(arbitration_id=0x80, data=b"",
                                              is_extended_id=False))

            with pytest.raises(ForeignMaster):
                cell.run(wave, 200, on_sample, RATE)
            assert 8 <= len(samples) < 200  # our own echoes before it were no fault
    finally:
        intruder.shutdown()
        sim.shutdown()


# ------------------------------------------------------------------ which SYNC is ours


def _sync(is_rx: bool = True) -> can.Message:
    return can.Message(arbitration_id=0x80, data=b"", is_extended_id=False, is_rx=is_rx)


def _watch() -> tuple[BusWatch, list[ForeignMaster]]:
    faults: list[ForeignMaster] = []
    return BusWatch(range(1, 7), 127, "the test bus", faults.append), faults


def test_due_echoes_of_an_adapter_that_does_not_mark_them_are_ours() -> None:
    watch, faults = _watch()
    watch.arm(echo_expected=True)
    watch.sent_sync()
    watch.on_message_received(_sync())  # an adapter echoing without marking: one per send
    assert faults == []
    watch.on_message_received(_sync())  # nothing of ours is due: someone else's
    assert len(faults) == 1 and watch.foreign_syncs == 1
    watch.on_message_received(_sync())
    assert len(faults) == 1 and watch.foreign_syncs == 2  # reported once, counted on


def test_once_the_bus_marked_an_echo_an_unmarked_sync_is_foreign() -> None:
    watch, faults = _watch()
    watch.arm(echo_expected=True)
    watch.bus_producer(0.001)  # a budget that would hide it
    watch.sent_sync()
    watch.on_message_received(_sync(is_rx=False))
    watch.on_message_received(_sync())
    assert len(faults) == 1


def test_without_echoes_every_received_sync_is_foreign() -> None:
    watch, faults = _watch()
    watch.arm(echo_expected=False)
    watch.sent_sync()  # the bus hands nothing back: sending leaves nothing due
    watch.on_message_received(_sync())
    assert len(faults) == 1


def test_the_bus_producer_s_syncs_are_ours_within_its_period() -> None:
    watch, faults = _watch()
    watch.arm(echo_expected=True)
    watch.bus_producer(3600.0)  # one SYNC an hour: the budget is 1 + slack
    for _ in range(1 + BusWatch.BUS_SYNC_SLACK):
        watch.on_message_received(_sync())
    assert faults == []
    watch.on_message_received(_sync())
    assert len(faults) == 1


def test_an_unarmed_watch_never_faults_and_ignores_other_nodes() -> None:
    watch, faults = _watch()
    watch.on_message_received(can.Message(arbitration_id=0x708, data=b"\x05",
                                          is_extended_id=False))  # not our drive
    watch.on_message_received(can.Message(arbitration_id=0x181, data=b"\x00" * 8,
                                          is_extended_id=False))
    watch.listen(0.0)  # heard nothing of a master
    watch.on_message_received(_sync())
    with pytest.raises(ForeignMaster, match="1 SYNC frame"):
        watch.listen(0.0)
    assert faults == []


# ------------------------------------------------------------------ the channel's identity


def test_two_spellings_of_one_tcp_channel_share_an_identity() -> None:
    a = set(channel_identities("slcan", "socket://127.0.0.1:5555"))
    b = set(channel_identities("slcan", "socket://localhost:5555"))
    assert a & b == {"tcp:127.0.0.1:5555"}
    assert not a & set(channel_identities("slcan", "socket://127.0.0.1:5556"))
    udp = set(channel_identities("simlink", "localhost:7", udp_host_port=True))
    assert "udp:127.0.0.1:7" in udp


def test_a_device_link_is_its_real_path(tmp_path: Path) -> None:
    dev = tmp_path / "ttyACM0"
    dev.write_bytes(b"")
    link = tmp_path / "by-id-usb-adapter"
    link.symlink_to(dev)
    assert channel_identities("slcan", str(link)) == channel_identities("slcan", f"{dev}@115200")
    assert channel_identities("slcan", str(dev)) == (f"dev:{os.path.realpath(dev)}",)
    assert channel_identities("socketcan", "can0") == ("socketcan:can0",)


def test_the_bus_lock_holds_every_spelling(tmp_path: Path, monkeypatch) -> None:
    from daq.lock import CellLocked, hold_bus

    monkeypatch.setenv("DYNID_LOCK_DIR", str(tmp_path))
    with hold_bus(BusSpec("slcan", "socket://127.0.0.1:6000")):
        with pytest.raises(CellLocked, match="in use by another recorder"), \
                hold_bus(BusSpec("slcan", "socket://localhost:6000")):
            pass
        with hold_bus(BusSpec("slcan", "socket://127.0.0.1:6001")):
            pass
    with hold_bus(BusSpec("slcan", "socket://localhost:6000")):  # released: taken again
        pass
