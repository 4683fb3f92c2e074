"""The cell configuration: one TOML file -> frozen dataclasses.

File layout (see ``fixtures/rh06/cell.toml``)::

    [robot]  urdf = "rh06.urdf"
    [bus]    interface, channel, bitrate, [bus.options] (passed to python-can)
    [cell]   rate_hz, eds, heartbeat_period_ms, heartbeat_timeout_ms, margin,
             approach_speed, rt_priority (0: no SCHED_FIFO), cpu_latency_us (absent: no
             CPU latency request, :mod:`drivers.realtime.cpu_latency`),
             sync_producer ("loop": the SYNC loop sends each SYNC, the default; "bus":
             python-can's periodic sender does, the loop follows the echoes, see
             :mod:`drivers.cycle.producer`)
    [supervision] master_node_id, master_heartbeat_ms, consumer_time_ms,
             abort_connection_option, quick_stop_option, rpdo_timeout_ms,
             allow_unwatched, emcy_stop_mask (all optional; see
             :class:`drivers.cell.supervision.SupervisionSpec`)
    [[joints]] one table per drive, in joint order (see :data:`_JOINT_KEYS`; the
             simulated drive's ``servo_*`` gains: :mod:`daq.config_sim`)
    [sim]    the simulated cell: preset, plant rate, effects (:mod:`daq.config_sim`)

``rate_hz`` must fit on the bus: above :func:`daq.busload.bus_load`'s ``max_rate_hz`` for
the configured bitrate (worst-case bit stuffing) it is refused, except on the ``virtual``
interface, whose bitrate is nominal.

Relative paths resolve against the folder of the configuration file.

Precedence (the one settings layer, :mod:`ident.kit.settings`): ``overrides`` (command-line
flags), then the environment, then the
file, then (for ``bus.interface``, ``bus.channel`` and ``bus.bitrate`` only) python-can's
own configuration: ``can.rc``, ``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` /
``CAN_CONFIG``, ``~/.canrc`` and the other files of :func:`can.util.load_config` (read
from ``os.environ``, not ``env``). ``bus.interface`` is any name python-can has (its
plugins too) or dynid adds (:func:`drivers.bus.names`). Environment variables
(all optional):

=============================  ===============================
``DYNID_CONFIG``               path of the configuration file
``DYNID_BUS_INTERFACE``        ``bus.interface``
``DYNID_BUS_CHANNEL``          ``bus.channel``
``DYNID_BUS_BITRATE``          ``bus.bitrate`` (bit/s)
``DYNID_RATE_HZ``              ``cell.rate_hz`` (Hz)
``DYNID_MARGIN``               ``cell.margin`` (fraction)
``DYNID_APPROACH_SPEED``       ``cell.approach_speed`` (fraction)
``DYNID_HEARTBEAT_PERIOD_MS``  ``cell.heartbeat_period_ms``
``DYNID_HEARTBEAT_TIMEOUT_MS`` ``cell.heartbeat_timeout_ms``
``DYNID_EDS``                  ``cell.eds``
``DYNID_SYNC_PRODUCER``        ``cell.sync_producer`` (``loop`` | ``bus``)
``DYNID_URDF``                 ``robot.urdf``
``DYNID_SIM_PRESET``           ``sim.preset`` (``ideal`` | ``realistic``)
=============================  ===============================

``overrides`` uses the same dotted keys (``{"bus.channel": "can1"}``); values may be
strings (as from the environment) or already typed.

Every bad value raises :class:`daq.errors.ConfigError` with one sentence naming
the file and the key.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daq.busload import bus_load
from daq.config_reader import TableReader
from daq.config_sim import SERVO_KEYS, servo_gains, sim_spec
from daq.errors import ConfigError
from drivers.bus import check_name, python_can_config
from drivers.cell.supervision import SupervisionSpec
from drivers.cycle.producer import SyncProducer
from drivers.errors import ConfigurationError
from drivers.spec import BusSpec, JointSpec, SimSpec
from dynid_fixtures import cell_dir
from ident.kit.settings import overrides as settings_overrides
from ident.kit.settings import read_toml

__all__ = [
    "DEFAULT_CONFIG",
    "ENV_VARS",
    "CellConfig",
    "load_config",
]

DEFAULT_CONFIG = cell_dir() / "cell.toml"

#: environment variable -> dotted configuration key
ENV_VARS: dict[str, str] = {
    "DYNID_BUS_INTERFACE": "bus.interface",
    "DYNID_BUS_CHANNEL": "bus.channel",
    "DYNID_BUS_BITRATE": "bus.bitrate",
    "DYNID_RATE_HZ": "cell.rate_hz",
    "DYNID_MARGIN": "cell.margin",
    "DYNID_APPROACH_SPEED": "cell.approach_speed",
    "DYNID_HEARTBEAT_PERIOD_MS": "cell.heartbeat_period_ms",
    "DYNID_HEARTBEAT_TIMEOUT_MS": "cell.heartbeat_timeout_ms",
    "DYNID_EDS": "cell.eds",
    "DYNID_SYNC_PRODUCER": "cell.sync_producer",
    "DYNID_URDF": "robot.urdf",
    "DYNID_SIM_PRESET": "sim.preset",
}

_TORQUE_SOURCES = ("auto", "current", "torque")


@dataclass(frozen=True)
class CellConfig:
    """Everything ``daq record`` needs to know about one cell.

    ``rate_hz`` in Hz; heartbeat times in ms; ``margin`` and ``approach_speed`` are
    fractions (0..1) of the joint limits. ``joints`` are in joint (model) order.
    """

    path: Path
    robot_urdf: Path
    bus: BusSpec
    rate_hz: float
    eds: Path
    heartbeat_period_ms: int
    heartbeat_timeout_ms: int
    margin: float
    approach_speed: float
    joints: tuple[JointSpec, ...]
    supervision: SupervisionSpec = field(default_factory=SupervisionSpec)
    rt_priority: int = 0  # SCHED_FIFO priority of the SYNC loop (0: unchanged)
    #: the most a CPU may take to wake while the SYNC loop runs, us (None: no request)
    cpu_latency_us: int | None = None
    #: who sends the SYNC: "loop" or "bus" (:class:`drivers.cycle.producer.SyncProducer`)
    sync_producer: str = "loop"
    #: the simulated cell's preset, plant rate and effects (``[sim]``)
    sim: SimSpec = field(default_factory=SimSpec)

    @property
    def folder(self) -> Path:
        """Folder of the configuration file (trajectory names resolve here)."""
        return self.path.parent

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    def eds_for(self, joint: JointSpec) -> Path:
        """Object dictionary of one drive: its own, or the cell's default."""
        return joint.eds if joint.eds is not None else self.eds


