"""The slcan bridge: python-can's own slcan client <-> a virtual bus (and a SimCell) over TCP."""

from __future__ import annotations

import socket
import time

import can
import canopen
import pytest

from drivers.sim.cell import SimCell
from drivers.sim.errors import SimError
from drivers.sim.slcan_bridge import SlcanBridge, format_frame, parse_frame
from drivers.spec import BusSpec
from tests.sim.conftest import joint
from tests.sim.helpers import EDS, channel_name


def _client(bridge: SlcanBridge) -> can.BusABC:
    return can.Bus(interface="slcan", channel=bridge.url, bitrate=1_000_000, sleep_after_open=0)


def test_frame_text_round_trip() -> None:
    for msg in (
        can.Message(arbitration_id=0x181, is_extended_id=False, data=b"\x01\x02\xff"),
        can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b""),
        can.Message(arbitration_id=0x701, is_extended_id=False, is_remote_frame=True, dlc=1),
    ):
        line = format_frame(msg)
        assert line is not None and line.endswith(b"\r")
        back = parse_frame(line[:-1].decode())
        assert back.equals(msg, timestamp_delta=None)
    for bad in ("t18", "t1812ab", "t18120102030", "tXYZ0", "t8001", "r1811ab", "q1230"):
        with pytest.raises(ValueError):
            parse_frame(bad)


def test_round_trip_with_python_can_slcan_client() -> None:
    ch = channel_name()
    with SlcanBridge(channel=ch) as bridge, can.Bus(interface="virtual", channel=ch) as peer:
        client = _client(bridge)
        try:
            client.send(
                can.Message(arbitration_id=0x601, is_extended_id=False, data=b"\x40\x00\x10")
            )
            got = peer.recv(2.0)
            assert (
                got is not None
                and got.arbitration_id == 0x601
                and bytes(got.data) == b"\x40\x00\x10"
            )
            peer.send(can.Message(arbitration_id=0x12345678, is_extended_id=True, data=b"\xaa" * 8))
            back = client.recv(2.0)
            assert back is not None and back.is_extended_id and back.arbitration_id == 0x12345678
            assert bytes(back.data) == b"\xaa" * 8
            # the bridge counts a frame once its send returned, which may be after the client
            # has read it: give its thread the chance to get there (a generous deadline)
            deadline = time.monotonic() + 5.0
            while bridge.frames_out < 1 and time.monotonic() < deadline:
                time.sleep(0.005)
            assert bridge.frames_in == 1 and bridge.frames_out == 1
        finally:
            client.shutdown()


def test_sdo_and_sync_to_a_sim_cell_through_the_bridge() -> None:
    ch = channel_name()
    with SimCell(BusSpec("virtual", ch), [joint(4)], EDS), SlcanBridge(channel=ch) as bridge:
        net = canopen.Network(_client(bridge))
        net.NOTIFIER_CYCLE = 0.05
        net.connect()
        try:
            node = net.add_node(4, str(EDS))
            assert node.sdo[0x1000].raw == 0x00020192
            node.nmt.state = "OPERATIONAL"
            node.tpdo.read()
            received = []
            node.tpdo[1].add_callback(lambda m: received.append(m[0].raw))
            net.sync.transmit()
            node.tpdo[1].wait_for_reception(2.0)
            assert received == [0]
        finally:
            net.disconnect()


def _ask(s: socket.socket, cmd: bytes) -> bytes:
    s.sendall(cmd)
    out = b""
    while not out.endswith((b"\r", b"\a")):
        out += s.recv(64)
    return out


def test_commands_answer_ok_or_bell_on_a_raw_socket() -> None:
    with SlcanBridge(channel=channel_name(), ack_frames=True) as bridge:
        s = socket.create_connection(("127.0.0.1", bridge.port), timeout=2.0)
        try:
            answers = {
                b"t1230\r": b"\a",  # channel closed
                b"S6\r": b"\r",
                b"S9\r": b"\a",
                b"V\r": b"V1013\r",
                b"N\r": b"NSIM1\r",
                b"O\r": b"\r",
            }
            for cmd, want in answers.items():
                assert _ask(s, cmd) == want, cmd
            for cmd, want in [
                (b"O\r", b"\a"),  # already open
                (b"S4\r", b"\a"),  # bit rate only while closed
                (b"F\r", b"F00\r"),
                (b"t12321122\r", b"z\r"),
                (b"T1234567811\r", b"\a"),  # 1 byte announced, 2 hex chars missing
                (b"?\r", b"\a"),
                (b"x" * 100 + b"\r", b"\a"),  # over-long line
                (b"C\r", b"\r"),
            ]:
                assert _ask(s, cmd) == want, cmd
        finally:
            s.close()
        bridge_ref = bridge
    assert bridge_ref.n_clients == 0


