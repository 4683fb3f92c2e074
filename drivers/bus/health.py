"""Bus health: error frames, the controller's bus state, and what the bus carried.

:class:`BusHealth` is a :class:`can.Listener` on the master's notifier (canopen drops error
frames before its subscribers see them). It decodes error frames in the SocketCAN layout
(``linux/can/error.h``: the error class in the arbitration id, controller status in data
byte 1), which python-can's socketcan backend hands over and the simulator imitates;
adapters that set no class bits are counted as plain error frames. :meth:`BusHealth.poll`
reads python-can's ``bus.state`` (``ERROR`` is bus-off, ``PASSIVE`` error-passive) at most
every :attr:`BusHealth.POLL_S`. Bus-off and error-passive are reported once each, through
``on_fault``, as :class:`~drivers.errors.BusOff` / :class:`~drivers.errors.BusErrorPassive`;
a failure of the thread reading the bus (:meth:`BusHealth.on_error`) as a
:class:`~drivers.errors.BusError`.

It also counts what it heard by node id (:meth:`BusHealth.heard`), so a start-up where a
drive stays silent can say what the bus did carry (:func:`silent_bus_message`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can

from drivers.errors import BusError, BusErrorPassive, BusOff, DriveError
from drivers.spec import BusSpec

__all__ = [
    "CAN_ERR_BUSOFF",
    "CAN_ERR_CRTL",
    "BusHealth",
    "ErrorFrame",
    "Heard",
    "decode_error_frame",
    "error_frame",
    "silent_bus_message",
]

log = logging.getLogger(__name__)

# linux/can/error.h: error classes (arbitration id bits) ...
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
# ... and controller status (data byte 1 of a CAN_ERR_CRTL frame)
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20

_CLASS_NAMES = (
    (CAN_ERR_TX_TIMEOUT, "transmit timeout"),
    (CAN_ERR_LOSTARB, "lost arbitration"),
    (CAN_ERR_CRTL, "controller problem"),
    (CAN_ERR_PROT, "protocol violation (bit, form or stuff error: bitrate?)"),
    (CAN_ERR_TRX, "transceiver status"),
    (CAN_ERR_ACK, "no acknowledge (no other node on the bus, or wrong bitrate)"),
    (CAN_ERR_BUSOFF, "bus-off"),
    (CAN_ERR_BUSERROR, "bus error"),
    (CAN_ERR_RESTARTED, "controller restarted"),
)


@dataclass(frozen=True)
class ErrorFrame:
    """One decoded error frame."""

    bus_off: bool
    passive: bool
    warning: bool
    text: str


def decode_error_frame(msg: can.Message) -> ErrorFrame:
    """Decode an error frame in the SocketCAN layout (see module docstring)."""
    cls = int(msg.arbitration_id)
    data = bytes(msg.data)
    ctrl = data[1] if len(data) > 1 and cls & CAN_ERR_CRTL else 0
    names = [name for bit, name in _CLASS_NAMES if cls & bit]
    if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
        names.append("error-passive")
    elif ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
        names.append("error warning level")
    return ErrorFrame(
        bus_off=bool(cls & CAN_ERR_BUSOFF),
        passive=bool(ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)),
        warning=bool(ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING)),
        text=", ".join(names) or "unspecified error",
    )


def error_frame(kind: str) -> can.Message:
    """An error frame in the SocketCAN layout: ``"bus_off"`` or ``"error_passive"``
    (what a SocketCAN controller reports; the simulator injects these)."""
    if kind == "bus_off":
        return can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                           is_extended_id=False, data=bytes(8))
    if kind == "error_passive":
        return can.Message(arbitration_id=CAN_ERR_CRTL, is_error_frame=True,
                           is_extended_id=False,
                           data=bytes([0, CAN_ERR_CRTL_TX_PASSIVE | CAN_ERR_CRTL_RX_PASSIVE,
                                       0, 0, 0, 0, 0, 0]))
    raise ValueError(f"no error frame kind {kind!r}")


@dataclass(frozen=True)
class Heard:
    """What the bus carried since :meth:`BusHealth.mark`."""

    nodes: tuple[int, ...]  # node ids heard (heartbeat/boot-up, SDO answer, EMCY, TPDO)
    frames: int  # data frames, any id
    error_frames: int
    error_texts: tuple[str, ...]  # distinct decoded error-frame texts

    def describe(self) -> str:
        if not self.frames and not self.error_frames:
            return "nothing"
        parts = []
        if self.nodes:
            parts.append("nodes " + ", ".join(str(n) for n in self.nodes))
        if self.frames:
            parts.append(f"{self.frames} frames")
        if self.error_frames:
            parts.append(f"{self.error_frames} error frames ({'; '.join(self.error_texts)})")
        return ", ".join(parts)


def _node_of(can_id: int) -> int | None:
    """The node id a frame comes from, for the CiA 301 predefined connection set."""
    func, node = can_id & 0x780, can_id & 0x7F
    if node and func in (0x080, 0x180, 0x280, 0x380, 0x480, 0x580, 0x700):
        return node
    return None


class BusHealth(can.Listener):
    """Watches one bus (see module docstring). ``on_fault`` must not block."""

    POLL_S: float = 0.05  #: read ``bus.state`` at most this often

    def __init__(self, bus: can.BusABC | None, on_fault: Callable[[DriveError], None],
                 where: str = "the CAN bus") -> None:
        self.bus = bus
        self.where = where
        self._on_fault = on_fault
        self._lock = threading.Lock()
        self._nodes: Counter[int] = Counter()
        self._frames = 0
        self._errors = 0
        self._texts: list[str] = []
        self._reported: set[str] = set()
        self._next_poll = 0.0
        self._counting = True
        self.error_frames_total = 0  #: error frames seen since construction

    # ------------------------------------------------------------------ listener side
    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            frame = decode_error_frame(msg)
            with self._lock:
                self._errors += 1
                self.error_frames_total += 1
                if frame.text not in self._texts and len(self._texts) < 5:
                    self._texts.append(frame.text)
            if frame.bus_off:
                self._report("bus_off", BusOff(
                    f"{self.where} went bus-off (error frame: {frame.text}): the controller "
                    "stopped sending; check wiring, termination and that every node uses the "
                    "same bitrate", source="error frame"))
            elif frame.passive:
                self._report("passive", BusErrorPassive(
                    f"{self.where} is error-passive (error frame: {frame.text}): frames are "
                    "being lost; check wiring, termination and the bitrate",
                    source="error frame"))
            else:
                log.debug("error frame on %s: %s", self.where, frame.text)
            return
        if not self._counting:  # the cycle's frames: nothing to count, keep the thread lean
            return
        node = _node_of(int(msg.arbitration_id))
        with self._lock:
            self._frames += 1
            if node is not None:
                self._nodes[node] += 1

    def on_error(self, exc: Exception) -> None:
        """The thread reading the bus got ``exc`` (the adapter went away, the bus was
        closed): reported once through ``on_fault`` as a :class:`BusError` caused by it,
        so the cell stops now rather than when a heartbeat runs out. python-can's notifier
        then ends its thread quietly (a handled error) instead of dying with a traceback."""
        err = BusError(f"reading {self.where} failed: {exc}")
        err.__cause__ = exc
        self._report("read_failed", err)

    def _report(self, key: str, error: BusError) -> None:
        with self._lock:
            if key in self._reported:
                return
            self._reported.add(key)
        log.error("%s", error)
        self._on_fault(error)

    # ------------------------------------------------------------------ master side
    def poll(self, now: float | None = None) -> None:
        """Read ``bus.state`` (throttled to :attr:`POLL_S`); report bus-off / error-passive."""
        t = time.perf_counter() if now is None else now
        if self.bus is None or t < self._next_poll:
            return
        self._next_poll = t + self.POLL_S
        try:
            state = self.bus.state
        except (can.CanError, NotImplementedError, OSError) as exc:
            log.debug("cannot read the bus state of %s: %s", self.where, exc)
            return
        if state == can.BusState.ERROR:
            self._report("bus_off", BusOff(
                f"{self.where} is bus-off (adapter bus state ERROR): check wiring, termination "
                "and that every node uses the same bitrate", source="bus state"))
        elif state == can.BusState.PASSIVE:
            self._report("passive", BusErrorPassive(
                f"{self.where} is error-passive (adapter bus state PASSIVE): frames are being "
                "lost; check wiring, termination and the bitrate", source="bus state"))

    def stop_counting(self) -> None:
        """Stop counting data frames (error frames are still watched)."""
        self._counting = False

    def mark(self) -> None:
        """Start counting what is heard afresh."""
        self._counting = True
        with self._lock:
            self._nodes.clear()
            self._frames = self._errors = 0
            self._texts = []

    def heard(self) -> Heard:
        with self._lock:
            return Heard(tuple(sorted(self._nodes)), self._frames, self._errors,
                         tuple(self._texts))


def silent_bus_message(spec: BusSpec, silent: Sequence[int], configured: Sequence[int],
                       heard: Heard, waited_s: float) -> str:
    """One sentence for a start-up where the drives ``silent`` did not answer."""
    where = f"{spec.interface} channel {spec.channel!r} at {spec.bitrate} bit/s"
    if set(silent) >= set(configured):
        who = "no drive answered"
    else:
        who = ("drives " if len(silent) > 1 else "drive ") + ", ".join(map(str, silent))
        who += " did not answer"
    text = f"{who} on {where}; in {waited_s:.1f} s the bus carried {heard.describe()}"
    strangers = [n for n in heard.nodes if n not in configured]
    if strangers:
        text += " (not configured: " + ", ".join(map(str, strangers)) + ")"
    if not heard.frames and not heard.error_frames:
        check = ("check that the drives are powered, that the adapter is connected to the bus, "
                 f"that every node uses {spec.bitrate} bit/s, and the termination (120 ohm at "
                 "both ends: 60 ohm between CAN_H and CAN_L with the power off)")
    elif heard.error_frames and not heard.nodes:
        check = (f"only errors: check that every node uses {spec.bitrate} bit/s and the "
                 "termination (60 ohm between CAN_H and CAN_L with the power off)")
    else:
        check = ("check the node ids of the silent drives ('daq bus scan' lists who answers), "
                 "their power and their cabling")
    return f"{text}: {check}"
