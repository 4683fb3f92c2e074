"""Reading and writing session files (``dynid.session/1``, ``../shared/SESSION_FORMAT.md``).

:func:`read_session` applies every rule of the contract and raises
:class:`ident.errors.SessionError` with one sentence naming the file (and the
column and row where that applies). :func:`write_session` validates what it is
given and writes it atomically (temporary file in the same folder, fsync,
``os.replace``), so a crash never leaves a half-written session behind.

Only the columns ``ident`` needs are read (``t``, ``q{i}``, ``tau{i}``,
optional ``dq{i}`` and ``valid``), so extra logger columns cost no memory.

:func:`ident.session_stream.open_session` applies the same rules as a stream (one
column of one row group in memory at a time) and returns a
:class:`ident.session_stream.SessionFile` that reads the rows again in :class:`Batch`
blocks, so a long session never needs whole arrays; :func:`read_session` builds the
in-memory :class:`Session` from it for small callers.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ident.errors import ModelError, SessionError

if TYPE_CHECKING:
    import pandas as pd

    from ident.model import RobotModel

__all__ = [
    "LIMIT_TOLERANCE_M",
    "LIMIT_TOLERANCE_RAD",
    "SESSION_FORMAT",
    "Batch",
    "Session",
    "min_samples",
    "read_meta",
    "read_session",
    "robot_for_session",
    "session_joint_names",
    "sha256_file",
    "write_session",
]

log = logging.getLogger(__name__)

SESSION_FORMAT = "dynid.session/1"
META_KEY = b"dynid"

#: Positions may leave the model's limits by this much (rad, 2°) before a file is rejected:
#: encoders overshoot a little at a limit, degrees or a wrong offset overshoot by far more.
LIMIT_TOLERANCE_RAD = math.radians(2.0)
#: The same for prismatic joints (m).
LIMIT_TOLERANCE_M = 0.005
#: Rows per Parquet row group written by :func:`write_session` (readers decode one
#: row group at a time, so this bounds their memory).
ROW_GROUP_ROWS = 16384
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


@dataclass(frozen=True)
class Session:
    """One session, validated and mapped to the robot model's joints.

    Shapes: ``t`` (N,) s; ``q``, ``tau`` (N, n) rad and N·m; ``dq`` (N, n) rad/s or
    ``None`` when the file has no drive velocity; ``valid`` (N,) bool. Columns are in
    the robot model's joint order (``joint_names``). Rows with ``valid == False`` may
    hold NaN.
    """

    path: Path
    sha256: str
    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    dq: np.ndarray | None
    valid: np.ndarray
    joint_names: tuple[str, ...]
    meta: dict[str, Any]
    notes: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.q.shape[1])

    @property
    def samples(self) -> int:
        """Number of rows (valid or not)."""
        return int(self.t.shape[0])

    @property
    def duration_s(self) -> float:
        """Time between the first and the last sample (s)."""
        return float(self.t[-1] - self.t[0]) if self.samples else 0.0

    @property
    def has_dq(self) -> bool:
        """Does the session carry the drive's velocity?"""
        return self.dq is not None

    @property
    def valid_samples(self) -> int:
        """Number of valid rows."""
        return int(self.valid.sum())

    def batches(self, *, data: bool = True) -> Iterator[Batch]:
        """The rows in blocks of :data:`BATCH_ROWS` rows (views), as a file streams them."""
        for a in range(0, self.samples, BATCH_ROWS):
            s = slice(a, a + BATCH_ROWS)
            yield Batch(a, self.t[s], self.valid[s], self.q[s] if data else None,
                        self.tau[s] if data else None,
                        self.dq[s] if data and self.dq is not None else None)


