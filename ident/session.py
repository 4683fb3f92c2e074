"""Reading and writing session files (``dynid.session/1``, ``../shared/SESSION_FORMAT.md``).

:func:`read_session` applies every rule of the contract and raises
:class:`ident.errors.SessionError` with one sentence naming the file (and the
column and row where that applies). :func:`write_session` validates what it is
given and writes it atomically (temporary file in the same folder, fsync,
``os.replace``), so a crash never leaves a half-written session behind.

Only the columns ``ident`` needs are read (``t``, ``q{i}``, ``tau{i}``,
optional ``dq{i}`` and ``valid``), so extra logger columns cost no memory.

:func:`open_session` applies the same rules as a stream (one column of one row
group in memory at a time) and returns a :class:`SessionFile` that reads the rows
again in :class:`Batch` blocks, so a long session never needs whole arrays;
:func:`read_session` builds the in-memory :class:`Session` from it for small callers.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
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
    "SessionFile",
    "min_samples",
    "open_session",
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
) -> RobotModel:
    """Load the robot model that fits a session: the joints its metadata names, others locked.

    ``joints`` overrides the metadata's names. Without either, the URDF's actuated
    joints are used in model order.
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
            return full
        return load_robot(urdf_path, joints=list(names))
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


@dataclass(frozen=True)
class _Layout:
    """Where a session file keeps what ``ident`` reads (file column names, model order)."""

    q: tuple[str, ...]
    tau: tuple[str, ...]
    dq: tuple[str, ...] | None
    has_valid: bool
    phase: str | None


@dataclass(frozen=True)
class SessionFile:
    """A session file validated against the contract, read again block by block on demand.

    Holds only what is small (metadata, counts, first and last time), so a long session
    costs no memory until :meth:`batches` streams it, one Parquet row group at a time.
    Same attributes as :class:`Session` where they apply.
    """

    path: Path
    sha256: str
    joint_names: tuple[str, ...]
    meta: dict[str, Any]
    notes: list[str]
    samples: int
    valid_samples: int
    duration_s: float
    has_dq: bool
    layout: _Layout

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    def batches(self, *, data: bool = True) -> Iterator[Batch]:
        """The file's rows in blocks of at most :data:`BATCH_ROWS` (``data=False``: times and
        validity only). One row group is decoded at a time, one column at a time."""
        lay = self.layout
        n = self.n
        for start, size, t, valid, in_phase, col in _row_groups(
            self.path, _parquet_file(self.path), lay
        ):
            use = valid & in_phase
            arrs: list[np.ndarray | None] = [None, None, None]
            if data:
                for slot, names in enumerate((lay.q, lay.tau, lay.dq)):
                    if names is not None:
                        a = np.empty((size, n))
                        for k, name in enumerate(names):
                            a[:, k] = col(name)
                        arrs[slot] = a
            for a0 in range(0, size, BATCH_ROWS):
                r = slice(a0, a0 + BATCH_ROWS)
                q, tau, dq = (None if x is None else x[r] for x in arrs)
                yield Batch(start + a0, t[r], use[r], q, tau, dq)


def _row_groups(
    p: Path, pf: Any, lay: _Layout
) -> Iterator[tuple[int, int, np.ndarray, np.ndarray, np.ndarray, Callable[[str], np.ndarray]]]:
    """``(start, size, t, valid, in_phase, column)`` per row group; ``column(name)`` decodes
    one more column of that row group. Read errors become one-sentence SessionErrors."""

    def read(rg: int, name: str) -> Any:
        try:
            return pf.read_row_group(rg, columns=[name], use_threads=False).column(0)
        except Exception as exc:  # pyarrow raises several unrelated types for corrupt pages
            raise SessionError(f"{p}: the Parquet data cannot be read ({exc}).") from exc

    pos = 0
    n_rows = int(pf.metadata.num_rows)
    for rg in range(pf.metadata.num_row_groups):
        size = int(pf.metadata.row_group(rg).num_rows)

        def column(name: str, rg: int = rg, size: int = size) -> np.ndarray:
            out = np.empty(size)
            out[:] = read(rg, name).to_numpy(zero_copy_only=False)
            return out

        t = column("t")
        valid = np.ones(size, dtype=bool)
        if lay.has_valid:
            vcol = read(rg, "valid")
            if vcol.null_count:
                raise SessionError(f"{p}: column valid has null entries.")
            valid[:] = vcol.to_numpy(zero_copy_only=False).astype(bool)
        in_phase = np.ones(size, dtype=bool)
        if lay.phase is not None:
            in_phase[:] = np.asarray(read(rg, "phase").to_pylist(), dtype=object) == lay.phase
        yield pos, size, t, valid, in_phase, column
        pos += size
    if pos != n_rows:
        raise SessionError(f"{p}: the file holds {pos} rows, its footer says {n_rows}.")


