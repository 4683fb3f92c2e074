"""The object dictionary side of a simulated drive: loading an EDS, seeding its values."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import canopen
from canopen.objectdictionary import ODVariable

from drivers.sim.errors import ConfigurationError
from drivers.spec import JointSpec

__all__ = ["REQUIRED", "SimNode", "load_od", "seed_values", "variables"]

#: objects without which a dictionary is no CiA 402 position drive
REQUIRED = (0x6040, 0x6041, 0x6064)
_STRINGS = (0x9, 0xA, 0xB)  # VISIBLE_STRING, OCTET_STRING, UNICODE_STRING


class SimNode(canopen.LocalNode):
    """A LocalNode that tells its drive after a write has been stored (``after_write``)."""

    def __init__(
        self, node_id: int, od: canopen.ObjectDictionary, after_write: Callable[[int, int], None]
    ) -> None:
        super().__init__(node_id, od)
        self._after_write = after_write

    def set_data(
        self, index: int, subindex: int, data: bytes, check_writable: bool = False
    ) -> None:
        super().set_data(index, subindex, data, check_writable)
        self._after_write(index, subindex)


def load_od(eds: Path | str | canopen.ObjectDictionary, node_id: int) -> canopen.ObjectDictionary:
    """Import an EDS for ``node_id``; a broken file becomes a :class:`ConfigurationError`."""
    if isinstance(eds, canopen.ObjectDictionary):
        return eds
    try:
        od = canopen.import_od(str(eds), node_id)
    except Exception as exc:
        raise ConfigurationError(f"EDS {eds} cannot be read: {exc}.", node_id=node_id) from exc
    missing = [f"0x{i:04X}" for i in REQUIRED if i not in od]
    if missing:
        raise ConfigurationError(
            f"EDS {eds} is no CiA 402 drive: it lacks {', '.join(missing)}.", node_id=node_id
        )
    return od


def variables(od: canopen.ObjectDictionary) -> list[ODVariable]:
    """Every variable of ``od``, sub-entries of records and arrays included."""
    out: list[ODVariable] = []
    for index in od:
        obj = od[index]
        if isinstance(obj, ODVariable):
            out.append(obj)
        else:
            out.extend(v for v in obj.values() if isinstance(v, ODVariable))
    return out


def seed_values(
    od: canopen.ObjectDictionary, spec: JointSpec, node_id: int, counts_per_rad: float
) -> dict[tuple[int, int], bytes]:
    """Raw values every entry starts from (and returns to on NMT reset).

    Commissioning from the JointSpec (0x6075 rated current in mA, 0x6076 rated torque
    in mN·m, 0x6065 following error window = ``following_error_rad`` in counts), then
    seeds for entries the EDS leaves without a default: the node id as serial number,
    ``"simN"`` for strings, 0 for every other number. Vendor id, product code and revision
    (0x1018 sub 1..3) come from the EDS's [DeviceInfo] when it gives them (a device
    reports what its EDS declares, whatever placeholder its 0x1018 defaults hold). Identity
    objects have no made-up value: an EDS that
    gives 0x1000 no default, or 0x1018 sub 1..3 neither a default nor a [DeviceInfo]
    number, is refused (the simulation would otherwise report a "drive" that is not one).
    """
    info = od.device_information
    identity = {(0x1018, 1): info.vendor_number, (0x1018, 2): info.product_number,
                (0x1018, 3): info.revision_number}

    def milli(x: float | None) -> int | None:
        return None if x is None else round(x * 1000)

    window = min(round(abs(spec.following_error_rad) * counts_per_rad), 0xFFFFFFFE)
    commission = {
        (0x6075, 0): milli(spec.rated_current_a),
        (0x6076, 0): milli(spec.rated_torque_nm),
        (0x6065, 0): window,
    }
    seeds: dict[tuple[int, int], bytes] = {}
    for var in variables(od):
        key = (var.index, var.subindex)
        value = commission.get(key)
        if key in identity and identity[key] is not None:
            value = identity[key]  # a device reports what its [DeviceInfo] declares
        if value is None and var.value is None and var.default is None:
            if key == (0x1018, 4):
                value = node_id
            elif key == (0x1000, 0) or (key in identity and identity[key] is None):
                raise ConfigurationError(
                    f"the EDS of simulated drive {node_id} gives 0x{key[0]:04X}:{key[1]} "
                    f"({var.name}) no default value, and a simulated drive must not make up "
                    "its identity: give it a DefaultValue (or [DeviceInfo] number).",
                    node_id=node_id)
            elif var.data_type in _STRINGS:
                seeds[key] = f"sim{node_id}".encode()
                continue
            else:
                value = 0
        if value is not None and var.data_type in ODVariable.STRUCT_TYPES:
            seeds[key] = var.encode_raw(value)
    return seeds
