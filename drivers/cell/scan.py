"""Who is on the bus: the nodes that answer, what they say they are, and what differs from
the cell configuration and its EDS files.

:func:`scan` opens the configured bus, listens for heartbeats for a moment, asks every
node id 1..127 for 0x1000 (canopen's SDO node scanner; a node that is there answers,
others stay silent), then reads from each node that answered: 0x1000 device type, 0x1018
identity (vendor, product, revision, serial) and 0x1017 heartbeat period. Each node is
matched against the configuration: a configured node that did not answer, a node that is
not configured, a device type other than its EDS's, an identity other than the one the
configuration, its DCF or its EDS expects (:func:`drivers.drive.commissioning.expected_identity`).
Nothing is written to any node.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.bus import open_bus
from drivers.bus.health import BusHealth, Heard
from drivers.drive.commissioning import (
    IDENTITY_FIELDS,
    expected_identity,
    identity_differences,
    read_dcf,
)
from drivers.errors import BusError, ConfigurationError, DriveError
from drivers.spec import BusSpec, JointSpec

__all__ = ["NodeReport", "ScanReport", "scan"]

log = logging.getLogger(__name__)

NMT_NAMES = {0: "BOOT-UP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}


@dataclass(frozen=True)
class NodeReport:
    """One node that answered (or a configured one that did not: ``answered`` False)."""

    node_id: int
    answered: bool
    joint: str | None  # the configured joint of this node id, None: not configured
    nmt_state: str | None  # from its heartbeat; None: none heard
    device_type: int | None
    identity: dict[int, int | None] = field(default_factory=dict)  # 0x1018 sub -> value
    heartbeat_ms: int | None = None  # its 0x1017
    differences: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.answered and self.joint is not None and not self.differences


@dataclass(frozen=True)
class ScanReport:
    """Every node heard, configured ones first in joint order, then strangers by id."""

    bus: BusSpec
    nodes: tuple[NodeReport, ...]
    heard: Heard
    listened_s: float

    @property
    def ok(self) -> bool:
        return all(n.ok for n in self.nodes)


def _u32(data: bytes) -> int:
    return int.from_bytes(bytes(data[:4]).ljust(4, b"\0"), "little")


class _Beats:
    """NMT states from heartbeats (0x701..0x77F), on the notifier thread."""

    def __init__(self) -> None:
        self.state: dict[int, int] = {}
        self._lock = threading.Lock()

    def __call__(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if data:
            with self._lock:
                self.state[can_id - 0x700] = data[0] & 0x7F


def scan(
    bus: BusSpec,
    joints: Sequence[JointSpec],
    eds_for: Callable[[JointSpec], Path | str | None],
    *,
    listen_s: float = 0.3,
    sdo_timeout_s: float = 0.2,
) -> ScanReport:
    """Scan ``bus`` (see module docstring). ``eds_for(joint)``: that joint's EDS (None: none).

    :raises BusError: the bus cannot be opened.
    """
    raw = open_bus(bus)
    network = canopen.Network(raw)
    health = BusHealth(raw, lambda e: None, f"the CAN bus ({bus.interface} {bus.channel!r})")
    network.listeners.append(health)  # type: ignore[arg-type]
    beats = _Beats()
    try:
        network.connect()
    except (can.CanError, OSError) as exc:
        raw.shutdown()
        raise BusError(f"cannot listen on {bus.interface} {bus.channel!r}: {exc}") from exc
    try:
        for nid in range(1, 128):
            network.subscribe(0x700 + nid, beats)
        t0 = time.monotonic()
        network.scanner.search()
        done = threading.Event()  # never set: waits for answers and heartbeats
        done.wait(max(listen_s, sdo_timeout_s))
        found = set(network.scanner.nodes) | set(beats.state) | set(health.heard().nodes)
        listened = time.monotonic() - t0
        by_id = {j.node_id: j for j in joints}
        reports = []
        for nid in [j.node_id for j in joints] + sorted(found - set(by_id)):
            reports.append(_node_report(network, nid, by_id.get(nid), eds_for, beats,
                                        nid in found, sdo_timeout_s))
        return ScanReport(bus, tuple(reports), health.heard(), listened)
    finally:
        with contextlib.suppress(can.CanError, OSError):
            network.disconnect()


def _read(node: canopen.RemoteNode, index: int, sub: int) -> bytes | None:
    try:
        return bytes(node.sdo.upload(index, sub))
    except (SdoAbortedError, SdoCommunicationError, can.CanError):
        return None


def _node_report(network: canopen.Network, nid: int, joint: JointSpec | None,
                 eds_for: Callable[[JointSpec], Path | str | None], beats: _Beats,
                 found: bool, sdo_timeout_s: float) -> NodeReport:
    name = joint.name if joint is not None else None
    if not found:
        return NodeReport(nid, False, name, None, None,
                          differences=("configured but did not answer",))
    node = canopen.RemoteNode(nid, canopen.ObjectDictionary())
    node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
    network.add_node(node)
    try:
        dt_raw = _read(node, 0x1000, 0)
        device_type = None if dt_raw is None else _u32(dt_raw)
        identity: dict[int, int | None] = {}
        for sub in IDENTITY_FIELDS:
            value = _read(node, 0x1018, sub)
            identity[sub] = None if value is None else _u32(value)
        hb_raw = _read(node, 0x1017, 0)
        heartbeat = None if hb_raw is None else int.from_bytes(hb_raw[:2].ljust(2, b"\0"),
                                                                "little")
    finally:
        del network[nid]
    state = beats.state.get(nid)
    nmt = None if state is None else NMT_NAMES.get(state, f"state {state}")
    diffs: list[str] = []
    if joint is None:
        diffs.append("not in the configuration")
    else:
        diffs.extend(_compare(joint, eds_for(joint), device_type, identity))
    return NodeReport(nid, True, name, nmt, device_type, identity, heartbeat, tuple(diffs))


def _compare(joint: JointSpec, eds: Path | str | None, device_type: int | None,
             identity: dict[int, int | None]) -> list[str]:
    diffs: list[str] = []
    od = None
    if eds is not None:
        try:
            od = canopen.import_od(str(eds), joint.node_id)
        except Exception as exc:  # a broken EDS is one of the differences to report
            diffs.append(f"its EDS {eds} cannot be read ({exc})")
    if od is not None:
        var = od.get_variable(0x1000, 0)
        want = var.default if var is not None else None
        if isinstance(want, int) and device_type is not None and want != device_type:
            diffs.append(f"device type 0x{device_type:08X}, its EDS says 0x{want:08X}")
    if device_type is not None and device_type & 0xFFFF != 402:
        diffs.append(f"device type 0x{device_type:08X} is not a CiA 402 drive")
    try:
        dcf = read_dcf(joint.dcf, joint.node_id) if joint.dcf is not None else []
    except (ConfigurationError, DriveError) as exc:
        diffs.append(str(exc))
        dcf = []
    diffs.extend(identity_differences(identity, expected_identity(joint, dcf, od)))
    return diffs
