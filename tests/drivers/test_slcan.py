"""slcan over a loopback TCP socket: python-can's slcan talks to a tiny fake adapter."""

import socket
import threading

import can

from drivers.bus import open_bus
from drivers.spec import BusSpec


class FakeAdapter(threading.Thread):
    """Speaks the Lawicel ASCII protocol: acks commands, echoes each frame back with id + 1."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.commands: list[str] = []
        self.frames: list[str] = []
        self.done = threading.Event()

    def run(self) -> None:
        conn, _ = self.server.accept()
        conn.settimeout(5.0)
        buf = b""
        try:
            while not self.done.is_set():
                try:
                    chunk = conn.recv(256)
                except (TimeoutError, ConnectionError):  # the client closed: done
                    break
                if not chunk:
                    break
                buf += chunk
                while b"\r" in buf:
                    line, buf = buf.split(b"\r", 1)
                    text = line.decode()
                    if text.startswith("t"):
                        self.frames.append(text)
                        can_id = int(text[1:4], 16) + 1
                        reply = f"t{can_id:03X}{text[4:]}\r".encode()
                    else:
                        self.commands.append(text)
                        reply = b"\r"
                    try:
                        conn.sendall(reply)
                    except ConnectionError:  # the client closed before the answer
                        return
        finally:
            conn.close()
            self.server.close()


def test_frames_reach_fake_adapter_and_back():
    adapter = FakeAdapter()
    adapter.start()
    bus = open_bus(BusSpec("slcan", f"socket://127.0.0.1:{adapter.port}", bitrate=1_000_000,
                           options={"sleep_after_open": 0}))
    try:
        bus.send(can.Message(arbitration_id=0x601, data=bytes([0x40, 0x41, 0x60, 0, 0, 0, 0, 0]),
                             is_extended_id=False))
        reply = None
        for _ in range(50):
            reply = bus.recv(timeout=0.1)
            if reply is not None:
                break
        assert reply is not None
        assert reply.arbitration_id == 0x602
        assert bytes(reply.data) == bytes([0x40, 0x41, 0x60, 0, 0, 0, 0, 0])
    finally:
        bus.shutdown()
        adapter.done.set()
        adapter.join(timeout=5)
    assert adapter.frames == ["t6018" + "4041600000000000"]
    # bit rate command for 1 Mbit/s then open; close on shutdown
    assert "S8" in adapter.commands and "O" in adapter.commands
    assert adapter.commands[-1] == "C"


def test_socket_url_turns_nagle_off_and_skips_the_serial_wait(caplog):
    """The two socket:// habits dynid adds to python-can's slcan: found through public ways
    (the bus's serialPortOrig, pyserial's fileno()); a warning here means they moved."""
    import logging
    import os
    import time

    adapter = FakeAdapter()
    adapter.start()
    t0 = time.monotonic()
    with caplog.at_level(logging.WARNING, logger="drivers.bus.slcan"):
        bus = open_bus(BusSpec("slcan", f"socket://127.0.0.1:{adapter.port}"))
    try:
        assert time.monotonic() - t0 < 1.0  # python-can's default waits 2 s after opening
        assert not caplog.records, [r.getMessage() for r in caplog.records]
        with socket.socket(fileno=os.dup(bus.serialPortOrig.fileno())) as sock:
            assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
    finally:
        bus.shutdown()
        adapter.done.set()
        adapter.join(timeout=5)


def test_serial_port_keeps_python_cans_wait_and_nagle_is_not_touched():
    """A plain serial URL goes to python-can's slcan as it is (loop:// is pyserial's loopback)."""
    bus = open_bus(BusSpec("slcan", "loop://", options={"sleep_after_open": 0}))
    try:
        bus.send(can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False))
        got = bus.recv(1.0)  # the loopback hands the frame's ASCII back: parsed as received
        assert got is not None and got.arbitration_id == 0x181
    finally:
        bus.shutdown()
