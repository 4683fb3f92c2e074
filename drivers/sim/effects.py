"""Switchable effects that make the simulated data unlike the identification model; presets.

:class:`Effects` switches each effect on or off and holds its size; :data:`PRESETS`
names two sets: ``ideal`` (every effect off: the plant is exactly the identification
model ``tau = Y P`` with Coulomb ``fc·sign(dq)``, viscous ``fv·dq`` and rotor inertia,
the current read with white Gaussian noise) and ``realistic`` (every effect on at the
size below). Sizes are typical of industrial servo axes with strain-wave / RV reducers;
they are engineering estimates, not GSK data.

=====================  ==========================================  ===========================
effect (field)         size (default)                              where it comes from
=====================  ==========================================  ===========================
``stribeck``           static friction 1.4·fc, Stribeck velocity   boundary lubrication in the
                       0.02 rad/s: ``fc + 0.4 fc exp(-(v/vs)²)``   reducer at low speed
``current_offset``     +0.5 % of the rated current on the reading  Hall sensor / ADC offset
                                                                   left after calibration
``coulomb_asymmetry``  fc·(1 + 0.12) moving +, fc·(1 - 0.12) −     preload and seal wear
                                                                   differ by direction
``ripple``             1 %, 0.6 %, 0.4 % of the rated joint torque reducer tooth / bearing
                       at 1, 2, 4 cycles per output revolution     ripple, eccentricity
``load_friction``      extra Coulomb 4 % of the transmitted torque reducer mesh losses grow
                                                                   with the load (efficiency)
``viscous_drift``      fv falls by 20 % with time constant 900 s   grease warms up during a
                                                                   run, viscosity drops
``coloured_noise``     the current noise is AR(1) with a 10 Hz     PWM ripple aliasing, sensor
                       corner (same standard deviation)            1/f noise, loop residual
``adc``                current read through a 12-bit ADC over      the drive's current ADC
                       ±3 x the rated current
``encoder``            loop and reading through the quantised      encoder resolution and
                       encoder, 0.5 count (std) noise              interpolation jitter
``cad_error``          true link masses and inertias 10-30 % off   the URDF is the CAD model;
                       the shipped URDF, centres of mass 1 cm      cables, hoses, grease,
                       shifted (seeded)                            castings are not in it
=====================  ==========================================  ===========================

A small wrist elasticity or backlash is NOT simulated (the wrist is rigid).

With ``cad_error`` the truth is ``true_params.toml`` on the URDF, then each body's mass
and inertia about its centre of mass scaled by a factor drawn from ±[10 %, 30 %] and its
centre of mass moved by ``cad_com_shift_m`` in a random direction (``cad_seed``): the
shipped URDF stays the a-priori model the identification starts from.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.sim.errors import SimError
from drivers.sim.truth import TrueParameters

__all__ = ["EFFECT_NAMES", "PRESETS", "Effects", "cad_truth", "preset"]

#: the switches of :class:`Effects`, in the order of the module docstring's table
EFFECT_NAMES: tuple[str, ...] = (
    "stribeck", "current_offset", "coulomb_asymmetry", "ripple", "load_friction",
    "viscous_drift", "coloured_noise", "adc", "encoder", "cad_error",
)  # fmt: skip


@dataclass(frozen=True)
class Effects:
    """Which effects the plant and its measurement chain have, and how large (module docstring).

    Fractions are plain numbers (0.12 = 12 %); velocities rad/s and torques N·m on the
    joint side; currents A on the motor side.
    """

    stribeck: bool = False
    stribeck_ratio: float = 1.4  #: static over Coulomb friction
    stribeck_velocity: float = 0.02  #: rad/s
    current_offset: bool = False
    current_offset_frac: float = 0.005  #: of the rated current
    coulomb_asymmetry: bool = False
    coulomb_asymmetry_frac: float = 0.12
    ripple: bool = False
    ripple_cycles: tuple[int, ...] = (1, 2, 4)  #: per output revolution
    ripple_frac: tuple[float, ...] = (0.010, 0.006, 0.004)  #: of the rated joint torque
    ripple_phase: tuple[float, ...] = (0.3, 1.9, 4.1)  #: rad
    load_friction: bool = False
    load_friction_frac: float = 0.04  #: of |transmitted torque|
    viscous_drift: bool = False
    viscous_drift_frac: float = 0.20
    viscous_drift_tau_s: float = 900.0
    coloured_noise: bool = False
    noise_corner_hz: float = 10.0
    adc: bool = False
    adc_bits: int = 12
    adc_full_scale: float = 3.0  #: ± this many rated currents
    encoder: bool = False
    encoder_noise_counts: float = 0.5
    cad_error: bool = False
    cad_scale_range: tuple[float, float] = (0.10, 0.30)
    cad_com_shift_m: float = 0.01
    cad_seed: int = 20

    def on(self) -> tuple[str, ...]:
        """The names of the effects switched on."""
        return tuple(n for n in EFFECT_NAMES if getattr(self, n))

    def with_switches(self, **switches: bool) -> Effects:
        """A copy with the named effects switched; unknown names raise :class:`SimError`."""
        bad = sorted(set(switches) - set(EFFECT_NAMES))
        if bad:
            raise SimError(f"no simulated effect {bad[0]!r} (known: {', '.join(EFFECT_NAMES)})")
        values: dict[str, Any] = {k: bool(v) for k, v in switches.items()}
        return dataclasses.replace(self, **values)

    def as_dict(self) -> dict[str, Any]:
        """Every field as JSON-ready values (tuples become lists)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


PRESETS: dict[str, Effects] = {
    "ideal": Effects(),
    "realistic": Effects().with_switches(**{n: True for n in EFFECT_NAMES}),
}


def preset(name: str) -> Effects:
    """The effects of preset ``name``; an unknown name raises :class:`SimError`."""
    try:
        return PRESETS[name]
    except KeyError:
        raise SimError(
            f"no simulation preset {name!r} (known: {', '.join(PRESETS)})"
        ) from None


def cad_truth(true: TrueParameters, effects: Effects) -> TrueParameters:
    """``true`` with the CAD error of ``effects`` applied (unchanged when it is off).

    Each body: mass and inertia about the centre of mass times ``1 ± s`` with ``s``
    uniform in ``cad_scale_range`` and a random sign; centre of mass moved by
    ``cad_com_shift_m`` along a random unit vector (joint frame). Seeded by ``cad_seed``.
    """
    if not effects.cad_error:
        return true
    import pinocchio as pin

    rng = np.random.default_rng(effects.cad_seed)
    lo, hi = effects.cad_scale_range
    dyn = []
    for row in true.dynamic:
        inertia = pin.Inertia.FromDynamicParameters(np.asarray(row, float))
        s = 1.0 + rng.choice((-1.0, 1.0)) * rng.uniform(lo, hi)
        u = rng.normal(size=3)
        shift = effects.cad_com_shift_m * u / np.linalg.norm(u)
        moved = pin.Inertia(inertia.mass * s, np.array(inertia.lever) + shift,
                            np.array(inertia.inertia) * s)
        dyn.append(moved.toDynamicParameters())
    return dataclasses.replace(true, dynamic=np.array(dyn))
