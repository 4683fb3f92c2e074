"""The process data layout of one drive, chosen from its object dictionary (EDS).

TPDO1 (drive -> master, transmission type 1: on every SYNC):
    0x6064 position actual value (32 bit)
    + 0x6078 current actual value (16) -- or 0x6077 torque actual value where 0x6078 is
      missing, or nothing (``torque_source == "none"``, position only)
    + 0x6041 statusword (16)
TPDO2 (only with ``latch_time`` and where the drive has a PDO-mappable 0x1013):
    0x1013 high resolution time stamp (32 bit, µs of the drive's own clock at the SYNC
    that latched the TPDO1 values); one drive of a cell sends it as the cell's clock
RPDO1 (master -> drive, transmission type 1: applied at the next SYNC):
    0x607A target position (32) + 0x6040 controlword (16)
    + 0x60B2 torque offset (16, thousandths of the motor rated torque 0x6076), only with
      ``torque_offset`` (feed-forward, :mod:`daq.feedforward`); without it RPDO1 is the
      6 bytes above, bit for bit as before feed-forward existed
RPDO2 (only with ``velocity_offset`` and where the drive has a PDO-mappable 32-bit 0x60B1
and an RPDO2): 0x60B1 velocity offset (32, velocity units: position units, i.e. encoder
increments, per second), the feed-forward's commanded velocity

:func:`choose_layout` only reads the object dictionary (no bus); :func:`apply_layout`
writes the mapping to the drive by SDO (the drive must be PRE-OPERATIONAL), using the
predefined connection set COB-IDs (0x180 + id, 0x200 + id), and disables every other
PDO of the drive so the bus carries only what the cycle needs.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass
from typing import Literal

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.errors import ConfigurationError, SdoError

__all__ = [
    "ActualSource",
    "MapEntry",
    "PdoLayout",
    "TpdoValues",
    "apply_layout",
    "choose_layout",
    "has_latch_time",
    "has_torque_offset",
    "has_velocity_offset",
    "no_torque_sentence",
    "torque_objects",
]

log = logging.getLogger(__name__)

ActualSource = Literal["current", "torque", "none"]

POSITION_ACTUAL = 0x6064
CURRENT_ACTUAL = 0x6078
TORQUE_ACTUAL = 0x6077
STATUSWORD = 0x6041
TARGET_POSITION = 0x607A
CONTROLWORD = 0x6040
TORQUE_OFFSET = 0x60B2
VELOCITY_OFFSET = 0x60B1
HIGH_RES_TIME_STAMP = 0x1013

PDO_NOT_VALID = 1 << 31
SYNCHRONOUS = 1  # transmission type: every SYNC


@dataclass(frozen=True)
class MapEntry:
    """One mapped object: ``index``, ``subindex`` and its size in bits."""

    index: int
    subindex: int
    bits: int
    fmt: str  # struct code of the object's data type

    @property
    def raw(self) -> int:
        """The 32-bit mapping entry ``index << 16 | subindex << 8 | bits``."""
        return self.index << 16 | self.subindex << 8 | self.bits


@dataclass(frozen=True)
class TpdoValues:
    """Decoded TPDO1 of one cycle (raw drive units)."""

    position: int  # counts, INTEGER32 as sent
    actual: int | None  # 0x6078 / 0x6077 raw (thousandths of rated), None when not mapped
    statusword: int


@dataclass(frozen=True)
class PdoLayout:
    """The PDO mapping of one drive and how to pack / unpack its frames."""

    node_id: int
    torque_source: ActualSource
    tpdo: tuple[MapEntry, ...]
    rpdo: tuple[MapEntry, ...]
    latch: MapEntry | None = None  #: 0x1013 in TPDO2, or None (no latch time sent)
    #: 0x60B2 in RPDO1 after the controlword (feed-forward), or None
    torque_offset: MapEntry | None = None
    #: 0x60B1 alone in RPDO2 (feed-forward, where the drive has it), or None
    velocity_offset: MapEntry | None = None

    @property
    def tpdo_cob_id(self) -> int:
        return 0x180 + self.node_id

    @property
    def latch_cob_id(self) -> int:
        """COB-ID of TPDO2 (the latch time), predefined connection set."""
        return 0x280 + self.node_id

    def decode_latch(self, data: bytes | bytearray) -> int:
        """Unpack a TPDO2 payload: the 0x1013 latch time in µs (wraps at 2**32)."""
        if self.latch is None:
            raise ValueError(f"drive {self.node_id} sends no latch time")
        return int(struct.unpack("<" + self.latch.fmt, bytes(data))[0])

    @property
    def rpdo_cob_id(self) -> int:
        return 0x200 + self.node_id

    @property
    def rpdo2_cob_id(self) -> int:
        """COB-ID of RPDO2 (the velocity offset), predefined connection set."""
        return 0x300 + self.node_id

    def encode_rpdo2(self, velocity: int) -> bytes:
        """Pack RPDO2: the 0x60B1 velocity offset (INTEGER32, increments per second)."""
        if self.velocity_offset is None:
            raise ValueError(f"drive {self.node_id} has no velocity offset mapped")
        return struct.pack("<" + self.velocity_offset.fmt, int(velocity))

    @property
    def _tpdo_struct(self) -> struct.Struct:
        return struct.Struct("<" + "".join(e.fmt for e in self.tpdo))

    @property
    def _rpdo_struct(self) -> struct.Struct:
        return struct.Struct("<" + "".join(e.fmt for e in self.rpdo))

    @property
    def tpdo_size(self) -> int:
        return self._tpdo_struct.size

    def decode_tpdo(self, data: bytes | bytearray) -> TpdoValues:
        """Unpack a TPDO1 payload; raises ``struct.error`` when its length is wrong."""
        values = self._tpdo_struct.unpack(bytes(data))
        if self.torque_source == "none":
            return TpdoValues(int(values[0]), None, int(values[1]))
        return TpdoValues(int(values[0]), int(values[1]), int(values[2]))

    def encode_rpdo(self, target: int, controlword: int, torque_offset: int = 0) -> bytes:
        """Pack RPDO1: target position (INTEGER32 counts), controlword and, where the layout
        maps it, the torque offset (thousandths of rated torque; ignored where it does not)."""
        if self.torque_offset is None:
            return self._rpdo_struct.pack(int(target), int(controlword) & 0xFFFF)
        return self._rpdo_struct.pack(int(target), int(controlword) & 0xFFFF,
                                      int(torque_offset))


def _variable(od: canopen.ObjectDictionary, index: int, subindex: int = 0) -> ODVariable | None:
    if index not in od:
        return None
    obj = od[index]
    if isinstance(obj, ODVariable):
        return obj if subindex == 0 else None
    if isinstance(obj, (ODRecord, ODArray)) and subindex in obj:
        sub = obj[subindex]
        return sub if isinstance(sub, ODVariable) else None
    return None


def _entry(od: canopen.ObjectDictionary, index: int, source: str) -> MapEntry | None:
    var = _variable(od, index)
    if var is None:
        return None
    if not var.pdo_mappable:
        log.warning("%s: object 0x%04X is not PDO-mappable", source, index)
        return None
    st = None if var.data_type is None else ODVariable.STRUCT_TYPES.get(var.data_type)
    if st is None:
        raise ConfigurationError(f"{source}: object 0x{index:04X} has no fixed-size data type")
    return MapEntry(index, 0, len(var), st.format.lstrip("<"))


def torque_objects(od: canopen.ObjectDictionary) -> tuple[int, ...]:
    """Which of 0x6078 current actual and 0x6077 torque actual value the dictionary has as
    PDO-mappable objects (in that order of preference); empty: no torque can be recorded."""
    found = []
    for index in (CURRENT_ACTUAL, TORQUE_ACTUAL):
        var = _variable(od, index)
        if var is not None and var.pdo_mappable:
            found.append(index)
    return tuple(found)


def no_torque_sentence(node_id: int, name: str, source: str) -> str:
    """The refusal of a drive that cannot send a torque reading (one sentence, no period)."""
    return (f"{source}: drive {node_id} ({name}) maps neither 0x6077 torque actual value nor "
            "0x6078 current actual value into a PDO, so its torque cannot be recorded; set "
            "positions_only = true in [cell] or pass --positions-only to record positions "
            "alone")


def _slots(od: canopen.ObjectDictionary, map_index: int) -> int:
    """How many mapping entries the mapping record ``map_index`` offers (sub 1..)."""
    if map_index not in od:
        return 0
    obj = od[map_index]
    if not isinstance(obj, (ODRecord, ODArray)):
        return 0
    n = 0
    while n + 1 in obj:
        n += 1
    return n


def choose_layout(
    od: canopen.ObjectDictionary,
    node_id: int,
    torque_source: str = "auto",
    *,
    source: str = "EDS",
    latch_time: bool = False,
    torque_offset: bool = False,
    velocity_offset: bool = False,
) -> PdoLayout:
    """The TPDO1/RPDO1 layout for a drive described by ``od``.

    :param torque_source: ``"auto"`` (0x6078, else 0x6077, else none), ``"current"`` or
        ``"torque"`` (the object must exist).
    :param latch_time: also map 0x1013 into TPDO2 where the drive has both
        (:func:`has_latch_time`); silently not where it has not.
    :param torque_offset: also map 0x60B2 into RPDO1 (feed-forward); the drive must have it
        PDO-mappable (:func:`has_torque_offset`), else :class:`ConfigurationError`.
    :param velocity_offset: also map 0x60B1 into RPDO2 where the drive can
        (:func:`has_velocity_offset`); silently not where it cannot.
    :param source: names the EDS in error messages.
    :raises ConfigurationError: a needed object or PDO is missing.
    """
    required = {}
    for index, what in (
        (POSITION_ACTUAL, "position actual value"),
        (STATUSWORD, "statusword"),
        (TARGET_POSITION, "target position"),
        (CONTROLWORD, "controlword"),
    ):
        entry = _entry(od, index, source)
        if entry is None:
            raise ConfigurationError(
                f"{source}: drive {node_id} has no PDO-mappable 0x{index:04X} {what}",
                node_id=node_id,
            )
        required[index] = entry
    current = _entry(od, CURRENT_ACTUAL, source)
    torque = _entry(od, TORQUE_ACTUAL, source)
    actual: MapEntry | None
    chosen: ActualSource
    if torque_source == "current":
        if current is None:
            raise ConfigurationError(
                f"{source}: drive {node_id} has no PDO-mappable 0x6078 current actual value "
                "but the configuration asks for torque_source = \"current\"",
                node_id=node_id,
            )
        actual, chosen = current, "current"
    elif torque_source == "torque":
        if torque is None:
            raise ConfigurationError(
                f"{source}: drive {node_id} has no PDO-mappable 0x6077 torque actual value "
                "but the configuration asks for torque_source = \"torque\"",
                node_id=node_id,
            )
        actual, chosen = torque, "torque"
    elif torque_source == "auto":
        if current is not None:
            actual, chosen = current, "current"
        elif torque is not None:
            actual, chosen = torque, "torque"
        else:
            actual, chosen = None, "none"
    else:
        raise ConfigurationError(
            f"torque_source of drive {node_id} must be auto, current or torque, "
            f"got {torque_source!r}",
            node_id=node_id,
        )
    tpdo = tuple(
        e for e in (required[POSITION_ACTUAL], actual, required[STATUSWORD]) if e is not None
    )
    offset: MapEntry | None = None
    if torque_offset:
        offset = _entry(od, TORQUE_OFFSET, source)
        if offset is None or offset.bits != 16:
            raise ConfigurationError(
                f"{source}: drive {node_id} has no PDO-mappable 16-bit 0x60B2 torque offset, "
                "which feed-forward needs", node_id=node_id)
    rpdo = tuple(e for e in (required[TARGET_POSITION], required[CONTROLWORD], offset)
                 if e is not None)
    for com, mapping, entries, name in (
        (0x1800, 0x1A00, tpdo, "TPDO1"),
        (0x1400, 0x1600, rpdo, "RPDO1"),
    ):
        if com not in od:
            raise ConfigurationError(
                f"{source}: drive {node_id} has no {name} (0x{com:04X})", node_id=node_id
            )
        if _slots(od, mapping) < len(entries):
            raise ConfigurationError(
                f"{source}: drive {node_id} {name} mapping 0x{mapping:04X} has fewer than "
                f"{len(entries)} entries",
                node_id=node_id,
            )
        if sum(e.bits for e in entries) > 64:
            raise ConfigurationError(f"{source}: drive {node_id} {name} exceeds 8 bytes")
    latch = _entry(od, HIGH_RES_TIME_STAMP, source) if latch_time and has_latch_time(od) else None
    velocity = (_entry(od, VELOCITY_OFFSET, source)
                if velocity_offset and has_velocity_offset(od) else None)
    return PdoLayout(node_id=node_id, torque_source=chosen, tpdo=tpdo, rpdo=rpdo, latch=latch,
                     torque_offset=offset, velocity_offset=velocity)


def has_velocity_offset(od: canopen.ObjectDictionary) -> bool:
    """Whether the drive can take a velocity offset by PDO: a PDO-mappable 32-bit 0x60B1 and
    an RPDO2 (0x1401 / 0x1601 with at least one mapping entry)."""
    var = _variable(od, VELOCITY_OFFSET)
    return (var is not None and bool(var.pdo_mappable) and len(var) == 32
            and 0x1401 in od and _slots(od, 0x1601) >= 1)


def has_torque_offset(od: canopen.ObjectDictionary) -> bool:
    """Whether feed-forward can reach the drive: a PDO-mappable 16-bit 0x60B2."""
    var = _variable(od, TORQUE_OFFSET)
    return var is not None and bool(var.pdo_mappable) and len(var) == 16


def has_latch_time(od: canopen.ObjectDictionary) -> bool:
    """Whether the drive can send its latch time: a PDO-mappable 32-bit 0x1013 and a TPDO2
    (0x1801 / 0x1A01 with at least one mapping entry)."""
    var = _variable(od, HIGH_RES_TIME_STAMP)
    return (var is not None and bool(var.pdo_mappable) and len(var) == 32
            and 0x1801 in od and _slots(od, 0x1A01) >= 1)


def _sdo_error(node_id: int, what: str, exc: Exception) -> SdoError:
    if isinstance(exc, SdoAbortedError):
        return SdoError(
            f"drive {node_id} refused {what}: {exc}",
            node_id=node_id,
            abort_code=exc.code,
            explanation=SdoAbortedError.CODES.get(exc.code, ""),
        )
    return SdoError(f"drive {node_id} did not answer while writing {what}: {exc}",
                    node_id=node_id, explanation=str(exc))


def _configure_map(pdo_map: canopen.pdo.PdoMap, cob_id: int, entries: tuple[MapEntry, ...],
                   rtr_allowed: bool) -> None:
    # CiA 301: a valid PDO's COB-ID cannot change, not even in the write that sets bit 31
    # (canopen's save() does both at once): make it invalid first, in a write of its own
    sub = pdo_map.com_record[1]
    old = int(sub.raw)
    if not old & PDO_NOT_VALID and (old ^ cob_id) & 0x1FFFFFFF:
        sub.raw = old | PDO_NOT_VALID
    pdo_map.clear()
    for e in entries:
        pdo_map.add_variable(e.index, e.subindex, e.bits)
    pdo_map.cob_id = cob_id
    pdo_map.enabled = True
    pdo_map.rtr_allowed = rtr_allowed
    pdo_map.trans_type = SYNCHRONOUS
    com_od = pdo_map.com_record.od
    pdo_map.inhibit_time = 0 if 3 in com_od and com_od[3].writable else None
    pdo_map.event_timer = 0 if 5 in com_od and com_od[5].writable else None
    pdo_map.sync_start_value = None
    pdo_map.save()


def apply_layout(node: canopen.RemoteNode, layout: PdoLayout) -> None:
    """Write ``layout`` into the drive (PRE-OPERATIONAL) and disable its other PDOs.

    :raises SdoError: the drive refused a write (abort code kept) or did not answer.
    """
    nid = layout.node_id

    def configure(pdo_map: canopen.pdo.PdoMap, cob_id: int, entries: tuple[MapEntry, ...],
                  rtr: bool, what: str) -> None:
        try:
            _configure_map(pdo_map, cob_id, entries, rtr_allowed=rtr)
        except (SdoAbortedError, SdoCommunicationError) as exc:
            raise _sdo_error(nid, what, exc) from exc

    configure(node.tpdo[1], layout.tpdo_cob_id, layout.tpdo, False, "the TPDO1 mapping")
    if layout.latch is not None:
        configure(node.tpdo[2], layout.latch_cob_id, (layout.latch,), False,
                  "the TPDO2 (latch time) mapping")
    configure(node.rpdo[1], layout.rpdo_cob_id, layout.rpdo, True, "the RPDO1 mapping")
    if layout.velocity_offset is not None:
        configure(node.rpdo[2], layout.rpdo2_cob_id, (layout.velocity_offset,), True,
                  "the RPDO2 (velocity offset) mapping")
    for pdo_base in (node.tpdo, node.rpdo):
        for number, pdo_map in (pdo_base.map or {}).items():
            if number == 1 or (number == 2 and pdo_base is node.tpdo
                                and layout.latch is not None):
                continue
            if number == 2 and pdo_base is node.rpdo and layout.velocity_offset is not None:
                continue
            _disable(nid, pdo_map)


def _disable(node_id: int, pdo_map: canopen.pdo.PdoMap) -> None:
    sub = pdo_map.com_record[1]
    try:
        cob = int(sub.raw)
        if not cob & PDO_NOT_VALID:
            sub.raw = cob | PDO_NOT_VALID
    except SdoAbortedError as exc:
        log.warning("drive %d: cannot disable PDO 0x%04X (%s)", node_id, sub.od.index, exc)
    except SdoCommunicationError as exc:
        raise _sdo_error(node_id, f"0x{sub.od.index:04X}", exc) from exc
    pdo_map.enabled = False
