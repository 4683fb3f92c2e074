"""A serial-line (Lawicel slcan) reader that keeps up: python-can's slcan bus reading every
available byte at once, and the adapter's own time stamps where it offers them.

Why: python-can up to 4.6.1 reads the port one byte per ``read(1)`` call (python-can issue
2027; fixed upstream by pull request 2028, in no release yet). Through pyserial that is a
system call or two per byte (``socket://``: a ``select`` and a ``recv`` each), about 25
per frame; at 200 Hz with six drives the recorder's receive thread then used a whole core
and fell behind for good. :class:`FastSlcanBus` is python-can's
:class:`~can.interfaces.slcan.slcanBus` with only its ``_read`` replaced: it takes what
the port holds in one non-blocking read (``timeout = 0``), waits on the port's file
descriptor when there is nothing (``select``; a port without one, Windows, waits in a
one-byte read), and splits the bytes into lines at the terminator ``\\r`` and at BEL
(``\\a``, an adapter's error answer), exactly as python-can's reader ends a line; the
frames are then parsed by python-can's own ``_recv_internal``. Every frame of one read is
stamped with the time that read returned (its arrival), not the time it was parsed.

:func:`reader_needed` is the version gate (:data:`BYTEWISE_UP_TO`):
``drivers.bus.slcan`` opens :class:`FastSlcanBus` with the fast reader only for
affected python-can versions. ``tests/drivers/test_slcan_reader.py`` measures the stock
reader's calls per byte and fails loudly once the installed python-can reads in chunks,
so the workaround is removed then. Beware when removing it: the upstream fix reads
``in_waiting or 1`` bytes, and pyserial's ``socket://`` handler answers ``in_waiting``
with 0 or 1 (a ``select``), so over ``socket://`` the fixed reader still reads byte-wise.

Device time stamps (Lawicel ``Z1``): the adapter appends four hex digits to every frame,
its own clock in milliseconds, wrapping at 60000. With ``device_stamps=True`` the bus asks
for them while the channel is closed and reads the answer (``\\r`` accepted, BEL refused;
synchronised on a ``V`` version query), so :attr:`FastSlcanBus.device_stamps` says whether
the adapter gives them. Each frame's stamp is then unwrapped (against the previous one;
across a silence longer than half the wrap by the host's clock) and becomes the message's
``timestamp`` in seconds of the adapter's clock; a frame that lacks one gets NaN and is
counted (:attr:`FastSlcanBus.unstamped`). :mod:`drivers.cycle.answers` files such frames by
stamp (``StampMode.DEVICE``).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import select
import struct
import time
from collections import deque
from typing import Any

import can
from can.interfaces.slcan import slcanBus
from can.util import CAN_FD_DLC

__all__ = [
    "BYTEWISE_UP_TO",
    "STAMP_WRAP_MS",
    "FastSlcanBus",
    "LineSplitter",
    "frame_stamp_ms",
    "python_can_version",
    "reader_needed",
]

log = logging.getLogger(__name__)

#: the newest python-can release whose slcan reader reads one byte per call (issue 2027)
BYTEWISE_UP_TO = (4, 6, 1)
#: Lawicel time stamps count milliseconds modulo this
STAMP_WRAP_MS = 60_000

_TERMINATORS = re.compile(rb"[\r\a]")
#: characters of the identifier, by frame letter (python-can's parser's kinds)
_ID_CHARS = {"t": 3, "r": 3, "d": 3, "b": 3, "T": 8, "x": 8, "R": 8, "D": 8, "B": 8}


def python_can_version() -> tuple[int, ...]:
    """The installed python-can's release as numbers (``"4.6.1"`` -> ``(4, 6, 1)``;
    a development suffix is dropped)."""
    parts: list[int] = []
    for piece in can.__version__.split("."):
        digits = re.match(r"\d+", piece)
        if digits is None:
            break
        parts.append(int(digits.group()))
        if digits.group() != piece:
            break
    return tuple(parts)


def reader_needed(version: tuple[int, ...] | None = None) -> bool:
    """python-can ``version`` (default: the installed one) reads slcan byte-wise."""
    return (python_can_version() if version is None else version) <= BYTEWISE_UP_TO


class LineSplitter:
    """Bytes in, complete slcan lines out (each with its terminator, ``\\r`` or BEL).

    :meth:`feed` keeps an unfinished line for the next chunk; a line longer than
    :attr:`MAX_LINE` without a terminator is dropped (counted in :attr:`overlong`), as a
    byte stream that lost its terminators would otherwise grow without bound.
    """

    MAX_LINE: int = 256  #: characters; the longest slcan line (CAN FD, stamped) is 147

    def __init__(self) -> None:
        self._rest = b""
        self.overlong = 0  #: unterminated runs dropped

    def feed(self, chunk: bytes) -> list[bytes]:
        """The lines ``chunk`` completes, in order."""
        data = self._rest + chunk if self._rest else chunk
        if b"\a" not in data:  # the usual case: one fast split
            *lines, rest = data.split(b"\r")
            out = [line + b"\r" for line in lines]
        else:
            out, start = [], 0
            for m in _TERMINATORS.finditer(data):
                out.append(data[start:m.end()])
                start = m.end()
            rest = data[start:]
        if len(rest) > self.MAX_LINE:
            rest = b""
            self.overlong += 1
        self._rest = rest
        return out

    def clear(self) -> None:
        self._rest = b""


def frame_stamp_ms(line: str) -> int | None:
    """The Lawicel time stamp (ms) a frame line carries after its data, or None.

    ``line``: one frame as python-can's reader returns it (terminator included). A frame
    is stamped when exactly four hex digits follow its data (remote frames: its length).
    """
    body = line.rstrip("\r\a")
    n_id = _ID_CHARS.get(body[:1])
    if n_id is None or len(body) < 2 + n_id:
        return None
    kind = body[0]
    try:
        code = int(body[1 + n_id], 16)
    except ValueError:
        return None
    if kind in "rR":
        n_data = 0
    elif kind in "dDbB":
        n_data = CAN_FD_DLC[code] if code < len(CAN_FD_DLC) else 0
    else:
        n_data = min(code, 8)
    end = 2 + n_id + 2 * n_data
    if len(body) != end + 4:
        return None
    try:
        return int(body[end:], 16)
    except ValueError:
        return None


#: Linux ioctl: bytes of a TCP socket's send queue not yet sent
SIOCOUTQNSD = 0x894B


def _tx_query_of(port: Any) -> tuple[str, int]:
    """How :meth:`FastSlcanBus.tx_backlog` asks ``port``: ``("ioctl", SIOCOUTQNSD)`` on a
    TCP socket (Linux), ``("port", 0)`` where pyserial has ``out_waiting`` (serial ports),
    ``("none", 0)`` otherwise."""
    import socket
    import sys

    try:
        fd = port.fileno()
        with socket.socket(fileno=os.dup(fd)) as sock:
            tcp = sock.type == socket.SOCK_STREAM and sock.family in (socket.AF_INET,
                                                                       socket.AF_INET6)
    except (AttributeError, OSError, ValueError, NotImplementedError):
        tcp = False
    if tcp:
        return ("ioctl", SIOCOUTQNSD) if sys.platform.startswith("linux") else ("none", 0)
    try:
        port.out_waiting  # noqa: B018  (a property: does this port have one?)
    except Exception:  # AttributeError, NotImplementedError, pyserial's SerialException
        return ("none", 0)
    return ("port", 0)


class FastSlcanBus(slcanBus):
    """python-can's slcan bus with a reader that keeps up (see the module docstring).

    :param fast_reader: read every available byte at once (default: where
        :func:`reader_needed`); False keeps python-can's own ``_read``.
    :param device_stamps: ask the adapter for its ``Z1`` millisecond stamps and stamp
        frames with them (:attr:`device_stamps` says whether it gave them).

    Other arguments are python-can's :class:`~can.interfaces.slcan.slcanBus`'s.
    """

    CHUNK: int = 4096  #: the most bytes one read takes
    #: how long opening waits for the adapter's answers to ``Z1`` and ``V`` (s)
    STAMP_QUERY_TIMEOUT_S: float = 0.5

    def __init__(self, channel: Any, *args: Any, fast_reader: bool | None = None,
                 device_stamps: bool = False, **kwargs: Any) -> None:
        self._fast = reader_needed() if fast_reader is None else bool(fast_reader)
        self._lines: deque[tuple[str, float]] = deque()
        self._splitter = LineSplitter()
        self._arrival = 0.0  #: when the line just returned by ``_read`` arrived
        self._line = ""  #: the line just returned by ``_read``
        self.device_stamps = False  #: frames carry the adapter's Z1 stamps
        self.unstamped = 0  #: frames without a stamp while stamps were on
        self.bad_lines = 0  #: lines python-can's parser could not read (dropped)
        self.bytes_written = 0  #: bytes handed to the port so far (commands and frames)
        self.frames_read = 0  #: frames received
        self._tx_query: tuple[str, int] | None = None  # how tx_backlog asks (first call)
        self._last_ms: int | None = None
        self._last_host = 0.0
        self._wraps = 0
        self._waitable = False
        self._where = str(channel)
        super().__init__(channel, *args, **kwargs)
        if self._fast:
            port = self.serialPortOrig
            port.timeout = 0  # every read takes what is there and returns
            try:
                port.fileno()
                self._waitable = True
            except (AttributeError, OSError, ValueError, NotImplementedError) as exc:
                log.debug("slcan port without a file descriptor (%s): waits in reads", exc)
        if device_stamps:
            self.device_stamps = self._ask_for_stamps()

    # ------------------------------------------------------------------ writing
    def _write(self, string: str) -> None:
        super()._write(string)
        self.bytes_written += len(string) + len(self.LINE_TERMINATOR)

    def tx_backlog(self) -> int | None:
        """Bytes written that have not left the host for the adapter yet; None where the
        port cannot say. A serial port: its output queue (``out_waiting``, ``TIOCOUTQ``).
        A TCP connection (``socket://``): the bytes not yet sent (Linux ``SIOCOUTQNSD``;
        not ``SIOCOUTQ``, which also counts bytes sent and not yet acknowledged, and a
        peer may delay its acknowledgements by tens of milliseconds)."""
        port = self.serialPortOrig
        if self._tx_query is None:
            self._tx_query = _tx_query_of(port)
        kind, request = self._tx_query
        if kind == "none":
            return None
        if kind == "port":
            try:
                return int(port.out_waiting)
            except Exception as exc:  # pyserial's SerialException is no OSError
                log.debug("slcan port out_waiting failed: %s", exc)
                self._tx_query = ("none", 0)
                return None
        try:
            import fcntl

            raw = fcntl.ioctl(port.fileno(), request, b"\0\0\0\0")
        except (ImportError, AttributeError, OSError, ValueError) as exc:
            log.debug("slcan port output queue not readable: %s", exc)
            self._tx_query = ("none", 0)
            return None
        return int(struct.unpack("i", raw)[0])

    # ------------------------------------------------------------------ reading
    def _read(self, timeout: float | None) -> str | None:
        if not self._fast:
            line = super()._read(timeout)
            self._arrival = time.time()
            self._line = line or ""
            return line
        if not self._lines:
            self._fill(timeout)
        if not self._lines:
            return None
        self._line, self._arrival = self._lines.popleft()
        return self._line

    def _fill(self, timeout: float | None) -> None:
        """Read until at least one line is complete or ``timeout`` (s; None: forever)."""
        port = self.serialPortOrig
        deadline = None if timeout is None else time.perf_counter() + max(0.0, timeout)
        with can.exceptions.error_check("Could not read from serial device"):
            while True:
                chunk = port.read(self.CHUNK)
                if chunk:
                    self._take(chunk)
                    if self._lines:
                        return
                    continue  # a line's start only: wait for its end
                left = None if deadline is None else deadline - time.perf_counter()
                if left is not None and left <= 0.0:
                    return
                if self._waitable:
                    select.select([port.fileno()], [], [], left)
                else:  # no descriptor to wait on: a one-byte read waits for us
                    port.timeout = left
                    try:
                        chunk = port.read(1)
                    finally:
                        port.timeout = 0
                    if chunk:
                        self._take(chunk)

    def _take(self, chunk: bytes) -> None:
        now = time.time()
        for line in self._splitter.feed(chunk):
            self._lines.append((line.decode("ascii", "replace"), now))

    def flush(self) -> None:
        self._lines.clear()
        self._splitter.clear()
        super().flush()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._fast and self._queue.qsize():  # lines get_version() put aside: read them
            kept = []  # through _read, so that each frame's line (its stamp) is known
            while self._queue.qsize():
                kept.append((self._queue.get_nowait(), time.time()))
            self._lines.extendleft(reversed(kept))
        try:
            msg, filtered = super()._recv_internal(timeout)
        except (ValueError, IndexError) as exc:  # a garbled line: not a frame
            self.bad_lines += 1
            log.debug("slcan line %r dropped: %s", self._line, exc)
            return None, False
        if msg is None:
            return msg, filtered
        self.frames_read += 1
        if self.device_stamps:
            msg.timestamp = self._device_time(frame_stamp_ms(self._line), self._arrival)
        else:
            msg.timestamp = self._arrival
        return msg, filtered

    def _device_time(self, ms: int | None, host: float) -> float:
        """A frame's stamp unwrapped, in seconds of the adapter's clock (NaN: none)."""
        if ms is None:
            self.unstamped += 1
            return math.nan
        last = self._last_ms
        if last is not None:
            step = (ms - last) % STAMP_WRAP_MS
            if last - ms > STAMP_WRAP_MS // 2:  # a little back: out of order, no wrap
                self._wraps += 1
            elif ms - last > STAMP_WRAP_MS // 2:  # back across the wrap: the one before
                self._last_host = host
                return ((self._wraps - 1) * STAMP_WRAP_MS + ms) / 1000.0
            gone = host - self._last_host  # a silence longer than half a wrap
            if gone > STAMP_WRAP_MS / 2000.0:
                self._wraps += round((gone - step / 1000.0) / (STAMP_WRAP_MS / 1000.0))
        self._last_ms, self._last_host = ms, host
        return (self._wraps * STAMP_WRAP_MS + ms) / 1000.0

    # ------------------------------------------------------------ device stamps
    def _ask_for_stamps(self) -> bool:
        """Close the channel, send ``Z1``, open it again; True if the adapter took it.

        Its answer is found after every earlier one: a ``V`` query follows ``Z1``, so the
        last answer before the version line is ``Z1``'s.
        """
        self.close()
        self._write("Z1")
        self._write("V")
        deadline = time.perf_counter() + self.STAMP_QUERY_TIMEOUT_S
        answers: list[str] = []
        version = None
        while version is None:
            left = deadline - time.perf_counter()
            if left <= 0:
                break
            line = self._read(left)
            if not line:
                continue
            if line[0] == "V":
                version = line
            elif line[0] not in _ID_CHARS:  # frames in flight before the close: skip
                answers.append(line)
        self.open()
        with contextlib.suppress(AttributeError):
            self._lines.clear()  # the answer to "O" and frames from before: not frames
        if version is None or not answers:
            log.warning("slcan adapter on %s did not answer Z1/V in %g s: no device stamps",
                        self._where, self.STAMP_QUERY_TIMEOUT_S)
            return False
        ok = answers[-1] == "\r"
        log.info("slcan adapter on %s %s device time stamps (Z1)", self._where,
                 "gives" if ok else "refused")
        return ok
