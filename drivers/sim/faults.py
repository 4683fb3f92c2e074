"""Fault injection for the simulated cell.

A :class:`FaultPlan` holds :class:`Fault` objects; the cell fires each once, on the
SYNC whose 1-based count equals ``at_cycle``. Kinds and their parameters:

=================  ==========================================================
``heartbeat_stop``  the drive's heartbeat goes silent
``emcy``            one EMCY frame, ``code`` (default 0x2310)
``drop_tpdo``       no TPDOs for ``cycles`` SYNCs and/or each SYNC with
                    probability ``p`` (neither given: one SYNC)
``fault``           FAULT (via FAULT REACTION ACTIVE) with ``code`` (default
                    0x2310) in 0x603F, and an EMCY
``sdo_late``        SDO answers come ``delay_ms`` late (default 500)
``following_error`` the joint stops following (holds, or drifts at ``drift``
                    rad/s); statusword bit 13 once beyond 0x6065
``corrupt_frame``   the next ``count`` TPDO frames (default 1) are one byte short
``bus_off``         the master's controller reports bus-off (an error frame in
                    the SocketCAN layout; ``node`` names the drive blamed)
``error_passive``   the master's controller reports error-passive (likewise)
``master_stall``    the MASTER's SYNC loop sleeps ``ms`` (default 50) before its
                    cycle ``at`` (1-based, of the run) and then every ``every``
                    cycles (0: once); takes no ``node`` (see :class:`MasterStall`)
=================  ==========================================================

On the command line a fault is ``kind:node=N:at=K[:param=value...]``, several joined
by commas: ``heartbeat_stop:node=2:at=100,emcy:node=1:at=50:code=0x2310``; a master
fault has no node: ``master_stall:at=400:every=400:ms=50``.
"""

from __future__ import annotations

import logging
import random
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from drivers.sim.errors import FaultSpecError

__all__ = [
    "FAULT_KINDS",
    "MASTER_KINDS",
    "Fault",
    "FaultPlan",
    "FaultTarget",
    "FaultableDrive",
    "MasterStall",
    "parse_fault",
    "parse_faults",
    "random_plan",
]

logger = logging.getLogger(__name__)

#: kind -> {parameter: default}
FAULT_KINDS: dict[str, dict[str, float]] = {
    "heartbeat_stop": {},
    "emcy": {"code": 0x2310},
    "drop_tpdo": {"cycles": 0, "p": 0.0},
    "fault": {"code": 0x2310},
    "sdo_late": {"delay_ms": 500},
    "following_error": {"drift": 0.0},
    "corrupt_frame": {"count": 1},
    "bus_off": {},
    "error_passive": {},
    "master_stall": {"ms": 50.0, "every": 0},
}
#: kinds that act on the SYNC master (drivers.cell.drive_cell.DriveCell), not on a simulated drive
MASTER_KINDS = frozenset({"master_stall"})


class _Producer(Protocol):
    def suspend(self) -> None: ...


class FaultableDrive(Protocol):
    """What a fault does to one simulated drive (:class:`drivers.sim.drive.SimDrive` has it)."""

    @property
    def heartbeat(self) -> _Producer: ...

    def send_emcy(self, code: int) -> None: ...

    def drop_tpdos(self, cycles: int = 0, probability: float = 0.0) -> None: ...

    def fault(self, code: int = 0x1000) -> None: ...

    def set_sdo_delay(self, seconds: float) -> None: ...

    def freeze(self, drift_rad_s: float = 0.0) -> None: ...

    def corrupt_tpdos(self, count: int = 1) -> None: ...