def test_only_loopback_and_bounded_clients() -> None:
    with pytest.raises(SimError, match="loopback"):
        SlcanBridge(host="0.0.0.0")
    with SlcanBridge(channel=channel_name(), max_clients=1) as bridge:
        a = socket.create_connection(("127.0.0.1", bridge.port), timeout=2.0)
        a.sendall(b"V\r")
        assert a.recv(16) == b"V1013\r"
        b = socket.create_connection(("127.0.0.1", bridge.port), timeout=2.0)
        assert b.recv(16) == b""  # refused: closed at once
        b.close()
        a.close()
    bridge.close()  # idempotent


def test_a_burst_of_frames_arrives_complete_and_in_order() -> None:
    ch = channel_name()
    with SlcanBridge(channel=ch) as bridge, can.Bus(interface="virtual", channel=ch) as peer:
        client = _client(bridge)
        try:
            assert client.get_version(2.0) == (10, 13)  # 'O' has been served before this
            n = 3 * SlcanBridge.MAX_BATCH + 5
            for k in range(n):
                peer.send(can.Message(arbitration_id=0x180 + k % 64, is_extended_id=False,
                                      data=k.to_bytes(2, "little")))  # fmt: skip
            got = []
            while len(got) < n:
                msg = client.recv(2.0)
                assert msg is not None, f"only {len(got)} of {n} frames arrived"
                got.append(int.from_bytes(msg.data, "little"))
            assert got == list(range(n))
        finally:
            client.shutdown()


def _raw_client(bridge: SlcanBridge) -> socket.socket:
    sock = socket.create_connection((bridge.host, bridge.port), timeout=5.0)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def _answers(sock: socket.socket, n: int) -> bytes:
    got = b""
    while got.count(b"\r") + got.count(b"\a") < n:
        got += sock.recv(256)
    return got


def test_a_client_that_does_not_read_still_gets_its_frames_on_the_bus() -> None:
    """The host-bound direction never holds up the bus-bound one: with the client's socket
    full of unread frames, its own frames still reach the bus (the excess is dropped and
    counted, as an adapter's receive overrun)."""
    ch = channel_name()
    with SlcanBridge(channel=ch) as bridge, can.Bus(interface="virtual", channel=ch) as peer:
        sock = _raw_client(bridge)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        try:
            sock.sendall(b"O\r")
            assert _answers(sock, 1) == b"\r"
            flood = can.Message(arbitration_id=0x181, is_extended_id=False, data=b"\x11" * 8)
            for _ in range(20_000):  # ~440 kB for a client that reads none of it
                peer.send(flood)
            deadline = 10.0
            while bridge.overruns == 0 and deadline > 0:
                got = peer.recv(0.05)
                assert got is None or got.arbitration_id == 0x181
                deadline -= 0.05
            assert bridge.overruns > 0
            for i in range(3):  # the client's frames, one by one, while its socket is full
                sock.sendall(b"t60134000%d0\r" % i)
                seen = None
                while seen is None:
                    got = peer.recv(2.0)
                    assert got is not None, f"the client's frame {i} never reached the bus"
                    if got.arbitration_id == 0x601:
                        seen = got
                assert bytes(seen.data) == bytes([0x40, 0x00, 0x10 * i])
        finally:
            sock.close()


def test_device_stamps_are_offered_only_when_switched_on() -> None:
    ch = channel_name()
    for offered in (True, False):
        with SlcanBridge(channel=ch, device_stamps=offered) as bridge, \
                can.Bus(interface="virtual", channel=ch, preserve_timestamps=True) as peer:
            sock = _raw_client(bridge)
            try:
                sock.sendall(b"Z1\r")
                assert _answers(sock, 1) == (b"\r" if offered else b"\a")
                sock.sendall(b"O\rZ0\r")  # open; Z only while closed
                assert _answers(sock, 2) == b"\r\a"
                at = bridge.clock_epoch + 59.9995 + 60.0  # wraps at 60000 ms
                peer.send(can.Message(timestamp=at, arbitration_id=0x181,
                                      is_extended_id=False, data=b"\x01\x02"))
                line = _answers(sock, 1)
                assert line == (b"t18120102EA5F\r" if offered else b"t18120102\r")
            finally:
                sock.close()


def test_fast_slcan_client_gets_the_bridges_stamps() -> None:
    from drivers.bus.slcan_reader import FastSlcanBus

    ch = channel_name()
    for offered in (True, False):
        with SlcanBridge(channel=ch, device_stamps=offered) as bridge, \
                can.Bus(interface="virtual", channel=ch, preserve_timestamps=True) as peer:
            client = FastSlcanBus(bridge.url, bitrate=1_000_000, sleep_after_open=0,
                                  device_stamps=True)
            try:
                assert client.device_stamps is offered
                assert client.get_version(2.0) == (10, 13)  # "O" is served by now
                at = bridge.clock_epoch + 42.0213
                peer.send(can.Message(timestamp=at, arbitration_id=0x182,
                                      is_extended_id=False, data=b"\x05"))
                got = client.recv(2.0)
                assert got is not None
                assert bytes(got.data) == b"\x05"
                if offered:
                    assert got.timestamp == pytest.approx(42.021)
                else:  # arrival: the host's clock
                    assert abs(got.timestamp - time.time()) < 5.0
            finally:
                client.shutdown()
