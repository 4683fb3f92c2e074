"""A loopback TCP server speaking the Lawicel slcan ASCII protocol, bridged to a CAN bus.

The master reaches a simulated cell in another process through it as
``BusSpec("slcan", "socket://127.0.0.1:PORT")`` (python-can's slcan backend opens the
URL with ``serial.serial_for_url``). Each TCP client gets its own instance of the
python-can bus ``interface``/``channel`` (normally ``virtual``, where a
:class:`drivers.sim.cell.SimCell` lives) once it sends ``O``; frames flow both ways
until ``C`` or the connection closes.

Commands: ``O`` open, ``L`` open listen-only, ``C`` close, ``S0``..``S8`` bit rate
(only while closed), ``sxxyy`` BTR, ``V`` version, ``N`` serial number, ``F`` status
flags, ``Z1`` / ``Z0`` device time stamps on / off (only while closed, and only when the
bridge offers them, ``device_stamps``; else refused), ``X``/``M``/``m``/``W``/``Q``/``U``
accepted and ignored, ``tIIILDD..`` / ``TIIIIIIIILDD..`` data frames, ``rIIIL`` /
``RIIIIIIIIL`` remote frames. Every command ends in ``\\r``; the answer is ``\\r`` (ok) or
``\\a`` (error); frames get no answer unless ``ack_frames`` is set (``z\\r`` / ``Z\\r``;
python-can's client ignores them). Bounded: at most ``max_clients`` connections, lines of
at most ``MAX_LINE`` characters.

With ``Z1`` each frame to the client carries four more hex digits: the frame's wire time
(the simulated drives' stamp) in milliseconds of the bridge's own clock, modulo 60000, as
a Lawicel adapter stamps what it takes off the bus.

Like an adapter, the bridge never lets the host-bound direction hold up the bus-bound
one: frames for a client that does not read go into a small socket buffer
(``ADAPTER_BUFFER_BYTES``) and, once it is full, are dropped and counted
(:attr:`SlcanBridge.overruns`, an adapter's receive overrun); the client's commands and
frames are read and put on the bus meanwhile. (Before, the bus reader blocked in its send
while holding the socket's lock, and the command reader waited for that lock to write the
empty answer of each frame: a recorder that read slowly held up its own RPDOs and SYNCs,
so the simulated drives ran further and further behind the master's setpoints.)
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import socket
import threading
import time
from typing import Any

import can

from drivers.sim.errors import SimError

__all__ = ["SlcanBridge", "format_frame", "parse_frame"]

logger = logging.getLogger(__name__)

OK, BELL = b"\r", b"\a"
STAMP_WRAP_MS = 60_000  #: Lawicel time stamps count milliseconds modulo this
BITRATES = {0: 10_000, 1: 20_000, 2: 50_000, 3: 100_000, 4: 125_000, 5: 250_000,
            6: 500_000, 7: 800_000, 8: 1_000_000}  # fmt: skip


def parse_frame(line: str) -> can.Message:
    """``tIIILDD..`` / ``TIIIIIIIILDD..`` / ``rIIIL`` / ``RIIIIIIIIL`` -> a message.

    Raises :class:`ValueError` for a malformed line.
    """
    kind = line[:1]
    if kind not in ("t", "T", "r", "R"):
        raise ValueError(f"not a frame: {line!r}")
    extended = kind in ("T", "R")
    n_id = 8 if extended else 3
    can_id = int(line[1 : 1 + n_id], 16)
    dlc = int(line[1 + n_id : 2 + n_id])
    if len(line) < 2 + n_id or can_id > (0x1FFFFFFF if extended else 0x7FF) or not 0 <= dlc <= 8:
        raise ValueError(f"bad id or length: {line!r}")
    remote = kind in ("r", "R")
    payload = line[2 + n_id :]
    if remote:
        if payload:
            raise ValueError(f"remote frame with data: {line!r}")
        data = b""
    else:
        if len(payload) != 2 * dlc:
            raise ValueError(f"length {dlc} but {len(payload) // 2} data bytes: {line!r}")
        data = bytes.fromhex(payload)
    return can.Message(
        arbitration_id=can_id,
        is_extended_id=extended,
        is_remote_frame=remote,
        dlc=dlc,
        data=data,
    )


def format_frame(msg: can.Message, stamp_ms: int | None = None) -> bytes | None:
    """A message as one slcan line with ``\\r`` (None for error and FD frames);
    ``stamp_ms``: the Lawicel time stamp (0..59999) appended after the data."""
    if msg.is_error_frame or msg.is_fd:
        return None
    tail = "\r" if stamp_ms is None else f"{stamp_ms % STAMP_WRAP_MS:04X}\r"
    if msg.is_remote_frame:
        head = f"R{msg.arbitration_id:08X}" if msg.is_extended_id else f"r{msg.arbitration_id:03X}"
        return f"{head}{msg.dlc:d}{tail}".encode()
    head = f"T{msg.arbitration_id:08X}" if msg.is_extended_id else f"t{msg.arbitration_id:03X}"
    return f"{head}{len(msg.data):d}{bytes(msg.data).hex().upper()}{tail}".encode()


def _quickack(sock: socket.socket) -> None:
    """ACK at once (Linux). The client (pyserial) leaves Nagle on, so without this each
    burst of small frames it writes waits for our delayed ACK: ~40 ms per SYNC cycle."""
    if _TCP_QUICKACK is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, _TCP_QUICKACK, 1)


_TCP_QUICKACK: int | None = getattr(socket, "TCP_QUICKACK", None)
_DONTWAIT: int = getattr(socket, "MSG_DONTWAIT", 0)  # without it (Windows): a blocking send


class _Client:
    """One TCP connection: a socket reader thread and, while open, a bus reader thread."""

    def __init__(self, bridge: SlcanBridge, sock: socket.socket, peer: Any) -> None:
        self.bridge = bridge
        self.sock = sock
        self.peer = peer
        self.bus: can.BusABC | None = None
        self.listen_only = False
        self.bitrate = 1_000_000
        self.stamps = False  #: Z1 given: frames to the client carry the bridge's stamp
        self._send_lock = threading.Lock()
        self._pending = b""  # the end of a line the socket took in part
        self._bus_thread: threading.Thread | None = None
        self._bus_stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, name=f"slcan-{peer}", daemon=True)

    def write(self, data: bytes) -> None:
        """An answer to a command: always sent (the client waits for it)."""
        with self._send_lock:
            self.sock.sendall(self._pending + data)
            self._pending = b""

    def write_frames(self, data: bytes, n: int) -> int:
        """``n`` frames (whole lines) for the client, as far as its socket buffer takes
        them now; the rest are dropped (an adapter's receive overrun, counted). A line the
        buffer took in part is finished first, before anything else is sent. Returns the
        frames sent."""
        with self._send_lock:
            if self._pending:
                self._pending = self._pending[self._send_now(self._pending):]
                if self._pending:
                    self.bridge.overruns += n
                    return 0
            sent = self._send_now(data)
            cut = sent if sent == 0 or data[sent - 1:sent] == b"\r" else data.index(b"\r", sent) + 1
            self._pending = data[sent:cut]
            dropped = data.count(b"\r", cut)
            self.bridge.overruns += dropped
            return n - dropped

    def _send_now(self, data: bytes) -> int:
        try:
            return self.sock.send(data, _DONTWAIT)
        except BlockingIOError:
            return 0

    def _serve(self) -> None:
        buf = b""
        try:
            while not self.bridge._stop.is_set():
                chunk = self.sock.recv(4096)
                if not chunk:
                    break
                _quickack(self.sock)
                buf += chunk.replace(b"\n", b"")
                *lines, buf = buf.split(b"\r")
                answers = b"".join(self._command(line) for line in lines)
                if len(buf) > self.bridge.MAX_LINE:
                    buf = b""
                    answers += BELL
                if answers:  # a frame has none: never wait on the socket for nothing
                    self.write(answers)
        except OSError as exc:
            logger.debug("slcan client %s gone: %s", self.peer, exc)
        finally:
            self.close()

    def _command(self, raw: bytes) -> bytes:
        if len(raw) > self.bridge.MAX_LINE:
            return BELL
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            return BELL
        if not line:
            return b""
        c = line[0]
        if c in "tTrR":
            return self._frame(line)
        if c in "OL":
            if self.bus is not None:
                return BELL
            self.listen_only = c == "L"
            return OK if self._open() else BELL
        if c == "C":
            if self.bus is None:
                return BELL
            self._close_bus()
            return OK
        if c == "S":
            if self.bus is not None or len(line) != 2 or not line[1].isdigit():
                return BELL
            rate = BITRATES.get(int(line[1]))
            if rate is None:
                return BELL
            self.bitrate = rate
            return OK
        if c == "s":
            return OK if self.bus is None and len(line) == 5 else BELL
        if c == "V":
            return b"V1013\r"
        if c == "N":
            return b"NSIM1\r"
        if c == "F":
            return b"F00\r"
        if c == "Z":
            if self.bus is not None or not self.bridge.device_stamps or line not in ("Z0", "Z1"):
                return BELL
            self.stamps = line == "Z1"
            return OK
        if c in "XMmWQUE":
            return OK
        return BELL

    def _frame(self, line: str) -> bytes:
        if self.bus is None or self.listen_only:
            return BELL
        try:
            msg = parse_frame(line)
        except ValueError:
            return BELL
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            logger.debug("slcan frame not sent: %s", exc)
            return BELL
        self.bridge.frames_in += 1
        if self.bridge.ack_frames:
            return b"Z\r" if msg.is_extended_id else b"z\r"
        return b""

    def _open(self) -> bool:
        b = self.bridge
        try:
            self.bus = can.Bus(interface=b.interface, channel=b.channel, **b.bus_options)
        except (can.CanError, OSError, ValueError) as exc:
            logger.warning("slcan bridge cannot open %s:%s: %s", b.interface, b.channel, exc)
            return False
        self._bus_stop.clear()
        self._bus_thread = threading.Thread(
            target=self._pump, args=(self.bus,), name=f"slcan-bus-{self.peer}", daemon=True
        )
        self._bus_thread.start()
        return True

    def _pump(self, bus: can.BusABC) -> None:
        """Bus -> client, until the channel is closed."""
        while not self._bus_stop.is_set():
            try:
                msg = bus.recv(self.bridge.POLL_S)
            except (can.CanError, OSError, ValueError):
                return
            lines: list[bytes] = []
            while msg is not None:
                stamp = (int((msg.timestamp - self.bridge.clock_epoch) * 1000.0)
                         if self.stamps else None)
                line = format_frame(msg, stamp)
                if line is not None:
                    lines.append(line)
                if len(lines) >= self.bridge.MAX_BATCH:
                    break
                try:  # drain what is already queued: one send for the whole burst
                    msg = bus.recv(0.0)
                except (can.CanError, OSError, ValueError):
                    msg = None
            if not lines:
                continue
            try:
                self.bridge.frames_out += self.write_frames(b"".join(lines), len(lines))
            except OSError:
                return

    def _close_bus(self) -> None:
        self._bus_stop.set()
        thread, self._bus_thread = self._bus_thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(self.bridge.JOIN_TIMEOUT_S)
        bus, self.bus = self.bus, None
        if bus is not None:
            bus.shutdown()

    def close(self) -> None:
        self._close_bus()
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            self.sock.close()
        self.bridge._forget(self)


class SlcanBridge:
    """TCP slcan server on a loopback address bridged to ``interface``/``channel``.

    Use as a context manager (or :meth:`start` / :meth:`close`); :attr:`port` is the
    bound port (``port=0`` picks a free one).
    """

    POLL_S: float = 0.1  #: how often blocking loops look at the stop flag
    JOIN_TIMEOUT_S: float = 2.0  #: how long :meth:`close` waits for each thread
    MAX_LINE: int = 64  #: longest accepted command line (characters)
    MAX_BATCH: int = 64  #: frames sent to a client in one write at most
    #: the client socket's send buffer (bytes; the kernel may double it): what an adapter
    #: holds for a host that does not read, before it drops frames
    ADAPTER_BUFFER_BYTES: int = 8192

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        channel: str = "dynid",
        *,
        interface: str = "virtual",
        max_clients: int = 4,
        ack_frames: bool = False,
        bus_options: dict[str, Any] | None = None,
        device_stamps: bool = True,
    ) -> None:
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback:
            raise SimError(f"the slcan bridge serves loopback addresses only, not {host!r}")
        self.host, self._port = host, port
        self.channel, self.interface = channel, interface
        self.max_clients = max_clients
        self.ack_frames = ack_frames
        self.bus_options = dict(bus_options or {})
        self.frames_in = 0  #: frames received from clients and put on the bus
        self.frames_out = 0  #: frames taken from the bus and sent to clients
        self.overruns = 0  #: frames dropped: a client's socket buffer was full
        #: the bridge offers Lawicel Z1 time stamps (else ``Z`` is refused)
        self.device_stamps = bool(device_stamps)
        #: host time at which the bridge's stamp clock reads 0 (an arbitrary epoch)
        self.clock_epoch = time.time() - 12.345
        self._stop = threading.Event()
        self._clients: set[_Client] = set()
        self._lock = threading.Lock()
        self._server: socket.socket | None = None
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return self._port

    @property
    def url(self) -> str:
        """What python-can's slcan backend takes as channel."""
        return f"socket://{self.host}:{self._port}"

    def start(self) -> SlcanBridge:
        """Bind, listen and serve in a background thread; returns self."""
        if self._server is not None:
            return self
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        srv = socket.socket(family, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            srv.bind((self.host, self._port))
        except OSError as exc:
            srv.close()
            raise SimError(
                f"slcan bridge cannot listen on {self.host}:{self._port}: {exc}"
            ) from exc
        srv.listen(self.max_clients)
        srv.settimeout(self.POLL_S)
        self._server = srv
        self._port = srv.getsockname()[1]
        self._thread = threading.Thread(target=self._accept, name="slcan-accept", daemon=True)
        self._thread.start()
        logger.info("slcan bridge on %s -> %s:%s", self.url, self.interface, self.channel)
        return self

    def wait(self, timeout: float | None = None) -> bool:
        """Block until :meth:`close` was called (True) or ``timeout`` passed (False)."""
        return self._stop.wait(timeout)

    def close(self) -> None:
        """Stop accepting, drop every client, close every bus; idempotent."""
        self._stop.set()
        srv, self._server = self._server, None
        if srv is not None:
            with contextlib.suppress(OSError):
                srv.close()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(self.JOIN_TIMEOUT_S)
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            c.close()
            if c.thread is not threading.current_thread():
                c.thread.join(self.JOIN_TIMEOUT_S)

    def __enter__(self) -> SlcanBridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def n_clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def _accept(self) -> None:
        srv = self._server
        while not self._stop.is_set() and srv is not None:
            try:
                sock, peer = srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                full = len(self._clients) >= self.max_clients
            if full:
                logger.warning(
                    "slcan bridge: refusing %s, %d clients already", peer, self.max_clients
                )
                sock.close()
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.ADAPTER_BUFFER_BYTES)
            _quickack(sock)
            sock.settimeout(None)
            client = _Client(self, sock, peer)
            with self._lock:
                self._clients.add(client)
            client.thread.start()

    def _forget(self, client: _Client) -> None:
        with self._lock:
            self._clients.discard(client)
