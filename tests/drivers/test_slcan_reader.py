"""The slcan reader that keeps up (drivers.bus.slcan_reader): the same frames as
python-can's own reader, the version gate, the adapter's Z1 time stamps."""

from __future__ import annotations

import contextlib
import itertools
import os
import select
from collections.abc import Iterator

import can
import pytest
from can.interfaces.slcan import slcanBus

from drivers.bus import slcan_reader
from drivers.bus.slcan_reader import (
    FastSlcanBus,
    LineSplitter,
    frame_stamp_ms,
    reader_needed,
)

#: a recorded adapter byte stream: data, extended, remote, FD frames, the answers to
#: commands, an error answer (BEL) in the middle of the traffic, a frame ack, stamped ones
STREAM = (b"\r\r\rt1818000000000000E803\rt28140000A00F\r"
          b"\a"
          b"T123456783AABBCC\rr1230\rR1FFFFFFF2\r"
          b"z\rt0800\r"
          b"d3219112233445566778899AABBCC\r"
          b"t7FF80102030405060708\r\a\a"
          b"t18180000000000001234EA5F\rt2814FFFFFFFF0000\r")
N_FRAMES = 10


def chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    edges = [0, *cuts, len(data)]
    return [data[a:b] for a, b in itertools.pairwise(edges)]


def every_way(data: bytes) -> list[list[bytes]]:
    """The stream whole, byte by byte, and cut inside frames, terminators and BELs."""
    return [[data], [data[i:i + 1] for i in range(len(data))],
            chunks(data, [5, 17, 18, 40, 41, 63, 90]), chunks(data, [3, 4, 33, 34, 35, 100])]


@contextlib.contextmanager
def pty_bus(cls: type[slcanBus], **kw: object) -> Iterator[tuple[slcanBus, int]]:
    """A bus of ``cls`` on a pseudo-terminal (a real serial port to pyserial); yields it and
    the adapter's end of the terminal."""
    adapter, port = os.openpty()
    bus = cls(os.ttyname(port), bitrate=1_000_000, sleep_after_open=0, **kw)
    try:
        while select.select([adapter], [], [], 0.05)[0]:  # the bus's S8 / O commands
            os.read(adapter, 4096)
        yield bus, adapter
    finally:
        bus.shutdown()
        os.close(adapter)
        os.close(port)


def key(m: can.Message) -> tuple[object, ...]:
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_fd, m.dlc,
            bytes(m.data))


def read_all(bus: slcanBus, adapter: int, pieces: list[bytes]) -> list[tuple[object, ...]]:
    got = []
    for piece in pieces:
        os.write(adapter, piece)
        while (m := bus.recv(0.002)) is not None:
            got.append(key(m))
    while (m := bus.recv(0.1)) is not None:
        got.append(key(m))
    return got


@pytest.mark.parametrize("way", range(4))
def test_fast_reader_returns_python_cans_frames_for_a_recorded_stream(way: int) -> None:
    pieces = every_way(STREAM)[way]
    with pty_bus(slcanBus) as (stock, adapter):
        expected = read_all(stock, adapter, pieces)
    with pty_bus(FastSlcanBus, fast_reader=True) as (fast, adapter):
        got = read_all(fast, adapter, pieces)
        assert fast.bad_lines == 0
    assert len(expected) == N_FRAMES
    assert got == expected


def test_frames_of_one_read_carry_its_arrival_time_and_garbage_is_dropped() -> None:
    with pty_bus(FastSlcanBus, fast_reader=True) as (bus, adapter):
        os.write(adapter, b"t1810\rtZZZ8\rt1820\r")
        first = bus.recv(1.0)
        bad = bus.recv(0.2)  # the garbled line is no frame: the next one comes instead
        assert first is not None and bad is not None
        assert (first.arbitration_id, bad.arbitration_id) == (0x181, 0x182)
        assert first.timestamp == bad.timestamp  # one read, one arrival
        assert bus.bad_lines == 1


