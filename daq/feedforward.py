"""Torque feed-forward from an identified model: checked, planned for the whole stream, scaled.

Feed-forward is off unless a ``result.json`` is named (``daq record --feedforward FILE
[--method M]`` or ``[feedforward] result`` in the cell config). Then every RPDO1 carries,
next to the target position, CiA 402 0x60B2 torque offset: the identified model's joint
torque at the COMMANDED state (the planned ``q, dq, ddq`` of that setpoint, never the
measured one), in thousandths of the motor's rated torque, limited per joint to a
configured fraction of it.

Order of work, all before any motion:

1. :func:`load_feedforward` (in planning, no bus): the result must be for this robot
   (joint count, joint names, URDF SHA-256) and, unless ``allow_inconsistent``, physically
   consistent (the result's own ``physically_consistent``, else
   :func:`ident.model.consistency.check_full` of its parameters); each drive's EDS must have a
   PDO-mappable 16-bit 0x60B2 (:func:`check_drives`); the 8-byte RPDO must fit on the bus
   at the rate (:func:`check_bus`, :mod:`daq.busload`). Each refusal is one sentence
   (:class:`daq.errors.InputError`, exit status 2).
2. :func:`plan_feedforward` (once the setpoint stream is known, after the approach is
   planned): ``model.tau`` over the whole stream in one vectorised call, scaled and
   clipped to int per-mille (:func:`permille_scale`), the joint-side torque of what is
   sent, and which cycles were clipped.
3. where a drive has a PDO-mappable 0x60B1 (and an RPDO2), the velocity offset: the
   commanded ``dq`` in increments per second (:func:`velocity_raw`); the drive's own
   position loop then no longer needs a following error to make the velocity.

The scale is the inverse of the torque path's (:func:`drivers.drive.torque.torque_raw_to_torque`):
``tau_joint = direction * gear_ratio * efficiency * rated_torque_nm * raw / 1000``.
Shapes: stacked ``(N, n)`` arrays, joint order of the cell; units rad, rad/s, rad/s², N·m.
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from daq.errors import ConfigError, InputError

__all__ = [
    "FF_COLUMNS",
    "FeedforwardPlan",
    "FeedforwardSettings",
    "LoadedFeedforward",
    "check_bus",
    "check_drives",
    "load_feedforward",
    "model_torque",
    "permille_scale",
    "plan_feedforward",
    "velocity_drives",
    "velocity_raw",
]

log = logging.getLogger(__name__)

#: session columns per joint i: ``tau_ff{i}`` (float64 N·m, joint side, the offset as sent)
#: and ``ff_clipped{i}`` (bool, that joint's offset sat at the limit in this cycle)
FF_COLUMNS = ("tau_ff", "ff_clipped")
#: the 0x60B2 offset is INTEGER16
RAW_MAX = 32767
#: highest limit fraction accepted (3x rated torque is more than any servo's peak)
MAX_LIMIT_FRACTION = 3.0


@dataclass(frozen=True)
class FeedforwardSettings:
    """Feed-forward of one recording (off when ``result`` is None).

    ``limit``: per joint, the most |offset| as a fraction of the motor rated torque (one
    value for every joint, or one per joint); ``allow_inconsistent``: accept a model the
    result calls physically inconsistent.
    """

    result: Path | None = None
    method: str | None = None
    limit: tuple[float, ...] = (1.0,)
    allow_inconsistent: bool = False

    @property
    def enabled(self) -> bool:
        return self.result is not None

    def limits(self, n: int) -> np.ndarray:
        """``(n,)`` limit fractions. :raises ConfigError: wrong count or value."""
        lim = np.asarray(self.limit, dtype=float).ravel()
        if lim.size == 1:
            lim = np.full(n, float(lim[0]))
        if lim.size != n:
            raise ConfigError(f"feedforward limit has {lim.size} values for {n} joints.")
        if not np.all(np.isfinite(lim) & (lim > 0) & (lim <= MAX_LIMIT_FRACTION)):
            raise ConfigError(f"feedforward limit must be in (0, {MAX_LIMIT_FRACTION:g}] of the "
                              f"rated torque, not {lim.tolist()}.")
        return lim


@dataclass(frozen=True)
class LoadedFeedforward:
    """A checked model and what the session says about where it came from."""

    model: Any  # ident.model.dynamic.DynamicModel
    source: dict[str, Any]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_feedforward(settings: FeedforwardSettings, robot: Any) -> LoadedFeedforward:
    """The model of ``settings.result`` for ``robot`` (a :class:`ident.model.robot.RobotModel` of
    the cell), checked (see the module docstring).

    :raises InputError: unreadable result, another robot, unknown method, inconsistent.
    """
    from ident.errors import DynidError
    from ident.model.consistency import check_full
    from ident.model.dynamic import DynamicModel
    from ident.result import read_result

    path = Path(settings.result) if settings.result is not None else None
    if path is None:
        raise InputError("feed-forward needs a result.json.")
    try:
        result = read_result(path)
    except DynidError as exc:
        raise InputError(f"--feedforward: {exc}") from exc
    rob = result.get("robot") or {}
    joints = list(rob.get("joints") or [])
    cell = list(robot.joint_names)
    if len(joints) != len(cell):
        raise InputError(f"{path}: the result is for {len(joints)} joints, the cell has "
                         f"{len(cell)}; refusing its feed-forward.")
    if joints != cell:
        raise InputError(f"{path}: the result's joints {joints} are not the cell's {cell}; "
                         "refusing its feed-forward.")
    sha = rob.get("urdf_sha256")
    if sha != robot.urdf_sha256:
        raise InputError(f"{path}: the result was identified on a URDF with SHA-256 "
                         f"{str(sha)[:12]}…, the cell's {robot.urdf_path.name} is "
                         f"{robot.urdf_sha256[:12]}…; refusing its feed-forward.")
    methods = result.get("methods") or {}
    if settings.method is not None and settings.method not in methods:
        raise InputError(f"{path}: no method {settings.method!r} (it has "
                         f"{', '.join(methods) or 'none'}).")
    try:
        model = DynamicModel.from_result(result, settings.method, robot=robot, path=path)
    except DynidError as exc:
        raise InputError(str(exc)) from exc
    consistent = model.physically_consistent
    problems: list[dict[str, Any]] = []
    if consistent is None:
        problems = check_full(model.joint_names, model.friction, model.parameters)
        consistent = not problems
    if not consistent and not settings.allow_inconsistent:
        what = ", ".join(f"{p['joint']}: {p['what']}" for p in problems[:3]) or \
            "the result says so"
        raise InputError(f"{path}: method {model.method!r} is not physically consistent "
                         f"({what}); refusing its feed-forward (allow it explicitly with "
                         "--ff-allow-inconsistent).")
    source = {
        "result": str(path.resolve()),
        "result_sha256": _sha256(path),
        "method": model.method,
        "urdf_sha256": robot.urdf_sha256,
        "joint_names": cell,
        "physically_consistent": bool(consistent),
        "allow_inconsistent": bool(settings.allow_inconsistent),
    }
    return LoadedFeedforward(model=model, source=source)


@cache
def _od(eds: Path) -> Any:
    import canopen

    return canopen.import_od(str(eds))


def check_drives(cfg: Any) -> None:
    """Every drive's EDS has a PDO-mappable 16-bit 0x60B2 (bus-free; the drive itself is
    checked again when its RPDO is mapped). :raises InputError: one that has not."""
    from drivers.drive.pdo import has_torque_offset

    for j in cfg.joints:
        eds = Path(cfg.eds_for(j))
        try:
            od = _od(eds)
        except Exception as exc:  # canopen raises anything on a broken EDS
            raise InputError(f"{eds}: cannot read the EDS ({exc}).") from exc
        if not has_torque_offset(od):
            raise InputError(f"{eds}: drive {j.node_id} ({j.name}) has no PDO-mappable 16-bit "
                             "0x60B2 torque offset; feed-forward cannot reach it.")


def velocity_drives(cfg: Any) -> list[bool]:
    """Per joint: whether its EDS lets the velocity offset 0x60B1 travel in RPDO2."""
    from drivers.drive.pdo import has_velocity_offset

    return [has_velocity_offset(_od(Path(cfg.eds_for(j)))) for j in cfg.joints]


def check_bus(cfg: Any) -> None:
    """The 8-byte RPDO (target, controlword, 0x60B2), and a 4-byte RPDO2 (0x60B1) per drive
    that has a velocity offset, fit on the bus at ``cfg.rate_hz`` (worst-case stuffing; not
    checked on ``virtual``, whose bitrate is nominal). :raises InputError: they do not."""
    from daq.busload import bus_load

    if cfg.bus.interface == "virtual":
        return
    n = len(cfg.joints)
    extra = [4] * sum(velocity_drives(cfg))
    load = bus_load(n, cfg.rate_hz, cfg.bus.bitrate, rpdo_bytes=8,
                    heartbeat_period_ms=cfg.heartbeat_period_ms, latch_bytes=4,
                    master_heartbeat_ms=cfg.supervision.master_heartbeat_ms,
                    extra_frames=extra)
    if cfg.rate_hz > load.max_rate_hz:
        rpdo2 = f" and adds {len(extra)} RPDO2 with 0x60B1" if extra else ""
        raise InputError(
            f"feed-forward widens each RPDO to 8 bytes{rpdo2}, and {n} drives at "
            f"{cfg.bus.bitrate} bit/s then carry at most {math.floor(load.max_rate_hz)} Hz, "
            f"not {cfg.rate_hz:g} Hz; lower the rate or record without feed-forward.")


def velocity_raw(dq: np.ndarray, joints: Sequence[Any], mapped: Sequence[bool]
                 ) -> np.ndarray:
    """0x60B1 of a stream, ``(N, n)`` int64 increments per second: ``direction * dq *
    counts_per_rev * gear_ratio / 2 pi`` for the ``mapped`` joints (position units are
    encoder increments, :mod:`drivers.drive.units`), 0 elsewhere; ``dq`` (N, n) rad/s commanded."""
    per_rad = np.array([j.direction * j.counts_per_rev * j.gear_ratio / (2 * math.pi)
                        for j in joints])
    raw = np.rint(np.asarray(dq, float) * per_rad) * np.asarray(mapped, bool)
    return np.clip(raw, -(2**31), 2**31 - 1).astype(np.int64)


def permille_scale(joints: Sequence[Any]) -> np.ndarray:
    """``(n,)`` joint-side N·m of one unit of 0x60B2 (a thousandth of the rated torque):
    ``direction * gear_ratio * efficiency * rated_torque_nm / 1000``.
    :raises InputError: a joint without a rated torque."""
    out = np.empty(len(joints))
    for i, j in enumerate(joints):
        if not j.rated_torque_nm:
            raise InputError(f"joint {j.name!r} has no rated torque (rated_torque_nm or the "
                             "drive's 0x6076), which 0x60B2 is scaled by.")
        out[i] = j.direction * j.gear_ratio * j.efficiency * j.rated_torque_nm / 1000.0
    return out


@dataclass(frozen=True)
class FeedforwardPlan:
    """The feed-forward of one setpoint stream (row i goes with setpoint i).

    ``tau_model`` (N, n) N·m: the model at the commanded state; ``raw`` (N, n) int32:
    0x60B2 as sent (per-mille of rated torque, clipped); ``tau_ff`` (N, n) N·m: the joint
    torque ``raw`` stands for; ``clipped`` (N, n) bool; ``limit_permille`` (n,) int,
    ``limit_nm`` (n,) N·m (joint side, magnitude).
    """

    tau_model: np.ndarray
    raw: np.ndarray
    tau_ff: np.ndarray
    clipped: np.ndarray
    limit_permille: np.ndarray
    limit_nm: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The session's ``feedforward`` counts: limits and clipped cycles per joint."""
        return {
            "limit_permille": [int(v) for v in self.limit_permille],
            "limit_nm": [float(v) for v in self.limit_nm],
            "planned_cycles": int(self.raw.shape[0]),
            "clipped_cycles": [int(v) for v in self.clipped.sum(axis=0)],
        }


