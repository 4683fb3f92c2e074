"""Streaming reader of session files: the contract's rules checked row group by row group.

:func:`open_session` applies every rule of ``dynid.session/1`` that
:func:`ident.session.files.read_session` applies, with the same one-sentence
:class:`ident.errors.SessionError` naming the file, column and row, but holds only
one column of one Parquet row group at a time; the first violation of each rule is
remembered and the rules are reported in the same order as the whole-array reader.
The :class:`SessionFile` it returns keeps only what is small (metadata, counts,
first and last time) and streams the rows again in :class:`ident.session.files.Batch`
blocks, so memory does not grow with the session's length.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ident.errors import SessionError
from ident.session import rules as _rules
from ident.session.rules import (
    LIMIT_TOLERANCE_M,
    LIMIT_TOLERANCE_RAD,
    Batch,
    check_column_kind,
    first_bad_row,
    meta_from_schema,
    min_samples,
    parquet_file,
    prismatic_joints,
    robot_for_session,
    sha256_file,
)

if TYPE_CHECKING:
    from ident.model.robot import RobotModel

__all__ = ["SessionFile", "open_session"]

log = logging.getLogger(__name__)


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
    Same attributes as :class:`ident.session.files.Session` where they apply.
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
        """The file's rows in blocks of at most :data:`ident.session.rules.BATCH_ROWS` rows
        (``data=False``: times and validity only), one row group and column decoded at
        a time."""
        lay = self.layout
        n = self.n
        for start, size, t, valid, in_phase, col in _row_groups(
            self.path, parquet_file(self.path), lay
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
            rows = _rules.BATCH_ROWS
            for a0 in range(0, size, rows):
                r = slice(a0, a0 + rows)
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
            in_phase[:] = _equals(read(rg, "phase"), lay.phase)
        yield pos, size, t, valid, in_phase, column
        pos += size
    if pos != n_rows:
        raise SessionError(f"{p}: the file holds {pos} rows, its footer says {n_rows}.")


def _equals(column: Any, value: str) -> np.ndarray:
    """``column == value`` row by row (null and non-string entries are not equal)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if pa.types.is_string(column.type) or pa.types.is_large_string(column.type):
        return np.asarray(pc.equal(column, value).fill_null(False).to_numpy(zero_copy_only=False),
                          dtype=bool)
    return np.asarray(np.asarray(column.to_pylist(), dtype=object) == value, dtype=bool)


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
        check_column_kind(p, schema, name)
    dq_cols = [f"dq{i}" for i in range(1, n + 1)]
    has_dq = all(c in columns for c in dq_cols)
    if has_dq:
        for name in dq_cols:
            check_column_kind(p, schema, name)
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
            row = first_bad_row(~np.isfinite(t))
            self.bad_t = (start + row, float(t[row]))
        if self.bad_order is None:
            prev = np.r_[self.t_last, t[:-1]] if self.rows else t[:-1]
            cur = t if self.rows else t[1:]
            bad = cur - prev <= 0
            if np.any(bad):
                i = first_bad_row(bad)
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
                row = first_bad_row(bad)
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
            row = first_bad_row(bad)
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
    :func:`ident.session.files.read_session`, checked one row group at a time, so memory does
    not grow with the session's length; the returned :class:`SessionFile` streams the
    rows again.
    """
    p = Path(path)
    pf = parquet_file(p)
    meta = meta_from_schema(p, pf.schema_arrow)
    notes: list[str] = []
    if robot is None:
        robot = robot_for_session(p, joints=joints)
    model_names = tuple(robot.joint_names)
    lay = _layout(p, pf, meta, robot, joints, phase, notes)
    n = len(model_names)
    prismatic = prismatic_joints(robot)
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
