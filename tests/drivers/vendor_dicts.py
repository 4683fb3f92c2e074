"""Object dictionaries with the objects two vendors' EDS files declare, built in code.

The vendor files themselves stay out of the repository (their licences do not allow it);
these dictionaries carry the objects the maxon EPOS4 and Technosoft iPOS EDS files
declare as far as dynid cares, with their default values where the files give them, so
the driver can be brought up against simulated drives built from them:

- ``epos4_like``: consumer heartbeat 0x1016 (one entry), 0x6007, 0x605A with default 6
  (stay in QUICK STOP ACTIVE), 0x6085; torque actual 0x6077 with 0x6076 but no 0x6078
  (its current actual value is a manufacturer object) and no 0x6075; RPDO communication
  parameters without an event timer; no factor group, no 0x6066, no 0x1019; LSS.
- ``ipos_like``: no consumer heartbeat (node guarding 0x100C/0x100D instead), RPDOs with
  an event timer (so the drive watches its setpoint stream), 0x6007, 0x605A; current
  actual 0x6078 with 0x6075; factor group 0x608F/0x6091/0x6092 (feed writable);
  ``csp=False`` leaves cyclic synchronous position out of 0x6502 (older firmware).

Vendor ids are the CiA-assigned ones (maxon 0x000000FB, Technosoft 0x000001A3); product
codes and revisions are placeholders.
"""

from __future__ import annotations

from pathlib import Path

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

U8, U16, U32, I8, I16, I32 = 0x5, 0x6, 0x7, 0x2, 0x3, 0x4


def _var(index: int, sub: int, name: str, dtype: int, access: str, default: int | None,
         pdo: bool = False) -> ODVariable:
    v = ODVariable(name, index, sub)
    v.data_type, v.access_type, v.pdo_mappable = dtype, access, pdo
    v.default = default
    v.value = default
    return v


def _add(od: canopen.ObjectDictionary, index: int, name: str, dtype: int, access: str,
         default: int | None, pdo: bool = False) -> None:
    od.add_object(_var(index, 0, name, dtype, access, default, pdo))


def _record(od: canopen.ObjectDictionary, index: int, name: str,
            subs: list[tuple[int, str, int, str, int | None]], array: bool = False,
            mapping: bool = False) -> None:
    rec = (ODArray if array else ODRecord)(name, index)
    if mapping:  # sub 0 of a PDO mapping is the number of mapped objects, writable
        rec.add_member(_var(index, 0, "Number of mapped objects", U8, "rw", 0))
    else:
        rec.add_member(_var(index, 0, "Highest sub-index supported", U8, "const",
                            max(s[0] for s in subs)))
    for sub, sname, dtype, access, default in subs:
        rec.add_member(_var(index, sub, sname, dtype, access, default))
    od.add_object(rec)


def _pdos(od: canopen.ObjectDictionary, node_id: int, rpdo_timer: bool, tpdo_timer: bool) -> None:
    for k in range(4):
        rsubs = [(1, "COB-ID", U32, "rw", 0x200 + 0x100 * k + node_id),
                 (2, "Transmission type", U8, "rw", 255)]
        if rpdo_timer:
            rsubs.append((5, "Event timer", U16, "rw", 0))
        _record(od, 0x1400 + k, f"RPDO{k + 1} communication parameter", rsubs)
        _record(od, 0x1600 + k, f"RPDO{k + 1} mapping parameter",
                [(s, f"Mapped object {s}", U32, "rw", 0) for s in range(1, 9)], mapping=True)
        tsubs = [(1, "COB-ID", U32, "rw", 0x180 + 0x100 * k + node_id | 1 << 31),
                 (2, "Transmission type", U8, "rw", 1),
                 (3, "Inhibit time", U16, "rw", 0)]
        if tpdo_timer:
            tsubs.append((5, "Event timer", U16, "rw", 0))
        _record(od, 0x1800 + k, f"TPDO{k + 1} communication parameter", tsubs)
        _record(od, 0x1A00 + k, f"TPDO{k + 1} mapping parameter",
                [(s, f"Mapped object {s}", U32, "rw", 0) for s in range(1, 9)], mapping=True)


