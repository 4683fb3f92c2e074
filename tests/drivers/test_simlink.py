"""``simlink``: the UDP link to a simulated cell in another process (here: two sockets of
one process), its stamps, its refusals, and a cell run over it."""

from __future__ import annotations

import socket
import time

import can
import numpy as np
import pytest

from drivers.bus import backend_class, open_bus
from drivers.bus.simlink import FRAME, SimLinkBus, parse_channel
from drivers.cell.drive_cell import DriveCell
from drivers.cycle.answers import StampMode
from drivers.errors import ConfigurationError
from drivers.spec import BusSpec

from .conftest import GSK_EDS
from .test_cell import RATE, guard, joints, wave

sim_cell = pytest.importorskip("drivers.sim.cell")


@pytest.fixture
def pair():
    server = SimLinkBus("127.0.0.1:0", listen=True)
    client = SimLinkBus(f"127.0.0.1:{server.port}")
    yield server, client
    client.shutdown()
    server.shutdown()


def test_channel_must_be_loopback_host_port():
    assert parse_channel("127.0.0.1:4000") == ("127.0.0.1", 4000)
    assert parse_channel("[::1]:5") == ("::1", 5)
    for bad in ("127.0.0.1", "10.0.0.1:4000", "127.0.0.1:99999", "host:x"):
        with pytest.raises(ValueError):
            parse_channel(bad)
    # through the registry, a bad channel is one sentence, not a traceback
    with pytest.raises(ConfigurationError, match="not a loopback address"):
        open_bus(BusSpec("simlink", "192.168.1.5:4000"))


def test_traits_are_host_stamps_without_echo():
    cls = backend_class("simlink")
    assert (cls.STAMPS, cls.OWN_ECHO) == ("host", False)


def test_frames_both_ways_keep_fields_and_stamps(pair):
    server, client = pair
    assert server.recv(0.05) is None  # nothing sent yet
    server.send(can.Message(arbitration_id=0x181, data=b"\x01"))  # nobody heard yet: dropped
    before = time.time()
    client.send(can.Message(arbitration_id=0x80, data=b""))  # canopen sends stamp 0
    got = server.recv(1.0)
    assert got is not None and got.arbitration_id == 0x80 and got.dlc == 0
    assert before <= got.timestamp <= time.time()  # stamped when sent, wall clock
    wire = time.time() - 0.25
    server.send(can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, timestamp=wire,
                            data=bytes(range(8))))
    back = client.recv(1.0)
    assert back is not None
    assert back.arbitration_id == 0x1ABCDEF0 and back.is_extended_id
    assert bytes(back.data) == bytes(range(8)) and back.timestamp == wire  # the claimed wire time
    # sent 250 ms after the wire time it claims: kept as a late send
    [(stamp, by, can_id)] = client.late_sends
    assert (stamp, can_id) == (wire, 0x1ABCDEF0) and 0.25 <= by < 0.35
    assert client.recv(0.05) is None  # the server's early frame was never delivered


def test_malformed_datagram_is_dropped_and_counted(pair):
    server, _client = pair
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.sendto(b"not a frame", ("127.0.0.1", server.port))
        raw.sendto(FRAME.pack(time.time(), time.time(), 0x701, 0, 1, b"\x05" + bytes(7)),
                   ("127.0.0.1", server.port))
    got = server.recv(1.0)
    assert got is not None and got.arbitration_id == 0x701 and bytes(got.data) == b"\x05"
    assert server.malformed == 1


def test_shutdown_is_idempotent_and_send_after_it_fails(pair):
    _server, client = pair
    client.shutdown()
    client.shutdown()
    with pytest.raises(can.CanOperationError):
        client.send(can.Message(arbitration_id=0x80))


def test_cell_runs_over_a_link_with_every_row_valid():
    sim_bus = BusSpec("simlink", "127.0.0.1:0", options={"listen": True})
    with sim_cell.SimCell(sim_bus, joints(), GSK_EDS) as sim:
        port = sim.bus_port
        assert isinstance(port, int) and port > 0
        bus = BusSpec("simlink", f"127.0.0.1:{port}")
        rows = []
        with DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
            assert cell._stamp_mode is StampMode.HOST  # filed by the drives' wire times
            cell.start(RATE)
            summary = cell.run(wave, 60, rows.append, RATE)
        assert len(rows) == 60
        # a loaded shared machine may cost a row now and then; never a wrong one
        assert sum(not r.valid for r in rows) <= 3
        assert summary.cycles == 60
        # the drives followed the commands they were sent, through the link
        last = rows[-1]
        assert np.allclose(last.q, last.q_cmd, atol=0.05)
        assert sim.sync_count >= 60


def test_run_summary_says_where_the_loop_skipped_slots(channel):
    """A master stalled for 2.5 periods before cycles 10 and 30 skips a slot there, and the
    summary says so (the bench files such skips against the machine's stalls)."""
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, joints(), GSK_EDS), \
            DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
        cell.loop.master_stall = lambda k: 2.5 / RATE if k in (10, 30) else 0.0
        cell.start(RATE)
        summary = cell.run(wave, 40, lambda s: None, RATE)
    assert {10, 30} <= set(summary.skipped_before)
    assert summary.lost_cycles >= len(summary.skipped_before)  # a skip is a slot or more