def test_line_splitter_keeps_the_unfinished_line_and_drops_runaways() -> None:
    s = LineSplitter()
    assert s.feed(b"t18") == []
    assert s.feed(b"10\r\at") == [b"t1810\r", b"\a"]
    assert s.feed(b"2820000\r") == [b"t2820000\r"]
    assert s.feed(b"x" * (LineSplitter.MAX_LINE + 1)) == [] and s.overlong == 1
    assert s.feed(b"\r") == [b"\r"]


def test_stamps_are_read_from_the_four_digits_after_the_data() -> None:
    assert frame_stamp_ms("t18180000000000001234EA5F\r") == 0xEA5F
    assert frame_stamp_ms("t1818000000000000E803\r") is None  # no stamp: 16 data digits
    assert frame_stamp_ms("t28140000A00F\r") is None
    assert frame_stamp_ms("t2814FFFFFFFF0010\r") == 0x10
    assert frame_stamp_ms("r123000C8\r") == 0xC8
    assert frame_stamp_ms("T1234567820102EA5F\r") == 0xEA5F
    assert frame_stamp_ms("\a") is None and frame_stamp_ms("z\r") is None


def test_device_time_unwraps_at_60000_ms_and_across_a_long_silence() -> None:
    bus = FastSlcanBus.__new__(FastSlcanBus)  # only the stamp arithmetic
    bus._last_ms, bus._last_host, bus._wraps, bus.unstamped = None, 0.0, 0, 0
    t = [bus._device_time(ms, host) for ms, host in
         [(59_990, 100.0), (59_999, 100.009), (5, 100.015), (4, 100.016), (59_998, 100.016),
          (30, 100.040)]]
    assert t == pytest.approx([59.99, 59.999, 60.005, 60.004, 59.998, 60.03])
    # 150 s of silence: two whole wraps the millisecond counter cannot show
    assert bus._device_time(30, 250.040) == pytest.approx(180.03)
    assert bus._device_time(None, 250.05) != bus._device_time(None, 250.05)  # NaN
    assert bus.unstamped == 2


def test_the_version_gate_matches_what_python_cans_reader_does() -> None:
    """Fails loudly once python-can reads slcan in chunks (issue 2027 fixed in a release):
    then remove the workaround (``fast_reader`` and the gate), keeping the stamps.

    Measured, not assumed: python-can's own slcan bus on pyserial's ``loop://`` (whose
    ``in_waiting`` counts the bytes, as a serial port's does) reads a 7-frame burst; a
    reader that reads byte-wise makes at least one ``read`` call per byte.
    """
    bus = slcanBus("loop://", sleep_after_open=0)
    try:
        while bus.recv(0.01) is not None:
            pass
        port = bus.serialPortOrig
        calls = [0]
        read = port.read

        def counting(size: int = 1) -> bytes:
            calls[0] += 1
            return read(size)

        port.read = counting
        burst = b"".join(b"t18%d8%s\r" % (i, b"00" * 8) for i in range(1, 8))
        port.write(burst)
        got = [bus.recv(0.5) for _ in range(7)]
        assert all(m is not None for m in got)
        bytewise = calls[0] >= len(burst)
    finally:
        bus.shutdown()
    assert bytewise == reader_needed(), (
        f"python-can {can.__version__} made {calls[0]} read calls for {len(burst)} bytes: "
        + ("its slcan reader reads in chunks now (python-can issue 2027 fixed); remove "
           "drivers.bus.slcan_reader's fast reader and BYTEWISE_UP_TO (check "
           "socket:// too: pyserial's in_waiting there is 0 or 1)" if not bytewise else
           "it still reads byte-wise; move slcan_reader.BYTEWISE_UP_TO up to it"))


def test_gate_by_version_number() -> None:
    assert reader_needed((4, 6, 1)) and reader_needed((4, 3))
    assert not reader_needed((4, 7, 0)) and not reader_needed((5,))
    assert slcan_reader.python_can_version()[:2] == tuple(
        int(x) for x in can.__version__.split(".")[:2])
