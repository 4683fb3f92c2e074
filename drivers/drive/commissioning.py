"""Commissioning from files: a drive's expected identity and its DCF's parameter values.

A DCF (CiA 306 device configuration file) is an EDS whose objects carry the values of one
commissioned drive in ``ParameterValue``. :func:`read_dcf` lists them in file order. The
values of read-only objects (``ro``/``const``: e.g. 0x1018 identity) are expectations, not
downloads; :func:`expected_identity` merges them with the cell configuration's (which wins)
and, for vendor and product code, the EDS's. :func:`download_plan` is what
:func:`commission` writes, in file order, with two CiA 301 rules applied: 0x1019 (SYNC
counter overflow) goes before 0x1006 and is written while 0x1006 is 0, and PDO objects
(0x1400..0x1BFF) are left out, since the recording's own PDO layout replaces them (their
COB-IDs and mappings could only change while the PDO is invalid anyway).
:func:`check_identity` reads 0x1018 and refuses a drive that differs (before enabling).
"""

from __future__ import annotations

import configparser
import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import canopen

from drivers.errors import ConfigurationError, IdentityMismatch
from drivers.spec import JointSpec

if TYPE_CHECKING:
    from drivers.drive.cia402 import Cia402Drive

__all__ = [
    "IDENTITY_FIELDS",
    "DcfValue",
    "PlanStep",
    "check_identity",
    "commission",
    "download_plan",
    "expected_identity",
    "format_plan",
    "identity_differences",
    "prepare_drive",
    "read_dcf",
]

log = logging.getLogger(__name__)

#: 0x1018 sub-index -> (JointSpec field, words)
IDENTITY_FIELDS: dict[int, tuple[str, str]] = {
    1: ("vendor_id", "vendor id"),
    2: ("product_code", "product code"),
    3: ("revision_number", "revision number"),
    4: ("serial_number", "serial number"),
}
_SECTION = re.compile(r"^([0-9A-Fa-f]{4})(?:sub([0-9A-Fa-f]{1,2}))?$")
_STRINGS = (0x9, 0xA, 0xB)
_PDO_RANGE = range(0x1400, 0x1C00)


@dataclass(frozen=True)
class DcfValue:
    """One ``ParameterValue`` of a DCF."""

    index: int
    subindex: int
    value: int | str
    name: str
    writable: bool  # False for ro/const objects: an expectation, not a download

    @property
    def where(self) -> str:
        return f"0x{self.index:04X}:{self.subindex}"


@dataclass(frozen=True)
class PlanStep:
    """One write of a commissioning plan (``value`` None: skipped, ``note`` says why)."""

    item: DcfValue
    value: int | str | None
    note: str = ""


def _number(text: str, node_id: int) -> int:
    t = text.strip().upper().replace("$NODEID", str(node_id))
    total = 0
    for part in t.split("+"):
        total += int(part.strip(), 0)
    return total


def read_dcf(path: Path | str, node_id: int) -> list[DcfValue]:
    """Every ``ParameterValue`` of a DCF, in file order (``$NODEID`` resolved).

    :raises ConfigurationError: unreadable file or a value that is no number.
    """
    parser = configparser.ConfigParser(interpolation=None, strict=False)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            parser.read_file(fh)
    except (OSError, configparser.Error) as exc:
        raise ConfigurationError(f"{path}: cannot read the DCF ({exc})") from exc
    out: list[DcfValue] = []
    for section in parser.sections():
        m = _SECTION.match(section)
        if not m or "ParameterValue" not in parser[section]:
            continue
        sec = parser[section]
        index, sub = int(m.group(1), 16), int(m.group(2) or "0", 16)
        raw = sec["ParameterValue"].strip()
        try:
            dtype = int(sec.get("DataType", "0"), 0)
        except ValueError:
            dtype = 0
        try:
            value: int | str = raw if dtype in _STRINGS else _number(raw, node_id)
        except ValueError:
            raise ConfigurationError(
                f"{path}: [{section}] ParameterValue {raw!r} is not a number") from None
        access = sec.get("AccessType", "rw").strip().lower()
        out.append(DcfValue(index, sub, value, sec.get("ParameterName", section),
                            access not in ("ro", "const")))
    return out


def expected_identity(
    joint: JointSpec, dcf: Sequence[DcfValue] = (), od: canopen.ObjectDictionary | None = None
) -> dict[int, tuple[int, str]]:
    """0x1018 sub-index -> (expected value, where it comes from): the configuration first,
    then the DCF, then (vendor id and product code only) the EDS's [DeviceInfo]."""
    out: dict[int, tuple[int, str]] = {}
    for sub, (field, _) in IDENTITY_FIELDS.items():
        value = getattr(joint, field)
        if value is not None:
            out[sub] = (int(value), "the configuration")
    for item in dcf:
        if item.index == 0x1018 and item.subindex in IDENTITY_FIELDS \
                and item.subindex not in out and isinstance(item.value, int):
            out[item.subindex] = (item.value, "its DCF")
    if od is not None:
        info = od.device_information
        for sub, value in ((1, info.vendor_number), (2, info.product_number)):
            if not value:  # no [DeviceInfo] number: the EDS's 0x1018 default, if any
                var = od.get_variable(0x1018, sub)
                value = var.default if var is not None else None
            if sub not in out and isinstance(value, int) and value:
                out[sub] = (int(value), "its EDS")
    return out