def _layout(
    p: Path, pf: Any, meta: dict[str, Any] | None, robot: RobotModel,
    joints: Sequence[str] | None, phase: str | None, notes: list[str],
) -> _Layout:
    """Map the file's columns to the model's joints and check the schema rules."""
    schema = pf.schema_arrow
    model_names = tuple(robot.joint_names)
    n_model = len(model_names)
    if joints is not None:
        names: tuple[str, ...] | None = tuple(joints)
    elif meta is not None:
        names = tuple(j["name"] for j in meta["joints"])
    else:
        names = None
    columns = set(schema.names)
    if names is None:
        n_file = 0
        while f"q{n_file + 1}" in columns:
            n_file += 1
        if n_file != n_model:
            raise SessionError(
                f"{p}: the file has {n_file} joint position columns (q1..q{n_file}) but the "
                f"robot model {robot.name!r} has {n_model} joints."
            )
        names = model_names
        notes.append(
            f"{p.name} has no 'dynid' metadata: columns 1..{n_model} were mapped to the "
            f"model's joints in model order ({', '.join(model_names)})."
        )
    if len(names) != n_model:
        raise SessionError(
            f"{p}: the session has {len(names)} joints ({', '.join(names)}) but the robot "
            f"model {robot.name!r} has {n_model} ({', '.join(model_names)})."
        )
    unknown = [nm for nm in names if nm not in model_names]
    if unknown:
        raise SessionError(
            f"{p}: joint {unknown[0]!r} named in the session is not among the robot model's "
            f"joints ({', '.join(model_names)})."
        )
    # order[k] = session column index (0-based) of model joint k
    order = [names.index(nm) for nm in model_names]
    n = n_model
    required = ["t"] + [f"q{i}" for i in range(1, n + 1)] + [f"tau{i}" for i in range(1, n + 1)]
    for name in required:
        if name not in columns:
            raise SessionError(f"{p}: required column {name} is missing.")
    for name in required:
        _column_kind(p, schema, name)
    dq_cols = [f"dq{i}" for i in range(1, n + 1)]
    has_dq = all(c in columns for c in dq_cols)
    if has_dq:
        for name in dq_cols:
            _column_kind(p, schema, name)
    elif any(c in columns for c in dq_cols):
        notes.append(f"{p.name}: only some dq columns are present; drive velocity is ignored.")
    has_valid = "valid" in columns
    if has_valid:
        import pyarrow as pa

        vt = schema.field("valid").type
        if not (pa.types.is_boolean(vt) or pa.types.is_integer(vt)):
            raise SessionError(f"{p}: column valid is {vt}, not bool.")
    if phase is not None and "phase" not in columns:
        raise SessionError(f"{p}: rows of phase {phase!r} were asked for but the file has no "
                           "phase column.")
    return _Layout(
        q=tuple(f"q{si + 1}" for si in order),
        tau=tuple(f"tau{si + 1}" for si in order),
        dq=tuple(f"dq{si + 1}" for si in order) if has_dq else None,
        has_valid=has_valid,
        phase=phase,
    )


class _Scan:
    """First occurrence of every row rule's violation, gathered row group by row group."""

    def __init__(self, lay: _Layout, q_min: np.ndarray, q_max: np.ndarray,
                 tol: np.ndarray) -> None:
        self.lay, self.q_min, self.q_max, self.tol = lay, q_min, q_max, tol
        self.rows = self.n_valid = self.n_phase = 0
        self.t_first = self.t_last = math.nan
        self.bad_t: tuple[int, float] | None = None
        self.bad_order: tuple[int, float, float] | None = None
        self.bad_col: dict[str, tuple[int, float]] = {}
        self.bad_lim: dict[int, tuple[int, float]] = {}

    def add_times(self, start: int, t: np.ndarray, valid: np.ndarray,
                  in_phase: np.ndarray) -> None:
        if t.size == 0:
            return
        if self.rows == 0:
            self.t_first = float(t[0])
        if self.bad_t is None and not np.all(np.isfinite(t)):
            row = _first_bad_row(~np.isfinite(t))
            self.bad_t = (start + row, float(t[row]))
        if self.bad_order is None:
            prev = np.r_[self.t_last, t[:-1]] if self.rows else t[:-1]
            cur = t if self.rows else t[1:]
            bad = cur - prev <= 0
            if np.any(bad):
                i = _first_bad_row(bad)
                row = start + i + (0 if self.rows else 1)
                self.bad_order = (row, float(prev[i]), float(cur[i]))
        self.t_last = float(t[-1])
        self.rows += t.size
        self.n_phase += int(in_phase.sum())
        self.n_valid += int((valid & in_phase).sum())

    def add_column(self, start: int, name: str, x: np.ndarray, valid: np.ndarray) -> None:
        """A q, tau or dq column of one row group: finite in every valid row."""
        if name not in self.bad_col:
            bad = valid & ~np.isfinite(x)
            if np.any(bad):
                row = _first_bad_row(bad)
                self.bad_col[name] = (start + row, float(x[row]))

    def add_position(self, start: int, k: int, x: np.ndarray, use: np.ndarray) -> None:
        """Joint ``k``'s positions of one row group: inside the limits where ``use``."""
        if k in self.bad_lim:
            return
        lo, hi, tol = self.q_min[k], self.q_max[k], self.tol[k]
        with np.errstate(invalid="ignore"):
            bad = use & (((x < lo - tol) if np.isfinite(lo) else False)
                         | ((x > hi + tol) if np.isfinite(hi) else False))
        if np.any(bad):
            row = _first_bad_row(bad)
            self.bad_lim[k] = (start + row, float(x[row]))


