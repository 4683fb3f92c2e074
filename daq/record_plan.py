"""The bus-free half of ``daq record``: what to record, checked before any bus opens.

:func:`prepare` loads the robot and the trajectory (a name resolves in the cell
config's folder), repeats it ``periods`` times, checks it against the cell's limits
with the configured margin, and refuses an output that exists (its journal included)
unless ``force`` -- all before anything is sent. :func:`build_stream` turns the
approach, the trajectory and the closing rest into one setpoint array.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from daq.config import CellConfig
from daq.errors import ConfigError, InputError
from daq.journal import Phase, journal_path
from daq.paths import check_record_paths

__all__ = [
    "Plan",
    "RecordRequest",
    "build_stream",
    "cell_limits",
    "check_existing_outputs",
    "prepare",
    "sim_rest_pose",
    "truth_path",
]

log = logging.getLogger(__name__)


def truth_path(out: str | os.PathLike[str]) -> Path:
    """``session.parquet`` -> ``session.parquet.truth.json`` (the simulator's truth)."""
    out = Path(out)
    return out.with_name(out.name + ".truth.json")


@dataclass(frozen=True)
class RecordRequest:
    """What to record. ``traj``: a name (resolved in the config's folder) or a path."""

    config: CellConfig
    traj: str
    out: Path
    sim: bool = False
    periods: int = 1
    candump: Path | None = None
    inject: tuple[str, ...] = ()
    force: bool = False
    #: seconds of rest at the end pose after the trajectory
    rest_s: float = 0.5
    progress: bool = False
    #: SimCell's initial pose (rad); ``None``: the simulator's default
    sim_q0: tuple[float, ...] | None = None
    sim_seed: int = 0


@dataclass(frozen=True)
class Plan:
    """Checked, bus-free part of a recording."""

    request: RecordRequest
    robot: Any  # ident.model.robot.RobotModel
    limits: Any  # daq.limits.JointLimits (hard limits, no margin)
    trajectory: Any  # daq.traj.base.Trajectory, repeated `periods` times
    traj_file: Path
    traj_kind: str  # kind of the trajectory file (before repeating)
    journal: Path
    truth: Path | None


# --------------------------------------------------------------------------- preparation


def check_existing_outputs(out: Path, journal: Path, *, force: bool) -> None:
    """Refuse an existing session (unless ``force``) and any existing journal (a journal
    is a recording too: even ``force`` never destroys unrecovered samples)."""
    from daq.journal import journal_in_use

    if journal.exists():
        if journal_in_use(journal):
            raise InputError(f"{journal}: another recorder is writing this recording now.")
        raise InputError(f"{journal}: an unrecovered journal exists; run 'daq recover' first.")
    if not force and out.exists():
        raise InputError(f"{out}: exists; refusing to overwrite a recording (use --force).")


def _ddq_limits(cfg: CellConfig) -> np.ndarray:
    missing = [j.name for j in cfg.joints if j.ddq_max is None]
    if missing:
        raise ConfigError(
            f"{cfg.path}: key 'ddq_max_deg_s2' is missing for {', '.join(missing)} "
            "(a URDF has no acceleration limits)."
        )
    return np.array([j.ddq_max for j in cfg.joints], dtype=float)


def _repeat(traj: Any, periods: int) -> Any:
    from daq.traj.quintic import concatenate

    if periods == 1:
        return traj
    return concatenate([traj] * periods)


def cell_limits(cfg: CellConfig) -> tuple[Any, Any]:
    """``(robot, limits)``: the config's URDF reduced to its joints, and the hard joint
    limits (positions and velocities from the URDF, accelerations from the config)."""
    from daq.limits import limits_for
    from ident.model.robot import load_robot

    robot = load_robot(cfg.robot_urdf, joints=list(cfg.joint_names))
    return robot, limits_for(robot, _ddq_limits(cfg))


def prepare(req: RecordRequest) -> Plan:
    """Everything that needs no bus: load, repeat, limit-check, refuse existing outputs.

    Raises an :class:`InputError` (``LimitViolation``, ``TrajectoryError``,
    ``ConfigError``, ``ModelError``) before anything is opened.
    """
    from daq.bounds import check_config_numbers, check_record_numbers, check_recording_work
    from daq.limits import check_trajectory
    from daq.traj.io import load_trajectory, resolve_trajectory_path

    cfg = req.config
    check_record_numbers(rate_hz=cfg.rate_hz, periods=req.periods, rest_s=req.rest_s)
    check_config_numbers(cfg)
    if req.inject:
        if not req.sim:
            raise InputError("--inject needs --sim: faults are injected into the simulated cell.")
        from drivers.sim.faults import parse_faults

        parse_faults(",".join(req.inject))  # a bad fault string is bad input, found now
    out = Path(req.out)
    journal = journal_path(out)
    truth = truth_path(out) if req.sim else None
    traj_file = resolve_trajectory_path(req.traj, cfg.folder)
    # every output against every input, folders and writability: before anything opens
    check_record_paths(cfg, traj_file, out, journal, truth, req.candump)
    check_existing_outputs(out, journal, force=req.force)
    robot, limits = cell_limits(cfg)
    traj = load_trajectory(req.traj, cfg.folder)
    if traj.n_joints != len(cfg.joints):
        raise InputError(
            f"{traj_file}: trajectory has {traj.n_joints} joints, the cell {len(cfg.joints)}."
        )
    kind = str(getattr(traj, "kind", "unknown"))
    check_recording_work(traj.duration, req.periods, req.rest_s, cfg.rate_hz)
    traj = _repeat(traj, req.periods)
    report = check_trajectory(traj, limits, margin=cfg.margin, rate_hz=cfg.rate_hz)
    try:
        report.raise_if_violated()
    except InputError as exc:
        raise type(exc)(f"{traj_file}: {exc}") from exc
    log.info("trajectory %s: %.2f s, limits OK\n%s", traj_file, traj.duration, report.table())
    return Plan(req, robot, limits, traj, traj_file, kind, journal, truth)


# --------------------------------------------------------------------------- setpoints


def build_stream(
    approach: Any, traj: Any, rest_s: float, rate_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """Setpoints (N, n) rad at ``k / rate_hz`` and their phases (N,) int8.

    approach (0 .. Ta), trajectory (Ta .. Ta+T), rest at the end pose (the rest).
    """
    from daq.traj.quintic import concatenate, rest

    parts = [approach, traj]
    if rest_s > 0:
        parts.append(rest(traj.end_pose, rest_s))
    whole = concatenate(parts)
    n_cycles = math.floor(whole.duration * rate_hz + 1e-9) + 1
    t = np.arange(n_cycles) / rate_hz
    q, _, _ = whole.sample(np.minimum(t, whole.duration))
    phase = np.full(n_cycles, Phase.REST, np.int8)
    phase[t < approach.duration + traj.duration] = Phase.TRAJECTORY
    phase[t < approach.duration] = Phase.APPROACH
    return np.ascontiguousarray(q), phase


def sim_rest_pose(limits: Any) -> np.ndarray:
    """Where a simulated robot starts (n,) rad: 0 where 0 is inside ``limits``, else the
    middle of the joint's range (RH06: joint 2 has no zero in its range)."""
    inside = (limits.q_min < 0.0) & (limits.q_max > 0.0)
    return np.where(inside, 0.0, 0.5 * (limits.q_min + limits.q_max))


