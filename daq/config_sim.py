"""The simulator's part of the cell configuration: ``[sim]`` and the ``servo_*`` joint keys.

``[sim]`` (optional; :class:`drivers.spec.SimSpec`)::

    [sim]
    preset = "ideal"          # or "realistic" (drivers.sim.effects); --sim-preset wins
    plant_rate_hz = 2000.0    # the plant's internal integration rate, >= 2000
    [sim.effects]             # single effects on (true) / off (false) over the preset
    ripple = false

Per ``[[joints]]`` table, the simulated drive's CSP cascade
(:class:`drivers.spec.ServoGains`, defaults there): ``servo_kp_per_s``,
``servo_vel_bw_hz``, ``servo_vel_ti_ms``, ``servo_vel_filter_hz``,
``servo_current_bw_hz``, ``servo_current_limit_a``, ``servo_inertia_kgm2``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from daq.config_reader import TableReader
from drivers.spec import ServoGains, SimSpec

__all__ = ["SERVO_KEYS", "SIM_KEYS", "servo_gains", "sim_spec"]

SIM_KEYS = ("preset", "plant_rate_hz", "effects")
#: joint key -> ServoGains field
SERVO_KEYS: dict[str, str] = {f"servo_{f.name}": f.name for f in dataclasses.fields(ServoGains)}
_OPTIONAL = ("current_limit_a", "inertia_kgm2")


def sim_spec(r: TableReader) -> SimSpec:
    """The ``[sim]`` table (flags and ``DYNID_SIM_PRESET`` already in it)."""
    from drivers.sim.effects import EFFECT_NAMES, PRESETS

    r.unknown(SIM_KEYS)
    name = r.string("preset", "ideal")
    if name not in PRESETS:
        raise r.fail("preset", f"must be one of {', '.join(PRESETS)}, not {name!r}")
    rate = r.number("plant_rate_hz", 2000.0, positive=True)
    if rate < 2000.0:
        raise r.fail("plant_rate_hz", f"must be at least 2000 Hz, not {rate:g}")
    raw = r.table.get("effects", {})
    if not isinstance(raw, Mapping):
        raise r.fail("effects", "must be a table of effect = true/false")
    switches: list[tuple[str, bool]] = []
    for k, v in raw.items():
        if k not in EFFECT_NAMES:
            raise r.fail(f"effects.{k}", f"is not a simulated effect ({', '.join(EFFECT_NAMES)})")
        if not isinstance(v, bool):
            raise r.fail(f"effects.{k}", f"must be true or false, not {v!r}")
        switches.append((str(k), v))
    return SimSpec(preset=name, plant_rate_hz=rate, effects=tuple(switches))


def servo_gains(j: TableReader) -> ServoGains:
    """The ``servo_*`` keys of one ``[[joints]]`` table over :class:`ServoGains`' defaults."""
    d = ServoGains()
    values: dict[str, Any] = {}
    for key, field in SERVO_KEYS.items():
        if not j.has(key):
            continue
        if field in _OPTIONAL:
            values[field] = j.optional_number(key, positive=True)
        else:
            values[field] = j.number(key, getattr(d, field), positive=True)
    return dataclasses.replace(d, **values)