def open_session(
    path: str | os.PathLike[str],
    robot: RobotModel | None = None,
    *,
    joints: Sequence[str] | None = None,
    phase: str | None = None,
) -> SessionFile:
    """Validate a session file against ``dynid.session/1`` and a robot model, streaming.

    The same rules, arguments and one-sentence :class:`SessionError` as
    :func:`read_session`, checked one row group at a time, so memory does not grow with
    the session's length; the returned :class:`SessionFile` streams the rows again.
    """
    p = Path(path)
    pf = _parquet_file(p)
    meta = _meta_from_schema(p, pf.schema_arrow)
    notes: list[str] = []
    if robot is None:
        robot = robot_for_session(p, joints=joints)
    model_names = tuple(robot.joint_names)
    lay = _layout(p, pf, meta, robot, joints, phase, notes)
    n = len(model_names)
    prismatic = _prismatic(robot)
    q_min = np.asarray(robot.q_min, dtype=float)
    q_max = np.asarray(robot.q_max, dtype=float)
    tol = np.array([LIMIT_TOLERANCE_M if pr else LIMIT_TOLERANCE_RAD for pr in prismatic])
    scan = _Scan(lay, q_min, q_max, tol)
    for start, _, t, valid, in_phase, column in _row_groups(p, pf, lay):
        scan.add_times(start, t, valid, in_phase)
        use = valid & in_phase
        for k in range(n):  # one column of one row group in memory at a time
            x = column(lay.q[k])
            scan.add_column(start, lay.q[k], x, valid)
            scan.add_position(start, k, x, use)
            for name in (lay.tau[k], *(() if lay.dq is None else (lay.dq[k],))):
                scan.add_column(start, name, column(name), valid)
    n_rows = scan.rows
    if scan.bad_t is not None:
        row, value = scan.bad_t
        raise SessionError(f"{p}: column t row {row} holds {value}, not a finite time.")
    if scan.bad_order is not None:
        row, before, after = scan.bad_order
        raise SessionError(
            f"{p}: column t is not strictly increasing at row {row} ({before!r} then {after!r})."
        )
    if n_rows and scan.t_first != 0.0:
        notes.append(f"{p.name}: t starts at {scan.t_first:.6g} s, not 0; times are used as "
                     "recorded.")
    for k in range(n):
        for name in (lay.q[k], lay.tau[k], *(() if lay.dq is None else (lay.dq[k],))):
            if name in scan.bad_col:
                row, value = scan.bad_col[name]
                raise SessionError(f"{p}: column {name} row {row} holds {value} in a valid row.")
    if phase is not None:
        if not scan.n_phase:
            raise SessionError(f"{p}: no row has phase {phase!r}.")
        notes.append(f"{p.name}: only the {scan.n_phase} rows of phase {phase!r} are used.")
    n_valid = scan.n_valid
    need = min_samples(n)
    if n_valid < need:
        raise SessionError(
            f"{p}: only {n_valid} valid samples, too few to identify the base parameters "
            f"of {n} joints (at least {need} needed)."
        )
    for k in range(n):
        if k in scan.bad_lim:
            row, value = scan.bad_lim[k]
            shown = _limit_text(value, q_min[k], q_max[k], tol[k], prismatic[k], model_names[k])
            raise SessionError(f"{p}: column {lay.q[k]} row {row} holds {shown}")
    if n_valid < n_rows:
        notes.append(
            f"{p.name}: {n_rows - n_valid} of {n_rows} rows are not valid and are skipped."
        )
    for note in notes:
        log.info("%s", note)
    return SessionFile(
        path=p,
        sha256=sha256_file(p),
        joint_names=model_names,
        meta=meta or {},
        notes=notes,
        samples=n_rows,
        valid_samples=n_valid,
        duration_s=scan.t_last - scan.t_first if n_rows else 0.0,
        has_dq=lay.dq is not None,
        layout=lay,
    )


def _limit_text(value: float, lo: float, hi: float, tol: float, prismatic: bool,
                name: str) -> str:
    if prismatic:
        return (f"{value:.4f} m for {name}, outside the model's limits "
                f"[{lo:.4f} m, {hi:.4f} m] by more than {tol * 1000:.0f} mm "
                "(positions must be metres, joint side, with the right offset).")
    return (f"{math.degrees(value):.2f}° for {name}, outside the model's "
            f"limits [{math.degrees(lo):.2f}°, {math.degrees(hi):.2f}°] by more "
            f"than {math.degrees(tol):.0f}° (positions must be radians, joint "
            "side, with the right offset).")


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
    streamed with :func:`open_session`.

    Raises :class:`SessionError` (one sentence naming the file, column and row).
    """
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