_TOP_KEYS = ("robot", "bus", "cell", "supervision", "joints", "sim")
_SUPERVISION_KEYS = (
    "master_node_id",
    "master_heartbeat_ms",
    "consumer_time_ms",
    "abort_connection_option",
    "quick_stop_option",
    "rpdo_timeout_ms",
    "allow_unwatched",
    "emcy_stop_mask",
)
_ROBOT_KEYS = ("urdf",)
_BUS_KEYS = ("interface", "channel", "bitrate", "options")
_CELL_KEYS = (
    "rate_hz",
    "eds",
    "heartbeat_period_ms",
    "heartbeat_timeout_ms",
    "margin",
    "approach_speed",
    "rt_priority",
    "cpu_latency_us",
    "sync_producer",
)
_JOINT_KEYS = (
    "name",
    "node_id",
    "gear_ratio",
    "kt_nm_per_a",
    "efficiency",
    "counts_per_rev",
    "direction",
    "offset_counts",
    "rated_torque_nm",
    "rated_current_a",
    "ddq_max_deg_s2",
    "following_error_rad",
    "torque_source",
    "eds",
    "quick_stop_decel_deg_s2",
    "vendor_id",
    "product_code",
    "revision_number",
    "serial_number",
    "dcf",
    *SERVO_KEYS,
)


def _table(r: TableReader, name: str) -> Mapping[str, Any]:
    v = r.table.get(name, {})
    if not isinstance(v, Mapping):
        raise r.fail(name, "must be a table")
    return v


_PATH_KEYS = ("robot.urdf", "cell.eds")


def _apply(data: dict[str, Any], file: Path, key: str, value: Any, origin: str) -> None:
    """Put one dotted override into the parsed TOML tree.

    A relative path given by a flag or the environment is relative to the working
    folder (the file's own paths are relative to the file).
    """
    if key in _PATH_KEYS and isinstance(value, (str, os.PathLike)) and str(value):
        value = str(Path(value).expanduser().absolute())
    section, _, name = key.partition(".")
    if not name or section not in ("robot", "bus", "cell", "sim"):
        raise ConfigError(f"{file}: key '{key}' from {origin} is not a known setting.")
    tab = data.setdefault(section, {})
    if not isinstance(tab, dict):
        raise ConfigError(f"{file}: key '{section}' must be a table.")
    tab[name] = value


