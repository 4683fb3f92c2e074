"""The rules of a session file (``dynid.session/1``) that both readers apply.

:func:`ident.session.files.read_session` (whole arrays) and
:func:`ident.session.stream.open_session` (streamed) import them from here, so
neither reader imports the other's internals: the format name and metadata key, the
metadata checks, the limit tolerances, the minimum sample count, the column checks and
the :class:`Batch` both hand on. ``ident.session.files`` re-exports the public names.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ident.errors import ModelError, SessionError

if TYPE_CHECKING:
    from ident.model.robot import RobotModel

__all__ = [
    "BATCH_ROWS",
    "LIMIT_TOLERANCE_M",
    "LIMIT_TOLERANCE_RAD",
    "META_KEY",
    "SESSION_FORMAT",
    "Batch",
    "check_column_kind",
    "check_meta",
    "first_bad_row",
    "meta_from_schema",
    "min_samples",
    "parquet_file",
    "prismatic_joints",
    "read_meta",
    "robot_for_session",
    "session_joint_names",
    "sha256_file",
]

SESSION_FORMAT = "dynid.session/1"
META_KEY = b"dynid"

#: Positions may leave the model's limits by this much (rad, 2°) before a file is rejected:
#: encoders overshoot a little at a limit, degrees or a wrong offset overshoot by far more.
LIMIT_TOLERANCE_RAD = math.radians(2.0)
#: The same for prismatic joints (m).
LIMIT_TOLERANCE_M = 0.005
#: Rows per :class:`Batch` that readers hand on (a row group is split into these).
BATCH_ROWS = 8192



def min_samples(n_joints: int) -> int:
    """Fewest valid samples a session must hold to identify the base parameters.

    Each sample gives ``n`` equations and there are at most ``13·n`` base parameters,
    so ``13·n / n`` samples are the algebraic minimum; we ask for as many samples as
    there are full parameters (``13·n``) and never fewer than 100 so that filtering
    and differentiation have data to work on.
    """
    return max(13 * n_joints, 100)


def sha256_file(path: Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def parquet_file(path: Path) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        raise SessionError(f"{path}: no such session file.")
    try:
        return pq.ParquetFile(path)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise SessionError(f"{path}: not a Parquet file ({exc}).") from exc


def meta_from_schema(path: Path, schema: Any) -> dict[str, Any] | None:
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        return None
    try:
        meta = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SessionError(
            f"{path}: the 'dynid' metadata is not valid JSON ({exc.__class__.__name__}: {exc})."
        ) from exc
    check_meta(path, meta)
    return dict(meta)


def check_meta(path: Path | str, meta: Any) -> None:
    if not isinstance(meta, dict):
        raise SessionError(f"{path}: the 'dynid' metadata is not a JSON object.")
    fmt = meta.get("format")
    if fmt != SESSION_FORMAT:
        raise SessionError(
            f"{path}: the 'dynid' metadata has format {fmt!r}, expected {SESSION_FORMAT!r}."
        )
    joints = meta.get("joints")
    if not isinstance(joints, list) or not joints:
        raise SessionError(f"{path}: the 'dynid' metadata has no 'joints' list.")
    names = []
    for k, j in enumerate(joints):
        if not isinstance(j, dict) or not isinstance(j.get("name"), str) or not j["name"]:
            raise SessionError(f"{path}: the 'dynid' metadata joints[{k}] has no 'name' string.")
        names.append(j["name"])
    if len(set(names)) != len(names):
        raise SessionError(f"{path}: the 'dynid' metadata names a joint twice ({names}).")


def read_meta(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The ``dynid`` metadata of a session (validated), or ``None`` when the file has none."""
    p = Path(path)
    return meta_from_schema(p, parquet_file(p).schema_arrow)


def session_joint_names(path: str | os.PathLike[str]) -> tuple[str, ...] | None:
    """Joint names the session's metadata declares, in column order, or ``None``."""
    meta = read_meta(path)
    if meta is None:
        return None
    return tuple(j["name"] for j in meta["joints"])


def robot_for_session(
    path: str | os.PathLike[str],
    urdf: str | os.PathLike[str] | None = None,
    joints: Sequence[str] | None = None,
    locked: Mapping[str, float] | None = None,
) -> RobotModel:
    """Load the robot model that fits a session: the joints its metadata names.

    ``joints`` overrides the metadata's names. Without either, the URDF's actuated
    joints are used in model order. ``locked``: position (rad, or m) of every model
    joint the session does not name; given (even empty), a session naming fewer joints
    than the model is refused unless each missing joint is locked here -- as
    ``SESSION_FORMAT.md`` asks and ``ident run``/``predict`` do (``--lock``). ``None``
    (a library convenience, e.g. :func:`read_session` without a model): the missing
    joints are locked at 0 clipped into their limits.
    """
    from ident.model.robot import load_robot

    names = tuple(joints) if joints is not None else session_joint_names(path)
    urdf_path = None if urdf is None else Path(urdf)
    try:
        full = load_robot(urdf_path)
        if names and len(names) > full.n:
            raise SessionError(
                f"{path}: the session has {len(names)} joints ({', '.join(names)}) but the "
                f"robot model {full.name!r} has {full.n} ({', '.join(full.joint_names)})."
            )
        if not names or tuple(names) == tuple(full.joint_names):
            if locked:
                raise ModelError(
                    f"--lock names {', '.join(sorted(locked))}, but the session records every "
                    "joint of the model."
                )
            return full
        if locked is not None and set(names) <= set(full.joint_names):  # (unknown names:
            # load_robot says which)
            missing = [j for j in full.joint_names if j not in names and j not in locked]
            if missing:
                example = " ".join(f"--lock {j}=<rad>" for j in missing)
                raise ModelError(
                    f"the session names {len(names)} of the {full.n} joints of "
                    f"{full.name!r}; {', '.join(missing)} not recorded: lock "
                    f"{'it' if len(missing) == 1 else 'them'} explicitly with {example} "
                    f"(Python: locked={{{', '.join(repr(j) + ': ...' for j in missing)}}})"
                )
        return load_robot(urdf_path, joints=list(names), locked_q=locked)
    except ModelError as exc:
        raise ModelError(f"{path}: the robot model does not fit this session: {exc}") from exc


def prismatic_joints(robot: RobotModel) -> list[bool]:
    """Per identified joint: is it prismatic (metres) rather than revolute (radians)?"""
    model = getattr(robot, "model", None)
    if model is None:
        return [False] * len(robot.joint_names)
    kinds = [model.joints[i].shortname() for i in range(1, model.njoints)]
    return ["Prismatic" in kd or kd.startswith("JointModelP") for kd in kinds]


def check_column_kind(path: Path, schema: Any, name: str) -> None:
    import pyarrow as pa

    typ = schema.field(name).type
    if pa.types.is_boolean(typ) or not (pa.types.is_floating(typ) or pa.types.is_integer(typ)):
        raise SessionError(f"{path}: column {name} is {typ}, not numeric.")


def first_bad_row(bad: np.ndarray) -> int:
    return int(np.flatnonzero(bad)[0])


@dataclass(frozen=True)
class Batch:
    """Consecutive rows of a session, in the robot model's joint order.

    ``start``: file row of the first row; ``t`` (B,) s; ``valid`` (B,) bool (``phase``
    applied); ``q``, ``tau`` (B, n) rad and N·m and ``dq`` (B, n) rad/s, each ``None``
    when only times were asked for (``dq`` also when the file has none).
    """

    start: int
    t: np.ndarray
    valid: np.ndarray
    q: np.ndarray | None
    tau: np.ndarray | None
    dq: np.ndarray | None