def _common(od: canopen.ObjectDictionary, node_id: int, vendor: int, product: int) -> None:
    _add(od, 0x1000, "Device type", U32, "ro", 0x00020192)
    _add(od, 0x1001, "Error register", U8, "ro", 0, pdo=True)
    _add(od, 0x1005, "COB-ID SYNC", U32, "rw", 0x80)
    _add(od, 0x1006, "Communication cycle period", U32, "rw", 0)
    _add(od, 0x1017, "Producer heartbeat time", U16, "rw", 0)
    _record(od, 0x1018, "Identity object", [
        (1, "Vendor-ID", U32, "ro", vendor), (2, "Product code", U32, "ro", product),
        (3, "Revision number", U32, "ro", 0x01000000), (4, "Serial number", U32, "ro", None)])
    od.device_information.vendor_number = vendor
    od.device_information.product_number = product
    od.device_information.revision_number = 0x01000000
    _add(od, 0x6007, "Abort connection option code", I16, "rw", 1)
    _add(od, 0x603F, "Error code", U16, "ro", 0, pdo=True)
    _add(od, 0x6040, "Controlword", U16, "rw", 0, pdo=True)
    _add(od, 0x6041, "Statusword", U16, "ro", 0, pdo=True)
    _add(od, 0x6060, "Modes of operation", I8, "rw", 0, pdo=True)
    _add(od, 0x6061, "Modes of operation display", I8, "ro", 0, pdo=True)
    _add(od, 0x6064, "Position actual value", I32, "ro", 0, pdo=True)
    _add(od, 0x6065, "Following error window", U32, "rw", 2000)
    _add(od, 0x606C, "Velocity actual value", I32, "ro", 0, pdo=True)
    _add(od, 0x6077, "Torque actual value", I16, "ro", 0, pdo=True)
    _add(od, 0x607A, "Target position", I32, "rw", 0, pdo=True)
    _add(od, 0x6085, "Quick stop deceleration", U32, "rw", 10000)
    _record(od, 0x60C2, "Interpolation time period", [
        (1, "Interpolation time period value", U8, "rw", 1),
        (2, "Interpolation time index", I8, "rw", -3)])


def epos4_like(node_id: int) -> canopen.ObjectDictionary:
    od = canopen.ObjectDictionary()
    od.node_id = node_id
    _common(od, node_id, 0x000000FB, 0x65000000)
    _record(od, 0x1016, "Consumer heartbeat time",
            [(1, "Consumer heartbeat time 1", U32, "rw", 0)], array=True)
    _add(od, 0x605A, "Quick stop option code", I16, "rw", 6)
    _add(od, 0x6076, "Motor rated torque", U32, "rw", 1000)
    _add(od, 0x6502, "Supported drive modes", U32, "ro", 0x000003ED)  # PP PV HM CSP CSV CST
    od.device_information.LSS_supported = True
    _pdos(od, node_id, rpdo_timer=False, tpdo_timer=True)
    return od


def ipos_like(node_id: int, *, csp: bool = True) -> canopen.ObjectDictionary:
    od = canopen.ObjectDictionary()
    od.node_id = node_id
    _common(od, node_id, 0x000001A3, 0x00018000)
    _add(od, 0x100C, "Guard time", U16, "rw", 0)
    _add(od, 0x100D, "Life time factor", U8, "rw", 0)
    _add(od, 0x605A, "Quick stop option code", I16, "rw", 2)
    _add(od, 0x6066, "Following error time out", U16, "rw", 0)
    _add(od, 0x6075, "Motor rated current", U32, "rw", 3200)
    _add(od, 0x6076, "Motor rated torque", U32, "rw", 1270)
    _add(od, 0x6078, "Current actual value", I16, "ro", 0, pdo=True)
    _record(od, 0x608F, "Position encoder resolution", [
        (1, "Encoder increments", U32, "rw", 2000), (2, "Motor revolutions", U32, "rw", 1)])
    _record(od, 0x6091, "Gear ratio", [
        (1, "Motor revolutions", U32, "rw", 1), (2, "Shaft revolutions", U32, "rw", 1)])
    _record(od, 0x6092, "Feed constant", [
        (1, "Feed", U32, "rw", 1), (2, "Shaft revolutions", U32, "rw", 1)])
    modes = 0x0000006D | (0x80 if csp else 0)  # PP PV PT HM IP (+ CSP)
    _add(od, 0x6502, "Supported drive modes", U32, "ro", modes)
    od.device_information.LSS_supported = True
    _pdos(od, node_id, rpdo_timer=True, tpdo_timer=True)
    return od


def export(od: canopen.ObjectDictionary, path: Path) -> Path:
    """Write ``od`` as an EDS file (both the simulated drive and the master read it)."""
    canopen.export_od(od, str(path), doc_type="eds")
    return path
