"""Bus-side helpers for the simulated-cell tests: a frame log one can wait on."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import can
import canopen

ROOT = Path(__file__).resolve().parents[2]
EDS = ROOT / "fixtures" / "rh06" / "gsk_150sjtrg.eds"
URDF = ROOT / "fixtures" / "rh06" / "rh06.urdf"
TRUE_PARAMS = ROOT / "fixtures" / "rh06" / "true_params.toml"
THIRD_PARTY = sorted((ROOT.parent / "shared" / "third_party" / "eds").glob("*.eds"))


def channel_name() -> str:
    """A virtual channel no other test uses."""
    return f"sim-test-{uuid.uuid4().hex[:10]}"


class FrameLog(can.Listener):
    """Every frame seen, ``(monotonic time, id, data)``; :meth:`wait` blocks on a condition."""

    def __init__(self) -> None:
        self.frames: list[tuple[float, int, bytes]] = []
        self._cond = threading.Condition()

    def on_message_received(self, msg: can.Message) -> None:
        with self._cond:
            self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))
            self._cond.notify_all()

    def of(self, can_id: int) -> list[tuple[float, bytes]]:
        with self._cond:
            return [(t, d) for t, i, d in self.frames if i == can_id]

    def wait(self, pred: Callable[[], bool], timeout: float = 10.0) -> bool:
        with self._cond:
            return self._cond.wait_for(pred, timeout)

    def wait_count(self, can_id: int, n: int, timeout: float = 10.0) -> list[tuple[float, bytes]]:
        self.wait(lambda: sum(1 for _, i, _ in self.frames if i == can_id) >= n, timeout)
        return self.of(can_id)

    def clear(self) -> None:
        with self._cond:
            self.frames.clear()


class Master:
    """The test's side of the bus: a canopen network plus a frame log."""

    def __init__(self, channel: str) -> None:
        self.log = FrameLog()
        self.net = canopen.Network()
        self.net.listeners.append(self.log)
        self.net.NOTIFIER_CYCLE = 0.05
        self.net.connect(interface="virtual", channel=channel)

    def node(self, node_id: int, eds: Path | str = EDS) -> canopen.RemoteNode:
        node = self.net.add_node(node_id, str(eds))
        node.sdo.RESPONSE_TIMEOUT = 5.0  # a wait: a loaded machine may pause the simulator
        return node

    def send(self, can_id: int, data: bytes) -> None:
        self.net.send_message(can_id, data)

    def sync(self, n: int = 1, wait_ids: tuple[int, ...] = (), timeout: float = 10.0) -> None:
        """Send ``n`` SYNCs; with ``wait_ids``, each only after the frames with those ids
        answering the previous one arrived (lock-step)."""
        for _ in range(n):
            before = {i: len(self.log.of(i)) for i in wait_ids}
            self.net.send_message(0x80, b"")
            if wait_ids:
                ok = self.log.wait(
                    lambda b=before: all(len(self.log.of(i)) > b[i] for i in wait_ids), timeout
                )
                assert ok, f"no answer to SYNC from {[hex(i) for i in wait_ids]}"

    def close(self) -> None:
        self.net.disconnect()


def enable(node: canopen.RemoteNode, mode: int = 8) -> None:
    """CSP + the enable sequence by SDO."""
    node.sdo[0x6060].raw = mode
    for cw in (0x06, 0x07, 0x0F):
        node.sdo[0x6040].raw = cw