def identity_differences(
    actual: Mapping[int, int | None], expected: Mapping[int, tuple[int, str]]
) -> list[str]:
    """One phrase per field that differs (fields the drive did not report are named too)."""
    out = []
    for sub, (want, source) in sorted(expected.items()):
        words = IDENTITY_FIELDS[sub][1]
        got = actual.get(sub)
        if got is None:
            out.append(f"{words} unknown (0x1018:{sub} not readable), {source} expects "
                       f"0x{want:08X}")
        elif got != want:
            out.append(f"{words} 0x{got:08X}, {source} expects 0x{want:08X}")
    return out


def check_identity(drive: Cia402Drive, expected: Mapping[int, tuple[int, str]]) -> None:
    """Read 0x1018 and refuse the drive if it differs from ``expected``.

    :raises IdentityMismatch: a field differs (a swapped node id, the wrong EDS or DCF).
    """
    if not expected:
        return
    actual: dict[int, int | None] = {}
    for sub in expected:
        actual[sub] = drive.sdo_read(0x1018, sub) if drive.has(0x1018, sub) else None
    diffs = identity_differences(actual, expected)
    if diffs:
        raise IdentityMismatch(
            f"drive {drive.node_id} ({drive.joint.name}) is not the drive expected: "
            + "; ".join(diffs) + " (swapped node id, or the wrong EDS/DCF?)",
            node_id=drive.node_id)


def download_plan(values: Sequence[DcfValue]) -> list[PlanStep]:
    """The writes :func:`commission` makes, in order (see module docstring)."""
    steps: list[PlanStep] = []
    for item in values:
        if not item.writable:
            note = "expected value, checked" if item.index == 0x1018 else "read-only, skipped"
            steps.append(PlanStep(item, None, note))
        elif item.index in _PDO_RANGE:
            steps.append(PlanStep(item, None, "PDO object, replaced by the recording's layout"))
        else:
            steps.append(PlanStep(item, item.value))
    # CiA 301: 0x1019 only while 0x1006 is 0: it goes first, 0x1006 after it
    sync = [s for s in steps if s.item.index == 0x1019 and s.value is not None]
    if sync:
        first_period = next((k for k, s in enumerate(steps)
                             if s.item.index == 0x1006 and s.value is not None), None)
        if first_period is not None and first_period < steps.index(sync[0]):
            for s in sync:
                steps.remove(s)
            for k, s in enumerate(sync):
                steps.insert(first_period + k, PlanStep(s.item, s.value,
                                                        "moved before 0x1006 (CiA 301)"))
    return steps


def format_plan(node_id: int, source: Path | str, steps: Sequence[PlanStep]) -> list[str]:
    """Human-readable lines of a plan (the dry-run listing)."""
    lines = [f"drive {node_id}: {len(steps)} values from {source}"]
    for k, s in enumerate(steps, 1):
        value = s.item.value
        shown = f"0x{value:X} ({value})" if isinstance(value, int) else repr(value)
        verb = "write" if s.value is not None else "skip "
        note = f"  [{s.note}]" if s.note else ""
        lines.append(f"  {k:3d}. {verb} {s.item.where:<9} {shown:<24} {s.item.name}{note}")
    return lines


def commission(drive: Cia402Drive, steps: Sequence[PlanStep]) -> int:
    """Download a plan into the drive (PRE-OPERATIONAL); returns the number of writes.

    :raises ConfigurationError: the drive's EDS lacks an object of the plan.
    :raises SdoError: the drive refused a value (its abort code and the object are kept).
    """
    written = 0
    for s in steps:
        if s.value is None:
            continue
        index, sub = s.item.index, s.item.subindex
        if index == 0x1019 and drive.writable(0x1006) and drive.sdo_read(0x1006) != 0:
            drive.sdo_write(0x1006, None, 0)
        obj = drive.od.get_variable(index, sub)
        if obj is None:
            raise ConfigurationError(
                f"drive {drive.node_id}: its DCF sets {s.item.where} ({s.item.name}), which "
                "its EDS does not have", node_id=drive.node_id)
        plain = isinstance(drive.od[index], canopen.objectdictionary.ODVariable)
        drive.sdo_write(index, None if plain else sub, s.value)
        written += 1
    log.info("drive %d: %d DCF values downloaded", drive.node_id, written)
    return written


def prepare_drive(drive: Cia402Drive) -> list[PlanStep]:
    """Start-up commissioning, first half (PRE-OPERATIONAL, nothing written): read the
    drive's DCF, check its identity against the configuration, the DCF and its EDS, and
    return the plan :func:`commission` then downloads.

    :raises IdentityMismatch: the drive is not the one expected.
    """
    joint = drive.joint
    dcf = read_dcf(joint.dcf, drive.node_id) if joint.dcf is not None else []
    drive.node.nmt.state = "PRE-OPERATIONAL"
    check_identity(drive, expected_identity(joint, dcf, drive.od))
    return download_plan(dcf)