def _bus_spec(r: TableReader) -> BusSpec:
    """The ``[bus]`` table (flags and ``DYNID_*`` already in it); what it lacks of
    interface, channel and bitrate comes from python-can's own configuration
    (:func:`drivers.bus.python_can_config`), the bitrate else 1 Mbit/s."""
    given: dict[str, Any] = {}
    if not all(r.has(k) for k in ("interface", "channel", "bitrate")):
        try:
            found = python_can_config()
        except ConfigurationError as exc:
            if not r.has("interface"):
                raise ConfigError(f"{r.file}: key 'bus.interface' is missing and {exc}.") from exc
            found = {}
        given = {k: found[k] for k in ("interface", "channel", "bitrate")
                 if found.get(k) not in (None, "")}
        if "channel" in given:
            given["channel"] = str(given["channel"])  # python-can casts "0" to 0
    bus_r = TableReader(r.file, "bus", {**given, **r.table})
    for key in ("interface", "channel"):
        if not bus_r.has(key):
            raise bus_r.fail(key, "is missing (not in the file, the environment, the flags "
                                  "nor python-can's configuration)")
    try:
        interface = check_name(bus_r.string("interface"))
    except ConfigurationError as exc:
        raise bus_r.fail("interface", f"is wrong: {exc}") from exc
    return BusSpec(
        interface=interface,
        channel=bus_r.string("channel"),
        bitrate=bus_r.integer("bitrate", 1_000_000, minimum=1),
        options=dict(_table(bus_r, "options")),
    )


def _resolve_path(path: str | os.PathLike[str] | None, env: Mapping[str, str]) -> Path:
    if path is not None:
        return Path(path)
    if env.get("DYNID_CONFIG"):
        return Path(env["DYNID_CONFIG"])
    return DEFAULT_CONFIG