class FaultTarget(Protocol):
    """What faults act on (:class:`drivers.sim.cell.SimCell` implements it), so that this
    module needs nothing of the cell's."""

    def drive(self, node_id: int) -> FaultableDrive:
        """The drive with this node id; :raises KeyError: none."""
        ...

    def send_error_frame(self, kind: str) -> None:
        """Put a bus error frame of ``kind`` (``bus_off`` | ``error_passive``) on the bus."""
        ...


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` on drive ``node_id`` at SYNC count ``at_cycle`` (1-based)."""

    kind: str
    node_id: int
    at_cycle: int
    params: Mapping[str, float] = field(default_factory=dict)

    def __init__(self, kind: str, node_id: int, at_cycle: int, **params: float) -> None:
        if kind not in FAULT_KINDS:
            raise FaultSpecError(f"unknown fault kind {kind!r} (known: {', '.join(FAULT_KINDS)}).")
        if kind in MASTER_KINDS:
            if int(node_id) != 0:
                raise FaultSpecError(f"fault {kind} acts on the master and takes no node.")
        elif not 1 <= int(node_id) <= 127:
            raise FaultSpecError(f"fault {kind}: node must be 1..127, got {node_id}.")
        if int(at_cycle) < 1:
            raise FaultSpecError(f"fault {kind}: at must be a SYNC count >= 1, got {at_cycle}.")
        unknown = sorted(set(params) - set(FAULT_KINDS[kind]))
        if unknown:
            raise FaultSpecError(f"fault {kind} takes no parameter {unknown[0]!r}.")
        merged = {**FAULT_KINDS[kind], **params}
        if kind == "master_stall" and not (merged["ms"] >= 0 and merged["every"] >= 0
                                           and merged["every"] == int(merged["every"])):
            raise FaultSpecError(f"fault {kind}: ms must be >= 0 and every a count >= 0.")
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "node_id", int(node_id))
        object.__setattr__(self, "at_cycle", int(at_cycle))
        object.__setattr__(self, "params", merged)

    def __str__(self) -> str:
        extra = "".join(f":{k}={v:g}" for k, v in self.params.items())
        node = "" if self.kind in MASTER_KINDS else f":node={self.node_id}"
        return f"{self.kind}{node}:at={self.at_cycle}{extra}"

    def apply(self, cell: FaultTarget) -> None:
        """Make it happen now on ``cell`` (called with the cell's lock held)."""
        drive = cell.drive(self.node_id)
        p = self.params
        logger.info("injecting fault %s", self)
        if self.kind == "heartbeat_stop":
            drive.heartbeat.suspend()
        elif self.kind == "emcy":
            drive.send_emcy(int(p["code"]))
        elif self.kind == "drop_tpdo":
            cycles, prob = int(p["cycles"]), float(p["p"])
            drive.drop_tpdos(cycles if cycles or prob else 1, prob)
        elif self.kind == "fault":
            drive.fault(int(p["code"]))
        elif self.kind == "sdo_late":
            drive.set_sdo_delay(float(p["delay_ms"]) / 1000.0)
        elif self.kind == "following_error":
            drive.freeze(float(p["drift"]))
        elif self.kind == "corrupt_frame":
            drive.corrupt_tpdos(int(p["count"]))
        elif self.kind in ("bus_off", "error_passive"):
            cell.send_error_frame(self.kind)


class FaultPlan:
    """Faults to fire by SYNC count; each fires once."""

    def __init__(self, faults: Iterable[Fault] = ()) -> None:
        self._by_cycle: dict[int, list[Fault]] = {}
        for f in faults:
            if f.kind in MASTER_KINDS:  # the master's, not the drives': MasterStall
                continue
            self._by_cycle.setdefault(f.at_cycle, []).append(f)
        self.fired: list[Fault] = []

    @property
    def faults(self) -> list[Fault]:
        return [f for c in sorted(self._by_cycle) for f in self._by_cycle[c]]

    def fire(self, cycle: int, cell: FaultTarget) -> None:
        """Apply every fault due at ``cycle``."""
        due = self._by_cycle.pop(cycle, None)
        if not due:
            return
        for f in due:
            try:
                f.apply(cell)
            except KeyError:
                logger.warning("fault %s: the cell has no drive %d", f, f.node_id)
                continue
            self.fired.append(f)

    @classmethod
    def parse(cls, text: str) -> FaultPlan:
        return cls(parse_faults(text))


def _number(key: str, value: str, spec: str) -> float:
    try:
        return float(int(value, 0))
    except ValueError:
        pass
    try:
        return float(value)
    except ValueError:
        raise FaultSpecError(f"fault {spec!r}: {key}={value!r} is not a number.") from None


def parse_fault(spec: str) -> Fault:
    """``kind:node=N:at=K[:param=value...]`` -> :class:`Fault` (module docstring)."""
    parts = [p.strip() for p in spec.strip().split(":")]
    if not parts or not parts[0]:
        raise FaultSpecError(f"fault {spec!r} is empty.")
    kind, values = parts[0], {}
    for part in parts[1:]:
        key, sep, value = part.partition("=")
        if not sep or not key or not value:
            raise FaultSpecError(f"fault {spec!r}: {part!r} is not key=value.")
        values[key.strip()] = _number(key, value.strip(), spec)
    if kind in MASTER_KINDS:
        if "node" in values:
            raise FaultSpecError(f"fault {spec!r}: {kind} acts on the master and takes no node.")
        values["node"] = 0.0
    if "node" not in values or "at" not in values:
        raise FaultSpecError(f"fault {spec!r} needs node=N and at=K.")
    node, at = values.pop("node"), values.pop("at")
    if node != int(node) or at != int(at):
        raise FaultSpecError(f"fault {spec!r}: node and at must be integers.")
    params: dict[str, Any] = values
    return Fault(kind, int(node), int(at), **params)


def parse_faults(text: str) -> list[Fault]:
    """Comma-separated :func:`parse_fault` strings (empty text: no faults)."""
    return [parse_fault(s) for s in text.split(",") if s.strip()]


class MasterStall:
    """The ``master_stall`` faults of a plan as ``DriveCell.master_stall``: called with
    the run's 0-based cycle ``k``, returns how long (s) the SYNC loop sleeps first."""

    def __init__(self, faults: Iterable[Fault]) -> None:
        self._stalls = [(f.at_cycle, int(f.params["every"]), float(f.params["ms"]) / 1000.0)
                        for f in faults if f.kind == "master_stall"]
        self.fired = 0  #: stalls slept so far

    def __bool__(self) -> bool:
        return bool(self._stalls)

    @classmethod
    def parse(cls, text: str) -> MasterStall:
        return cls(parse_faults(text))

    def __call__(self, k: int) -> float:
        count = k + 1  # 1-based, like ``at`` of every fault
        total = 0.0
        for at, every, seconds in self._stalls:
            if count == at or (every > 0 and count > at and (count - at) % every == 0):
                total += seconds
        if total > 0:
            self.fired += 1
        return total


def random_plan(node_ids: list[int], n_cycles: int, count: int, seed: int = 0) -> FaultPlan:
    """A seeded plan of ``count`` random faults over the first ``n_cycles`` SYNCs (soak tests)."""
    rng = random.Random(seed)
    kinds = sorted(set(FAULT_KINDS) - MASTER_KINDS)
    return FaultPlan(
        Fault(rng.choice(kinds), rng.choice(node_ids), rng.randint(1, max(1, n_cycles)))
        for _ in range(count)
    )
