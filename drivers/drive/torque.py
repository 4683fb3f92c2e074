"""Drive current / torque readings -> joint-side torque.

CiA 402 units: 0x6078 current actual and 0x6077 torque actual are INTEGER16 in
thousandths of the motor rated current 0x6075 (UNSIGNED32, mA) and of the motor rated
torque 0x6076 (UNSIGNED32, mN·m). The joint torque models (see
:class:`drivers.spec.JointSpec`)::

    tau = direction * gear_ratio * efficiency * kt_nm_per_a * i              (current path)
    tau = direction * gear_ratio * efficiency * rated_torque_nm * raw / 1000  (torque path)

All functions take scalars or arrays and return float / float64 arrays.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from drivers.errors import ConfigurationError
from drivers.spec import JointSpec

__all__ = [
    "RATED_TOLERANCE",
    "clip_limit",
    "current_raw_to_amps",
    "current_to_torque",
    "reconcile_rated",
    "torque_chain",
    "torque_raw_to_torque",
]

#: Relative disagreement allowed between a drive's rated value and the configuration.
RATED_TOLERANCE = 0.05


def _out(x: np.ndarray) -> Any:
    return float(x) if x.ndim == 0 else x


def current_raw_to_amps(raw_permille: Any, rated_current_a: float) -> Any:
    """0x6078 reading (thousandths of rated current) -> motor current in A."""
    return _out(np.asarray(raw_permille, dtype=np.float64) / 1000.0 * float(rated_current_a))


def current_to_torque(i_amps: Any, spec: JointSpec) -> Any:
    """Motor current in A -> joint torque in N·m (``dir * N * eta * Kt * i``)."""
    k = spec.direction * spec.gear_ratio * spec.efficiency * spec.kt_nm_per_a
    return _out(k * np.asarray(i_amps, dtype=np.float64))


def torque_raw_to_torque(raw_permille: Any, spec: JointSpec) -> Any:
    """0x6077 reading (thousandths of rated torque) -> joint torque in N·m.

    Needs ``spec.rated_torque_nm``; :func:`reconcile_rated` fills it from the drive.
    """
    if spec.rated_torque_nm is None:
        raise ConfigurationError(
            f"joint {spec.name!r} has no rated torque, needed to scale 0x6077 torque actual",
            node_id=spec.node_id,
        )
    k = spec.direction * spec.gear_ratio * spec.efficiency * spec.rated_torque_nm / 1000.0
    return _out(k * np.asarray(raw_permille, dtype=np.float64))


def _check(name: str, configured: float | None, drive: float | None, spec: JointSpec,
           what: str, unit: str) -> float | None:
    if configured is None:
        return drive
    if drive is None:
        return configured
    if drive <= 0.0 or abs(drive - configured) > RATED_TOLERANCE * abs(configured):
        raise ConfigurationError(
            f"drive {spec.node_id} ({spec.name}) reports a {what} of {drive:g} {unit} "
            f"({name}) but the configuration says {configured:g} {unit} "
            f"(more than {RATED_TOLERANCE:.0%} apart)",
            node_id=spec.node_id,
        )
    return configured


def reconcile_rated(
    spec: JointSpec, rated_current_ma: int | None, rated_torque_mnm: int | None
) -> JointSpec:
    """Check the drive's 0x6075 (mA) / 0x6076 (mN·m) against ``spec``; fill what ``spec`` lacks.

    :raises ConfigurationError: a value present on both sides differs by more than
        :data:`RATED_TOLERANCE`.
    :returns: ``spec`` with ``rated_current_a`` / ``rated_torque_nm`` set wherever known.

    A drive reading 0 (many EDS defaults, e.g. maxon EPOS4's 0x6076) knows no value: it is
    taken as missing, never as a scale of 0 that would turn every reading into 0 N·m.
    """
    cur = None if not rated_current_ma else rated_current_ma / 1000.0
    tor = None if not rated_torque_mnm else rated_torque_mnm / 1000.0
    rc = _check("0x6075", spec.rated_current_a, cur, spec, "rated current", "A")
    rt = _check("0x6076", spec.rated_torque_nm, tor, spec, "rated torque", "N·m")
    return replace(spec, rated_current_a=rc, rated_torque_nm=rt)


#: INTEGER16's end: a reading of 0x6077 / 0x6078 cannot go beyond it
RAW_LIMIT = 32767


def clip_limit(joint: JointSpec, source: str, max_torque: int = 0, max_current: int = 0) -> int:
    """|raw| at which the reading of ``source`` (``"current"`` | ``"torque"``) clips, in
    thousandths of rated: the drive's max current 0x6073 (``max_current``) / max torque
    0x6072 (``max_torque``) where set (> 0), else INTEGER16's end. On the current path
    without 0x6073, 0x6072 converted through Kt and the rated values of ``joint``."""
    j = joint
    limit = RAW_LIMIT
    if source == "torque" and max_torque > 0:
        limit = max_torque
    elif source == "current":
        if max_current > 0:
            limit = max_current
        elif max_torque > 0 and j.rated_torque_nm and j.rated_current_a:
            limit = round(max_torque * j.rated_torque_nm / (j.kt_nm_per_a * j.rated_current_a))
    return int(min(limit, RAW_LIMIT))


def torque_chain(joint: JointSpec, source: str,
                 rated_from: dict[str, str | None]) -> dict[str, object]:
    """A joint's torque model (SESSION_FORMAT ``joints[*]``): ``torque_source``, the scale in
    use (``kt_nm_per_a`` on the current path, ``rated_torque_nm`` on the torque path),
    ``rated_current_a``, ``gear_ratio``, ``efficiency`` and ``values_from`` (``"config"`` or
    ``{"drive": "0x6075"}``). ``rated_from``: per rated value, ``"config"``,
    ``"drive:0x6075"`` / ``"drive:0x6076"`` or None (as
    :attr:`drivers.drive.cia402.Cia402Drive.rated_from`)."""
    j = joint
    out: dict[str, object] = {"torque_source": source, "gear_ratio": j.gear_ratio,
                              "efficiency": j.efficiency}
    origin: dict[str, object] = {"gear_ratio": "config", "efficiency": "config"}
    keys = ["rated_current_a"]
    if source == "current":
        out["kt_nm_per_a"], origin["kt_nm_per_a"] = j.kt_nm_per_a, "config"
    else:
        keys.append("rated_torque_nm")
    for key in keys:
        value, where = getattr(j, key), rated_from.get(key)
        if value is None or where is None:
            continue
        out[key] = value
        origin[key] = ({"drive": where.split(":", 1)[1]} if where.startswith("drive:")
                       else "config")
    out["values_from"] = origin
    return out
