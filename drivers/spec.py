"""Plain, frozen descriptions of a bus and of one joint's drive.

``daq.config`` loads them from the cell's TOML; ``drivers`` and the simulated
cell consume them. Units are SI on the joint side unless the field name says
otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

TorqueSource = Literal["auto", "current", "torque"]


@dataclass(frozen=True)
class BusSpec:
    """Which CAN interface to open: a name from ``drivers.bus`` plus its settings."""

    interface: str = "virtual"
    channel: str = "dynid"
    bitrate: int = 1_000_000
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SimSpec:
    """How the simulated cell behaves (``[sim]`` of the cell config; only the simulator
    reads it): ``preset`` (``ideal`` | ``realistic``, :mod:`drivers.sim.effects`),
    ``plant_rate_hz`` (internal integration rate, >= 2 kHz), ``effects``: single
    effects switched on (True) or off (False) on top of the preset, ``(name, on)`` pairs.
    """

    preset: str = "ideal"
    plant_rate_hz: float = 2000.0
    effects: tuple[tuple[str, bool], ...] = ()


@dataclass(frozen=True)
class ServoGains:
    """One simulated drive's CiA 402 CSP cascade (:mod:`drivers.sim.cascade`), joint side.

    ``kp_per_s``: position loop gain Kv (1/s); at constant speed ``v`` the following
    error settles at ``v / kp_per_s``. ``vel_bw_hz``: velocity loop crossover (its
    proportional gain is ``2*pi*vel_bw_hz`` times the tuned inertia); ``vel_ti_ms``:
    its integral time; ``vel_filter_hz``: first-order filter on the velocity feedback.
    ``current_bw_hz``: current loop bandwidth (first-order lag); ``current_limit_a``:
    motor current limit (None: 3 x the rated current, no limit without one).
    ``inertia_kgm2``: the load inertia the velocity loop is tuned for, joint side
    (None: the plant's own at the start pose, as a drive's auto-tuning finds it).
    """

    kp_per_s: float = 50.0
    vel_bw_hz: float = 40.0
    vel_ti_ms: float = 20.0
    vel_filter_hz: float = 200.0
    current_bw_hz: float = 1000.0
    current_limit_a: float | None = None
    inertia_kgm2: float | None = None


@dataclass(frozen=True)
class JointSpec:
    """One joint's drive, encoder and torque model.

    ``tau_joint = direction * gear_ratio * efficiency * kt_nm_per_a * i`` (current path) or
    ``direction * gear_ratio * efficiency * rated_torque_nm * raw / 1000`` (torque path,
    CiA 402 0x6077 is in thousandths of the rated torque).
    Joint position:
    ``q = direction * 2*pi * (enc - offset_counts) / (counts_per_rev * gear_ratio)``.
    """

    name: str
    node_id: int
    gear_ratio: float
    kt_nm_per_a: float
    counts_per_rev: int
    efficiency: float = 1.0
    direction: int = 1
    offset_counts: int = 0
    rated_torque_nm: float | None = None
    rated_current_a: float | None = None
    ddq_max: float | None = None  # rad/s^2, joint side (URDF has none)
    following_error_rad: float = 0.05
    torque_source: TorqueSource = "auto"
    eds: Path | None = None  # per-drive object dictionary; None: the cell's default
    quick_stop_decel: float | None = None  # rad/s^2 joint side, 0x6085; None: ddq_max
    #: expected identity (0x1018 sub 1..4); None: not checked (the DCF's or EDS's may be)
    vendor_id: int | None = None
    product_code: int | None = None
    revision_number: int | None = None
    serial_number: int | None = None
    dcf: Path | None = None  # commissioning file: its ParameterValues are downloaded at start
    #: the simulated drive's control loops (only the simulator reads them)
    servo: ServoGains = field(default_factory=ServoGains)
