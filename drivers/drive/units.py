"""A drive's position units, from its CiA 402 factor group, against the configuration.

CiA 402: position values (0x6064, 0x607A, 0x6065 window, 0x6085 deceleration in position
units per s²) are in *position units*; the factor group says how many encoder increments
one is: 0x608F position encoder resolution (increments / motor revolutions), 0x6091 gear
ratio (motor revolutions / shaft revolutions) and 0x6092 feed constant (feed / shaft
revolutions)::

    increments per position unit = (0x608F.1 / 0x608F.2) * (0x6091.1 / 0x6091.2)
                                   / (0x6092.1 / 0x6092.2)

:func:`read_units` reads the objects the drive has (absent ones count as 1/1) and checks
them against the configuration: 0x608F must give ``counts_per_rev`` increments per motor
revolution. dynid reads positions as encoder increments and applies the joint's gear
ratio itself, so a position unit must be one increment: where it is not and 0x6092 is
writable, the feed constant is set to (encoder increments x gear ratio) per shaft
revolution, which makes it so (and said in a note); where it cannot be, the drive is
refused with the values found. Values written in position units (0x6065, 0x6085) go
through :attr:`DriveUnits.counts_per_unit` all the same.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from drivers.errors import ConfigurationError
from drivers.spec import JointSpec

__all__ = ["DriveUnits", "UnitsDrive", "read_units"]

REL_TOL = 1e-9


class UnitsDrive(Protocol):
    """What :func:`read_units` needs of a drive (:class:`drivers.drive.cia402.Cia402Drive` has it;
    a protocol, so this module does not import the drive's)."""

    @property
    def node_id(self) -> int: ...

    @property
    def joint(self) -> JointSpec: ...

    def has(self, index: int, subindex: int | None = None) -> bool: ...

    def writable(self, index: int, subindex: int | None = None) -> bool: ...

    def sdo_read(self, index: int, subindex: int | None = None) -> int: ...

    def sdo_write(self, index: int, subindex: int | None, value: int | str) -> None: ...


@dataclass(frozen=True)
class DriveUnits:
    """The factor group as read: each ratio (numerator, denominator), None when absent."""

    encoder: tuple[int, int] | None  # 0x608F increments / motor revolutions
    gear: tuple[int, int] | None  # 0x6091 motor revolutions / shaft revolutions
    feed: tuple[int, int] | None  # 0x6092 feed / shaft revolutions

    @property
    def counts_per_unit(self) -> float:
        """Encoder increments per position unit (1.0 for an identity factor group)."""
        def ratio(r: tuple[int, int] | None) -> float:
            return 1.0 if r is None else r[0] / r[1]
        # the encoder ratio only matters relative to the feed: with no gear and no feed the
        # position unit is one increment whatever the resolution
        if self.gear is None and self.feed is None:
            return 1.0
        return ratio(self.encoder) * ratio(self.gear) / ratio(self.feed)

    def describe(self) -> str:
        parts = []
        for name, index, r in (("encoder", 0x608F, self.encoder), ("gear", 0x6091, self.gear),
                               ("feed", 0x6092, self.feed)):
            if r is not None:
                parts.append(f"0x{index:04X} {name} {r[0]}/{r[1]}")
        return ", ".join(parts) or "no factor group"


def _ratio(drive: UnitsDrive, index: int) -> tuple[int, int] | None:
    if not (drive.has(index, 1) and drive.has(index, 2)):
        return None
    num, den = drive.sdo_read(index, 1), drive.sdo_read(index, 2)
    if num == 0:  # not set (an EDS without a default): nothing to go by
        return None
    if num < 0 or den <= 0:
        raise ConfigurationError(
            f"drive {drive.node_id} reports 0x{index:04X} = {num}/{den}: a factor group ratio "
            "must be positive", node_id=drive.node_id)
    return num, den


def read_units(drive: UnitsDrive, notes: list[str] | None = None) -> DriveUnits:
    """Read and check the factor group (see module docstring); ``notes`` gets a sentence
    for every value changed.

    :raises ConfigurationError: 0x608F disagrees with ``counts_per_rev``, or a position unit
        is not one encoder increment and cannot be made one.
    """
    units = DriveUnits(_ratio(drive, 0x608F), _ratio(drive, 0x6091), _ratio(drive, 0x6092))
    joint, nid = drive.joint, drive.node_id
    if (abs(units.counts_per_unit - 1.0) > REL_TOL and units.feed is not None
            and drive.writable(0x6092, 1) and drive.writable(0x6092, 2)):
        enc = units.encoder or (1, 1)
        gear = units.gear or (1, 1)
        feed = (enc[0] * gear[0], enc[1] * gear[1])
        drive.sdo_write(0x6092, 1, feed[0])
        drive.sdo_write(0x6092, 2, feed[1])
        text = (f"drive {nid}: feed constant 0x6092 set from {units.feed[0]}/{units.feed[1]} "
                f"to {feed[0]}/{feed[1]} so that one position unit is one encoder increment")
        if notes is not None:
            notes.append(text)
        units = DriveUnits(units.encoder, units.gear, feed)
    if units.encoder is not None:
        per_rev = units.encoder[0] / units.encoder[1]
        if abs(per_rev - joint.counts_per_rev) > REL_TOL * joint.counts_per_rev:
            raise ConfigurationError(
                f"drive {nid} ({joint.name}) counts {per_rev:g} encoder increments per motor "
                f"revolution (0x608F = {units.encoder[0]}/{units.encoder[1]}), the "
                f"configuration says counts_per_rev = {joint.counts_per_rev}", node_id=nid)
    cpu = units.counts_per_unit
    if abs(cpu - 1.0) > REL_TOL:
        gear_note = ""
        if units.gear is not None:
            g = units.gear[0] / units.gear[1]
            if abs(g - joint.gear_ratio) > REL_TOL * joint.gear_ratio and abs(g - 1.0) > REL_TOL:
                gear_note = (f"; its gear ratio {g:g} also differs from the configuration's "
                             f"{joint.gear_ratio:g}")
        raise ConfigurationError(
            f"drive {nid} ({joint.name}) uses position units of {cpu:g} encoder increments "
            f"({units.describe()}); dynid reads positions in increments and applies the gear "
            f"ratio itself: set 0x6091 and 0x6092 to 1/1 in the drive{gear_note}", node_id=nid)
    return units