def model_torque(model: Any, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """``model.tau(q, dq, ddq)`` (N, n) N·m of a whole stream, in one call.
    :raises InputError: a non-finite torque."""
    tau = np.asarray(model.tau(q, dq, ddq), dtype=float)
    if not np.all(np.isfinite(tau)):
        raise InputError("the feed-forward model gives a non-finite torque on this trajectory.")
    return tau


def plan_feedforward(model: Any, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                     joints: Sequence[Any], limit_fraction: np.ndarray,
                     tau: np.ndarray | None = None) -> FeedforwardPlan:
    """The offsets of a whole stream, vectorised: ``model.tau(q, dq, ddq)`` (each (N, n);
    or ``tau`` when :func:`model_torque` gave it already), in per-mille of each joint's
    rated torque (:func:`permille_scale`), rounded, clipped at ``limit_fraction`` (n,)
    of it."""
    if tau is None:
        tau = model_torque(model, q, dq, ddq)
    scale = permille_scale(joints)
    limit = np.minimum(np.floor(1000.0 * np.asarray(limit_fraction, float) + 1e-9), RAW_MAX)
    want = np.rint(tau / scale)
    clipped = np.abs(want) > limit
    raw = np.clip(want, -limit, limit).astype(np.int32)
    return FeedforwardPlan(tau_model=tau, raw=raw, tau_ff=raw * scale, clipped=clipped,
                           limit_permille=limit.astype(np.int32),
                           limit_nm=np.abs(limit * scale))
