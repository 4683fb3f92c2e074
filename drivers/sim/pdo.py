"""Process data objects of a simulated drive, read from its own object dictionary.

The master configures PDOs by SDO (CiA 301: COB-ID in 0x1400.. / 0x1800.. sub 1,
transmission type in sub 2, mapping in 0x1600.. / 0x1A00..). :func:`read_channels`
turns what is stored now into :class:`PdoChannel` objects, each with a precomputed
:class:`struct.Struct` so packing a TPDO on SYNC is one ``pack`` call.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import canopen
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

__all__ = [
    "ABORT_MAPPING_LENGTH",
    "ABORT_NOT_MAPPABLE",
    "MappedObject",
    "PdoChannel",
    "check_mapping",
    "read_channels",
]

logger = logging.getLogger(__name__)

COB_INVALID = 1 << 31
ABORT_NOT_MAPPABLE = 0x06040041  #: object cannot be mapped to the PDO
ABORT_MAPPING_LENGTH = 0x06040042  #: number and length of objects exceed the PDO length
MAX_PDOS = 512


@dataclass(frozen=True)
class MappedObject:
    """One entry of a PDO mapping: an object (or a dummy of ``bits`` bits when ``od`` is None)."""

    index: int
    subindex: int
    bits: int
    od: ODVariable | None


@dataclass(frozen=True)
class PdoChannel:
    """One configured PDO: its COB-ID, transmission type and mapped objects.

    ``layout`` packs/unpacks all mapped values at once (``None`` when a mapped type has
    no plain struct code, then entries are encoded one by one). ``size`` in bytes.
    """

    number: int  # 1-based PDO number
    cob_id: int
    valid: bool
    trans_type: int
    event_timer_ms: int
    objects: tuple[MappedObject, ...]
    layout: struct.Struct | None
    size: int

    def pack(self, values: Sequence[int | float]) -> bytes:
        """The frame data for ``values`` (one per non-dummy mapped object, mapping order)."""
        if self.layout is not None:
            return self.layout.pack(*values)
        parts: list[bytes] = []
        it = iter(values)
        for obj in self.objects:
            parts.append(bytes(obj.bits // 8) if obj.od is None else obj.od.encode_raw(next(it)))
        return b"".join(parts)

    def slices(self) -> list[tuple[MappedObject, int, int]]:
        """``(object, start, stop)`` byte ranges of each non-dummy mapped object."""
        out: list[tuple[MappedObject, int, int]] = []
        pos = 0
        for obj in self.objects:
            n = obj.bits // 8
            if obj.od is not None:
                out.append((obj, pos, pos + n))
            pos += n
        return out


def _lookup(od: canopen.ObjectDictionary, index: int, subindex: int) -> ODVariable | None:
    if index not in od:
        return None
    obj = od[index]
    if isinstance(obj, ODVariable):
        return obj if subindex == 0 else None
    if subindex not in obj:
        return None
    sub = obj[subindex]
    return sub if isinstance(sub, ODVariable) else None


def check_mapping(od: canopen.ObjectDictionary, entries: Sequence[int]) -> list[MappedObject]:
    """Validate raw 32-bit mapping entries ``index<<16 | sub<<8 | bits``.

    Raises :class:`canopen.sdo.SdoAbortedError` with the CiA 301 abort code a drive
    would answer (not mappable, or more than 64 bits).
    """
    objects: list[MappedObject] = []
    total = 0
    for raw in entries:
        index, subindex, bits = raw >> 16, (raw >> 8) & 0xFF, raw & 0xFF
        if bits == 0 or bits % 8:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        if 1 <= index <= 7 and subindex == 0:  # dummy entry (data type index)
            objects.append(MappedObject(index, subindex, bits, None))
        else:
            var = _lookup(od, index, subindex)
            if var is None or not var.pdo_mappable or len(var) != bits:
                raise SdoAbortedError(ABORT_NOT_MAPPABLE)
            objects.append(MappedObject(index, subindex, bits, var))
        total += bits
    if total > 64:
        raise SdoAbortedError(ABORT_MAPPING_LENGTH)
    return objects


def _layout(objects: Sequence[MappedObject]) -> struct.Struct | None:
    fmt = "<"
    for obj in objects:
        if obj.od is None:
            fmt += f"{obj.bits // 8}x"
            continue
        if obj.od.data_type is None:
            return None
        st = ODVariable.STRUCT_TYPES.get(obj.od.data_type)
        if st is None or st.size * 8 != obj.bits or struct.calcsize(st.format) != st.size:
            return None
        fmt += st.format.lstrip("<")
    return struct.Struct(fmt)


def read_channels(
    od: canopen.ObjectDictionary,
    read: Callable[[int, int], int],
    comm_base: int,
    map_base: int,
) -> list[PdoChannel]:
    """Every PDO the dictionary has at ``comm_base + k`` / ``map_base + k``, as stored now.

    ``read(index, subindex)`` returns the current (decoded) value of an entry. Channels
    whose mapping is invalid are returned as not valid (and logged).
    """
    channels: list[PdoChannel] = []
    for k in range(MAX_PDOS):
        if comm_base + k not in od or map_base + k not in od:
            break
        try:
            cob = read(comm_base + k, 1)
            trans = read(comm_base + k, 2)
            n_entries = read(map_base + k, 0)
            entries = [read(map_base + k, s) for s in range(1, n_entries + 1)]
        except (SdoAbortedError, KeyError) as exc:
            logger.debug("PDO 0x%04X unreadable: %s", comm_base + k, exc)
            continue
        try:
            timer = read(comm_base + k, 5)
        except (SdoAbortedError, KeyError):
            timer = 0
        try:
            objects = check_mapping(od, entries)
        except SdoAbortedError:
            logger.warning("PDO mapping 0x%04X is invalid; PDO disabled", map_base + k)
            objects, cob = [], cob | COB_INVALID
        valid = not cob & COB_INVALID and bool(objects)
        layout = _layout(objects)
        channels.append(
            PdoChannel(
                number=k + 1,
                cob_id=cob & 0x1FFFFFFF if cob & (1 << 29) else cob & 0x7FF,
                valid=valid,
                trans_type=int(trans),
                event_timer_ms=int(timer),
                objects=tuple(objects),
                layout=layout,
                size=sum(o.bits for o in objects) // 8,
            )
        )
    return channels
