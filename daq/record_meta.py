"""The session metadata a recording knows before it moves (:func:`session_meta`), and
:func:`jsonable` for what goes into it and into the truth file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import ident
from daq.record_plan import Plan
from daq.session_writer import SESSION_FORMAT, robot_info, utc_now
from drivers.spec import BusSpec

__all__ = ["TOOL_VERSION", "jsonable", "session_meta", "sim_meta"]

TOOL_VERSION = ident.__version__


def jsonable(x: Any) -> Any:
    """``x`` with numpy values, paths and dataclasses turned into JSON types."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "__dataclass_fields__"):
        return {k: jsonable(getattr(x, k)) for k in x.__dataclass_fields__}
    return x


def session_meta(plan: Plan, bus: BusSpec) -> dict[str, Any]:
    """The session metadata known before the first cycle (SESSION_FORMAT): robot, joints
    and their torque chain from the config, rate, trajectory, bus, supervision."""
    cfg = plan.request.config
    traj = plan.trajectory
    return {
        "format": SESSION_FORMAT,
        "created": utc_now(),
        "tool_version": TOOL_VERSION,
        "robot": robot_info(cfg.robot_urdf),
        "joints": [
            {
                "name": j.name,
                "node_id": j.node_id,
                "gear_ratio": j.gear_ratio,
                "kt_nm_per_a": j.kt_nm_per_a,
                "efficiency": j.efficiency,
                "counts_per_rev": j.counts_per_rev,
                "direction": j.direction,
                "offset_counts": j.offset_counts,
            }
            for j in cfg.joints
        ],
        "rate_hz": cfg.rate_hz,
        "trajectory": {
            "kind": plan.traj_kind,
            "name": plan.request.traj,
            "file": plan.traj_file.name,
            "periods": plan.request.periods,
            "duration_s": float(traj.duration),
        },
        "bus": {"interface": bus.interface, "channel": bus.channel, "bitrate": bus.bitrate},
        "source": "daq",
        "config": str(cfg.path),
        "margin": cfg.margin,
        "supervision": jsonable(cfg.supervision),
        "simulated": plan.request.sim,
        "inject": list(plan.request.inject),
        **({"sim": {"preset": cfg.sim.preset}} if plan.request.sim else {}),
    }


def sim_meta(sim: Any) -> dict[str, Any]:
    """Session metadata ``sim`` of a simulated cell: what its physics says of itself
    (``preset``, ``effects_on``, ``effects``, ``plant_rate_hz``, ``integrator``, ``servo``)
    and ``truth`` (``parameter_order``, ``joints``: the true parameters it ran with)."""
    from drivers.sim.truth import CONTRACT_NAMES

    describe = getattr(sim.physics, "describe", None)
    out: dict[str, Any] = dict(jsonable(describe())) if callable(describe) else {}
    out["truth"] = {"parameter_order": list(CONTRACT_NAMES),
                    "joints": jsonable(sim.true_parameters())}
    return out
