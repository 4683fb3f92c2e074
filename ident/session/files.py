"""Reading and writing session files (``dynid.session/1``, ``../shared/SESSION_FORMAT.md``).

:func:`read_session` applies every rule of the contract and raises
:class:`ident.errors.SessionError` with one sentence naming the file (and the
column and row where that applies). :func:`write_session` validates what it is
given and writes it atomically (temporary file in the same folder, fsync,
``os.replace``), so a crash never leaves a half-written session behind.

Only the columns ``ident`` needs are read (``t``, ``q{i}``, ``tau{i}``,
optional ``dq{i}`` and ``valid``), so extra logger columns cost no memory.

:func:`ident.session.stream.open_session` applies the same rules as a stream (one
column of one row group in memory at a time) and returns a
:class:`ident.session.stream.SessionFile` that reads the rows again in :class:`Batch`
blocks, so a long session never needs whole arrays; :func:`read_session` builds the
in-memory :class:`Session` from it for small callers.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ident.errors import SessionError
from ident.kit.atomic import write_atomic
from ident.session import rules as _rules
from ident.session.rules import (
    LIMIT_TOLERANCE_M,
    LIMIT_TOLERANCE_RAD,
    META_KEY,
    SESSION_FORMAT,
    Batch,
    check_meta,
    first_bad_row,
    min_samples,
    read_meta,
    robot_for_session,
    session_joint_names,
    sha256_file,
)

if TYPE_CHECKING:
    import pandas as pd

    from ident.model.robot import RobotModel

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

#: Rows per Parquet row group written by :func:`write_session` (readers decode one
#: row group at a time, so this bounds their memory).
ROW_GROUP_ROWS = 16384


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
        rows = _rules.BATCH_ROWS
        for a in range(0, self.samples, rows):
            s = slice(a, a + rows)
            yield Batch(a, self.t[s], self.valid[s], self.q[s] if data else None,
                        self.tau[s] if data else None,
                        self.dq[s] if data and self.dq is not None else None)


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
    streamed with :func:`ident.session.stream.open_session`.

    Raises :class:`SessionError` (one sentence naming the file, column and row).
    """
    from ident.session.stream import open_session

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
        raise SessionError(f"{path}: column t to write row {first_bad_row(~np.isfinite(t))} "
                           "is not finite.")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        row = first_bad_row(np.diff(t) <= 0) + 1
        raise SessionError(f"{path}: column t to write is not strictly increasing at row {row}.")
    for c in required[1:]:
        bad = valid & ~np.isfinite(frame[c].to_numpy(dtype=float))
        if np.any(bad):
            raise SessionError(
                f"{path}: column {c} to write row {first_bad_row(bad)} is not finite "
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
    check_meta(p, meta_d)
    n = len(meta_d["joints"])
    _check_frame(p, frame, n)
    try:
        meta_json = json.dumps(meta_d, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise SessionError(f"{p}: the metadata to write is not JSON-serialisable ({exc}).") from exc
    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), META_KEY: meta_json})
    write_atomic(p, lambda tmp: pq.write_table(table, str(tmp), row_group_size=ROW_GROUP_ROWS))
