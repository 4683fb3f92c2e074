"""``daq sim fleet``: N simulated robots × M days of contract-valid sessions, with drifts.

Each robot gets its own true parameters, drawn around the cell's ``true_params.toml``
(the RH06's): every link's inertials scaled by one log-normal factor (mass, first
moments and inertia together, so the link stays physically consistent; ``INERTIA_SPREAD``),
rotor inertia and Coulomb / viscous friction by their own (``ROTOR_SPREAD``,
``FRICTION_SPREAD``). Events change a robot's truth from a stated day on:

- :class:`FrictionDrift`: Coulomb and viscous friction of one joint rise by ``per_day``
  (a fraction of their day-0 value) every day from ``day`` on (a reducer wearing);
- :class:`Payload`: a point mass of ``kg`` at ``offset_m`` in the last joint's frame from
  ``day`` on (a changed tool).

Sessions are made offline (:mod:`daq.offline_session`: pinocchio inverse dynamics,
friction and noise along the shipped trajectory, no bus; see there what that leaves
out), one Parquet file per robot, day and session under ``OUT/<serial>/``, with the
robot's identity in the metadata (``robot.serial``, ``robot.cell``) and ``created`` on
its day. ``OUT/fleet_truth.json`` records every robot's truth and its events.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from daq.errors import ConfigError

__all__ = [
    "FleetSpec",
    "FrictionDrift",
    "Payload",
    "demo_events",
    "parse_drift",
    "parse_payload",
    "robot_truth",
    "write_fleet",
]

#: log-normal spread (std of the log) of each link's inertial scale between robots
INERTIA_SPREAD = 0.02
#: ... of the reflected rotor inertia
ROTOR_SPREAD = 0.05
#: ... of Coulomb and viscous friction
FRICTION_SPREAD = 0.10
#: the first recording day of a simulated fleet (UTC midnight; sessions at 06:00 + k h)
EPOCH = _dt.datetime(2026, 1, 5, tzinfo=_dt.UTC)
#: ``ident fleet report``'s default baseline (sessions; one session a day by default)
BASELINE_DAYS = 5


@dataclass(frozen=True)
class FrictionDrift:
    """Friction (``fc`` and ``fv``) of ``joint`` on robot ``robot`` (1-based) rising by
    ``per_day`` of its day-0 value every day from ``day`` (0-based) on."""

    robot: int
    joint: str
    day: int
    per_day: float

    kind = "friction_drift"


@dataclass(frozen=True)
class Payload:
    """A point mass ``kg`` at ``offset_m`` (m, last joint's frame) on robot ``robot``
    (1-based) from ``day`` (0-based) on."""

    robot: int
    day: int
    kg: float
    offset_m: tuple[float, float, float] = (0.06, 0.0, 0.10)

    kind = "payload"


Event = FrictionDrift | Payload


@dataclass(frozen=True)
class FleetSpec:
    """What to simulate: ``robots`` × ``days`` × ``per_day`` sessions along ``traj``."""

    robots: int
    days: int
    per_day: int = 1
    seed: int = 0
    events: tuple[Event, ...] = field(default_factory=tuple)
    traj: str = "fourier5"
    rate_hz: float | None = None  # None: the cell's

    def __post_init__(self) -> None:
        for name in ("robots", "days", "per_day"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1 or v > 10000:
                raise ConfigError(f"--{name.replace('_', '-')} must be an integer 1..10000, "
                                  f"got {v!r}.")
        for ev in self.events:
            if not 1 <= ev.robot <= self.robots:
                raise ConfigError(f"{ev.kind} names robot {ev.robot}; the fleet has robots "
                                  f"1..{self.robots}.")
            if not 0 <= ev.day < self.days:
                raise ConfigError(f"{ev.kind} on robot {ev.robot} starts on day {ev.day}; the "
                                  f"fleet has days 0..{self.days - 1}.")


def demo_events(robots: int, days: int) -> tuple[Event, ...]:
    """The default events, after the report's default baseline (its first
    ``BASELINE_DAYS`` days): robot 2's joint 2 friction rising 3 %/day from
    ``max(BASELINE_DAYS + 1, days // 2)``, robot 3 carrying a 4 kg tool from
    ``max(BASELINE_DAYS + 2, 2 * days // 3)`` (as far as the fleet has those robots and
    days)."""
    out: list[Event] = []
    drift_day = max(BASELINE_DAYS + 1, days // 2)
    payload_day = max(BASELINE_DAYS + 2, (2 * days) // 3)
    if robots >= 2 and drift_day < days:
        out.append(FrictionDrift(robot=2, joint="joint2", day=drift_day, per_day=0.03))
    if robots >= 3 and payload_day < days:
        out.append(Payload(robot=3, day=payload_day, kg=4.0))
    return tuple(out)


def _fields(text: str, flag: str, n: int) -> list[str]:
    parts = text.split(":")
    if len(parts) != n or not all(parts):
        raise ConfigError(f"{flag} {text!r}: expected {n} fields separated by ':'.")
    return parts


def _int(text: str, flag: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ConfigError(f"{flag}: {what} must be an integer, got {text!r}.") from None


def _float(text: str, flag: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        raise ConfigError(f"{flag}: {what} must be a finite number, got {text!r}.")
    return v


def parse_drift(text: str) -> FrictionDrift:
    """``ROBOT:JOINT:DAY:PER_DAY`` (``2:joint2:10:0.03``)."""
    r, j, d, p = _fields(text, "--drift", 4)
    return FrictionDrift(_int(r, "--drift", "ROBOT"), j, _int(d, "--drift", "DAY"),
                         _float(p, "--drift", "PER_DAY"))


def parse_payload(text: str) -> Payload:
    """``ROBOT:DAY:KG`` (``3:12:4.0``)."""
    r, d, kg = _fields(text, "--payload", 3)
    return Payload(_int(r, "--payload", "ROBOT"), _int(d, "--payload", "DAY"),
                   _float(kg, "--payload", "KG"))


def robot_truth(nominal: Any, rng: np.random.Generator) -> Any:
    """A robot's own :class:`drivers.sim.truth.TrueParameters`, drawn around ``nominal``."""
    n = len(nominal.joint_names)
    scale = np.exp(rng.normal(0.0, INERTIA_SPREAD, n))
    return replace(
        nominal,
        dynamic=nominal.dynamic * scale[:, None],
        im=nominal.im * np.exp(rng.normal(0.0, ROTOR_SPREAD, n)),
        fc=nominal.fc * np.exp(rng.normal(0.0, FRICTION_SPREAD, n)),
        fv=nominal.fv * np.exp(rng.normal(0.0, FRICTION_SPREAD, n)),
    )


def truth_on_day(truth: Any, events: Sequence[Event], day: int) -> Any:
    """``truth`` with the ``events`` in force on ``day`` applied."""
    fc, fv, dyn = truth.fc.copy(), truth.fv.copy(), truth.dynamic.copy()
    for ev in events:
        if day < ev.day:
            continue
        if isinstance(ev, FrictionDrift):
            k = truth.joint_names.index(ev.joint)
            gain = 1.0 + ev.per_day * (day - ev.day + 1)
            fc[k] *= gain
            fv[k] *= gain
        else:  # a point mass on the last joint's body, inertia about its joint origin
            p = np.asarray(ev.offset_m, dtype=float)
            i_pt = ev.kg * (p @ p * np.eye(3) - np.outer(p, p))
            # pinocchio order: m, mx, my, mz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz
            dyn[-1] += np.array([ev.kg, *(ev.kg * p), i_pt[0, 0], i_pt[0, 1], i_pt[1, 1],
                                 i_pt[0, 2], i_pt[1, 2], i_pt[2, 2]])
    return replace(truth, fc=fc, fv=fv, dynamic=dyn)


def _event_record(ev: Event) -> dict[str, Any]:
    rec: dict[str, Any] = {"kind": ev.kind, **{k: getattr(ev, k) for k in
                                               ev.__dataclass_fields__}}
    if isinstance(ev, Payload):
        rec["offset_m"] = list(ev.offset_m)
    return rec


def write_fleet(spec: FleetSpec, config: Any, out: Path,
                progress: Any = None) -> list[Path]:
    """Write the fleet's sessions under ``out`` (see the module docstring); returns them.

    ``config``: the cell's :class:`daq.config.CellConfig` (URDF, joints, torque chain,
    rate, the folder holding ``true_params.toml`` and the trajectory).
    ``progress(done, total)`` is called after each session, if given.
    """
    import ident
    from daq.offline_session import OfflinePlant, session_frame
    from daq.record_meta import jsonable
    from daq.session_writer import robot_info
    from daq.sim_serve import true_params_path
    from daq.traj import load_trajectory
    from drivers.sim.truth import TrueParameters, current_noise
    from ident.kit.atomic import write_text_atomic
    from ident.session.files import write_session

    names = tuple(config.joint_names)
    for ev in spec.events:
        if isinstance(ev, FrictionDrift) and ev.joint not in names:
            raise ConfigError(f"--drift names joint {ev.joint!r}; the robot has "
                              f"{', '.join(names)}.")
    plant = OfflinePlant(config.robot_urdf, names)
    tp = true_params_path(config)
    nominal = TrueParameters.from_toml(tp, plant.model, names)
    gain = np.array([abs(j.gear_ratio * j.efficiency * j.kt_nm_per_a) for j in config.joints])
    noise_nm = current_noise(tp, names) * gain
    traj = load_trajectory(spec.traj, config.folder)
    rate = float(spec.rate_hz or config.rate_hz)
    traj_meta = {k: v for k, v in traj.to_dict().items() if not isinstance(v, list)}
    traj_meta.update(name=spec.traj, duration_s=float(traj.duration))
    robot = robot_info(config.robot_urdf)
    joints_meta = [{"name": j.name, "node_id": j.node_id, "gear_ratio": j.gear_ratio,
                    "kt_nm_per_a": j.kt_nm_per_a, "efficiency": j.efficiency}
                   for j in config.joints]
    out.mkdir(parents=True, exist_ok=True)
    master = np.random.default_rng(spec.seed)
    truths = [robot_truth(nominal, master) for _ in range(spec.robots)]
    record: dict[str, Any] = {"format": "dynid.fleet_truth/1", "seed": spec.seed,
                              "days": spec.days, "per_day": spec.per_day,
                              "trajectory": spec.traj, "rate_hz": rate,
                              "noise_nm": noise_nm.tolist(), "robots": []}
    written: list[Path] = []
    total = spec.robots * spec.days * spec.per_day
    for r in range(1, spec.robots + 1):
        serial = f"RH06-{r:04d}"
        events = [ev for ev in spec.events if ev.robot == r]
        record["robots"].append({"index": r, "serial": serial, "cell": f"cell-{r:02d}",
                                 "truth": truths[r - 1].as_dict(),
                                 "events": [_event_record(ev) for ev in events]})
        folder = out / serial
        folder.mkdir(exist_ok=True)
        for day in range(spec.days):
            true = truth_on_day(truths[r - 1], events, day)
            for k in range(spec.per_day):
                rng = np.random.default_rng([spec.seed, r, day, k])
                frame = session_frame(plant, true, traj, rate_hz=rate, noise_nm=noise_nm,
                                      rng=rng)
                when = EPOCH + _dt.timedelta(days=day, hours=6 + k)
                meta = {
                    "format": "dynid.session/1",
                    "created": when.strftime("%Y-%m-%dT%H:%M:%SZ"),
                    "tool_version": ident.__version__,
                    "robot": {**robot, "serial": serial, "cell": f"cell-{r:02d}"},
                    "joints": joints_meta,
                    "rate_hz": rate,
                    "trajectory": jsonable(traj_meta),
                    "source": "daq sim fleet (offline: no bus, no drive cascade, "
                              "nominal timing)",
                    "simulated": True,
                    "timing": {"t_source": "external", "period_s": 1.0 / rate},
                }
                path = folder / f"{serial}_d{day:03d}_{k}.parquet"
                write_session(path, frame, meta)
                written.append(path)
                if progress is not None:
                    progress(len(written), total)
    write_text_atomic(out / "fleet_truth.json",
                      json.dumps(jsonable(record), indent=1) + "\n")
    return written