def load_config(
    path: str | os.PathLike[str] | None = None,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> CellConfig:
    """Load and check a cell configuration.

    ``path``: the TOML file (default: ``$DYNID_CONFIG``, else ``fixtures/rh06/cell.toml``).
    ``env``: environment to read ``DYNID_*`` from (default ``os.environ``).
    ``overrides``: dotted keys from command-line flags; ``None`` values are ignored.
    """
    env = os.environ if env is None else env
    file = _resolve_path(path, env).expanduser()
    data = read_toml(file, "configuration file", ConfigError)
    file = file.resolve()
    base = file.parent

    for o in settings_overrides(ENV_VARS, env, overrides, error=ConfigError):
        _apply(data, file, o.key, o.value, o.origin)

    top = TableReader(file, "", data)
    top.unknown(_TOP_KEYS)

    robot = TableReader(file, "robot", _table(top, "robot"))
    robot.unknown(_ROBOT_KEYS)
    urdf = robot.path("urdf", base)

    bus_r = TableReader(file, "bus", _table(top, "bus"))
    bus_r.unknown(_BUS_KEYS)
    bus = _bus_spec(bus_r)

    cell = TableReader(file, "cell", _table(top, "cell"))
    cell.unknown(_CELL_KEYS)
    rate_hz = cell.number("rate_hz", positive=True)
    eds = cell.path("eds", base)
    hb_period = cell.integer("heartbeat_period_ms", minimum=1)
    hb_timeout = cell.integer("heartbeat_timeout_ms", minimum=1)
    if hb_timeout <= hb_period:
        raise cell.fail(
            "heartbeat_timeout_ms",
            f"must be longer than heartbeat_period_ms ({hb_timeout} <= {hb_period})",
        )
    margin = cell.number("margin", 0.05, nonneg=True)
    if margin >= 0.5:
        raise cell.fail("margin", f"must be below 0.5, not {margin}")
    approach = cell.number("approach_speed", 0.1, positive=True, at_most=1.0)
    rt_priority = cell.integer("rt_priority", 0, minimum=0)
    if rt_priority > 99:
        raise cell.fail("rt_priority", f"must be 0..99 (SCHED_FIFO), not {rt_priority}")
    cpu_latency_us = cell.integer("cpu_latency_us", minimum=0) if cell.has("cpu_latency_us") \
        else None
    producer = cell.string("sync_producer", "loop")
    try:
        producer = SyncProducer.parse(producer).label
    except ConfigurationError:
        raise cell.fail("sync_producer", f"must be 'loop' or 'bus', not {producer!r}") from None

    raw_joints = data.get("joints")
    if not isinstance(raw_joints, list) or not raw_joints:
        raise ConfigError(f"{file}: key 'joints' must hold at least one [[joints]] table.")
    joints: list[JointSpec] = []
    seen_ids: dict[int, str] = {}
    seen_names: set[str] = set()
    for i, tab in enumerate(raw_joints):
        if not isinstance(tab, Mapping):
            raise ConfigError(f"{file}: key 'joints[{i}]' must be a table.")
        j = TableReader(file, f"joints[{i}]", tab)
        j.unknown(_JOINT_KEYS)
        name = j.string("name")
        if name in seen_names:
            raise j.fail("name", f"repeats joint name {name!r}")
        seen_names.add(name)
        node_id = j.integer("node_id", minimum=1)
        if node_id > 127:
            raise j.fail("node_id", f"must be a CANopen node id 1..127, not {node_id}")
        if node_id in seen_ids:
            raise j.fail("node_id", f"repeats node id {node_id} of joint {seen_ids[node_id]!r}")
        seen_ids[node_id] = name
        direction = j.integer("direction", 1)
        if direction not in (1, -1):
            raise j.fail("direction", f"must be +1 or -1, not {direction}")
        ddq_deg = j.optional_number("ddq_max_deg_s2", positive=True)
        qs_deg = j.optional_number("quick_stop_decel_deg_s2", positive=True)
        ident = {k: j.integer(k, minimum=0) if j.has(k) else None
                 for k in ("vendor_id", "product_code", "revision_number", "serial_number")}
        for k, v in ident.items():
            if v is not None and v > 0xFFFFFFFF:
                raise j.fail(k, f"must fit in 32 bits (0x1018), not {v}")
        src = j.string("torque_source", "auto")
        if src not in _TORQUE_SOURCES:
            raise j.fail("torque_source", f"must be one of {', '.join(_TORQUE_SOURCES)}")
        joints.append(
            JointSpec(
                name=name,
                node_id=node_id,
                gear_ratio=j.number("gear_ratio", positive=True),
                kt_nm_per_a=j.number("kt_nm_per_a", positive=True),
                counts_per_rev=j.integer("counts_per_rev", minimum=1),
                efficiency=j.number("efficiency", 1.0, positive=True, at_most=1.0),
                direction=direction,
                offset_counts=j.integer("offset_counts", 0),
                rated_torque_nm=j.optional_number("rated_torque_nm", positive=True),
                rated_current_a=j.optional_number("rated_current_a", positive=True),
                ddq_max=None if ddq_deg is None else math.radians(ddq_deg),
                following_error_rad=j.number("following_error_rad", 0.05, positive=True),
                torque_source=src,  # type: ignore[arg-type]
                eds=j.path("eds", base) if j.has("eds") else None,
                quick_stop_decel=None if qs_deg is None else math.radians(qs_deg),
                dcf=j.path("dcf", base) if j.has("dcf") else None,
                servo=servo_gains(j),
                **ident,
            )
        )

    sim = sim_spec(TableReader(file, "sim", _table(top, "sim")))

    sup_r = TableReader(file, "supervision", _table(top, "supervision"))
    sup_r.unknown(_SUPERVISION_KEYS)
    allow = sup_r.raw("allow_unwatched") if sup_r.has("allow_unwatched") else False
    if not isinstance(allow, bool):
        raise sup_r.fail("allow_unwatched", f"must be true or false, not {allow!r}")
    defaults = SupervisionSpec()
    try:
        supervision = SupervisionSpec(
            **{k: sup_r.integer(k, getattr(defaults, k), minimum=-0x8000)
               for k in _SUPERVISION_KEYS if k != "allow_unwatched"},
            allow_unwatched=allow,
        )
    except ConfigurationError as exc:
        raise ConfigError(f"{file}: [supervision]: {exc}.") from exc
    if supervision.master_node_id in seen_ids:
        raise sup_r.fail("master_node_id", f"is also the node id of joint "
                         f"{seen_ids[supervision.master_node_id]!r}")

    if bus.interface != "virtual":
        # the latch frame is counted whether or not a drive turns out to have 0x1013: a
        # bus limit is checked against the layout's worst case
        load = bus_load(len(joints), rate_hz, bus.bitrate, heartbeat_period_ms=hb_period,
                        latch_bytes=4, master_heartbeat_ms=supervision.master_heartbeat_ms)
        if rate_hz > load.max_rate_hz:
            raise cell.fail(
                "rate_hz",
                f"is {rate_hz:g} Hz, but {len(joints)} drives at {bus.bitrate} bit/s carry at "
                f"most {math.floor(load.max_rate_hz)} Hz (SYNC, one RPDO and one TPDO per drive "
                "and the latch frame, heartbeats, worst-case bit stuffing)")

    return CellConfig(
        path=file,
        robot_urdf=urdf,
        bus=bus,
        rate_hz=rate_hz,
        eds=eds,
        heartbeat_period_ms=hb_period,
        heartbeat_timeout_ms=hb_timeout,
        margin=margin,
        approach_speed=approach,
        joints=tuple(joints),
        supervision=supervision,
        rt_priority=rt_priority,
        cpu_latency_us=cpu_latency_us,
        sync_producer=producer,
        sim=sim,
    )