def sha256_file(path: Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _parquet_file(path: Path) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        raise SessionError(f"{path}: no such session file.")
    try:
        return pq.ParquetFile(path)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise SessionError(f"{path}: not a Parquet file ({exc}).") from exc


def _meta_from_schema(path: Path, schema: Any) -> dict[str, Any] | None:
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        return None
    try:
        meta = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SessionError(
            f"{path}: the 'dynid' metadata is not valid JSON ({exc.__class__.__name__}: {exc})."
        ) from exc
    _check_meta(path, meta)
    return dict(meta)


def _check_meta(path: Path | str, meta: Any) -> None:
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
    return _meta_from_schema(p, _parquet_file(p).schema_arrow)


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
    from ident.model import load_robot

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


def _prismatic(robot: RobotModel) -> list[bool]:
    """Per identified joint: is it prismatic (metres) rather than revolute (radians)?"""
    model = getattr(robot, "model", None)
    if model is None:
        return [False] * len(robot.joint_names)
    kinds = [model.joints[i].shortname() for i in range(1, model.njoints)]
    return ["Prismatic" in kd or kd.startswith("JointModelP") for kd in kinds]


def _column_kind(path: Path, schema: Any, name: str) -> None:
    import pyarrow as pa

    typ = schema.field(name).type
    if pa.types.is_boolean(typ) or not (pa.types.is_floating(typ) or pa.types.is_integer(typ)):
        raise SessionError(f"{path}: column {name} is {typ}, not numeric.")


def _first_bad_row(bad: np.ndarray) -> int:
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


def read_session(
    path: str | os.PathLike[str],
    robot: RobotModel | None = None,
    *,
    joints: Sequence[str] | None = None,
    phase: str | None = None,
) -> Session:
    """Read and validate a session file against ``dynid.session/1`` and a robot model.

    ``phase``: keep only rows whose ``phase`` column (an extra column ``daq`` writes:
    ``approach``, ``trajectory``, ``rest``) equals this value; the others count as not
    valid. ``None`` (default) ignores the column, as the contract asks of readers.

    ``robot``: the model to check against (``None``: :func:`robot_for_session` with the
    default URDF). ``joints``: names of the session's joints in column order, overriding
    the metadata (for files from other sources without metadata). Session joint ``i``
    is mapped to the model joint of that name; columns of the returned
    :class:`Session` are in model order. Whole arrays: long sessions are better
    streamed with :func:`ident.session_stream.open_session`.

    Raises :class:`SessionError` (one sentence naming the file, column and row).
    """
    from ident.session_stream import open_session

    src = open_session(path, robot, joints=joints, phase=phase)
    n, rows = src.n, src.samples
    t = np.empty(rows)
    q = np.empty((rows, n))
    tau = np.empty((rows, n))
    dq = np.empty((rows, n)) if src.has_dq else None
    valid = np.empty(rows, dtype=bool)
    for b in src.batches():
        s = slice(b.start, b.start + b.t.shape[0])
        t[s], valid[s], q[s], tau[s] = b.t, b.valid, b.q, b.tau
        if dq is not None:
            dq[s] = b.dq
    return Session(
        path=src.path,
        sha256=src.sha256,
        t=t,
        q=q,
        tau=tau,
        dq=dq,
        valid=valid,
        joint_names=src.joint_names,
        meta=src.meta,
        notes=src.notes,
    )


def _check_frame(path: Path, frame: pd.DataFrame, n: int) -> None:
    import pandas as pd

    required = ["t"] + [f"q{i}" for i in range(1, n + 1)] + [f"tau{i}" for i in range(1, n + 1)]
    for c in required:
        if c not in frame.columns:
            raise SessionError(f"{path}: required column {c} is missing from the data to write.")
        if not pd.api.types.is_numeric_dtype(frame[c]) or pd.api.types.is_bool_dtype(frame[c]):
            raise SessionError(f"{path}: column {c} to write is {frame[c].dtype}, not numeric.")
    if "valid" in frame.columns:
        if not pd.api.types.is_bool_dtype(frame["valid"]):
            raise SessionError(
                f"{path}: column valid to write is {frame['valid'].dtype}, not bool."
            )
        valid = frame["valid"].to_numpy(dtype=bool)
    else:
        valid = np.ones(len(frame), dtype=bool)
    t = frame["t"].to_numpy(dtype=float)
    if not np.all(np.isfinite(t)):
        raise SessionError(f"{path}: column t to write row {_first_bad_row(~np.isfinite(t))} "
                           "is not finite.")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        row = _first_bad_row(np.diff(t) <= 0) + 1
        raise SessionError(f"{path}: column t to write is not strictly increasing at row {row}.")
    for c in required[1:]:
        bad = valid & ~np.isfinite(frame[c].to_numpy(dtype=float))
        if np.any(bad):
            raise SessionError(
                f"{path}: column {c} to write row {_first_bad_row(bad)} is not finite "
                "in a valid row."
            )


def write_session(
    path: str | os.PathLike[str], frame: pd.DataFrame, meta: Mapping[str, Any]
) -> None:
    """Write a contract-valid session file atomically.

    ``frame``: one row per sample with at least ``t``, ``q{i}``, ``tau{i}`` for the
    ``n = len(meta["joints"])`` joints (SI units, joint side); other contract columns
    (``dq{i}``, ``valid``, ``cycle`` ...) and extra columns are written as given.
    ``meta``: the ``dynid`` metadata object (``format`` is set to
    :data:`SESSION_FORMAT` when absent). Raises :class:`SessionError` when the data
    would break the contract; nothing is written then.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    meta_d = dict(meta)
    meta_d.setdefault("format", SESSION_FORMAT)
    _check_meta(p, meta_d)
    n = len(meta_d["joints"])
    _check_frame(p, frame, n)
    try:
        meta_json = json.dumps(meta_d, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise SessionError(f"{p}: the metadata to write is not JSON-serialisable ({exc}).") from exc
    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), META_KEY: meta_json})
    folder = p.parent if str(p.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            pq.write_table(table, fh, row_group_size=ROW_GROUP_ROWS)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a session is meant to be shared
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:
        dir_fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)
