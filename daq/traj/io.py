"""Trajectory files (``*.traj.json``): load by name or path, save atomically.

A file is one JSON object with ``format = "dynid.traj/1"``, a ``kind`` and the kind's
fields (see each class's ``to_dict``); any further keys (design report, robot, limits)
are kept for people and ignored on loading.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from daq.errors import TrajectoryError
from daq.traj.base import FORMAT, Trajectory
from daq.traj.fourier import FourierTrajectory
from daq.traj.quintic import Concatenated, PointToPoint, Rest
from daq.traj.sampled import SampledTrajectory
from dynid_fixtures import cell_dir
from ident.kit.atomic import write_text_atomic

__all__ = [
    "DEFAULT_SEARCH_DIR",
    "SUFFIX",
    "load_trajectory",
    "resolve_trajectory_path",
    "save_trajectory",
    "trajectory_from_dict",
]

SUFFIX = ".traj.json"
DEFAULT_SEARCH_DIR = cell_dir()


def _sequence_from_dict(d: dict[str, Any]) -> Concatenated:
    parts = d["parts"]
    if not isinstance(parts, list):
        raise TypeError("'parts' must be a list")
    return Concatenated([trajectory_from_dict(p) for p in parts])


_KINDS: dict[str, Callable[[dict[str, Any]], Trajectory]] = {
    FourierTrajectory.kind: FourierTrajectory.from_dict,
    SampledTrajectory.kind: SampledTrajectory.from_dict,
    PointToPoint.kind: PointToPoint.from_dict,
    Rest.kind: Rest.from_dict,
    Concatenated.kind: _sequence_from_dict,
}


def trajectory_from_dict(d: Any) -> Trajectory:
    """Rebuild a trajectory from its ``to_dict`` form; :class:`TrajectoryError` if malformed."""
    if not isinstance(d, dict):
        raise TrajectoryError("a trajectory must be a JSON object.")
    fmt = d.get("format", FORMAT)
    if fmt != FORMAT:
        raise TrajectoryError(f"trajectory format is {fmt!r}, expected {FORMAT!r}.")
    kind = d.get("kind")
    if kind not in _KINDS:
        raise TrajectoryError(
            f"unknown trajectory kind {kind!r} (known: {', '.join(sorted(_KINDS))})."
        )
    try:
        return _KINDS[kind](d)
    except TrajectoryError:
        raise
    except KeyError as exc:
        raise TrajectoryError(f"{kind} trajectory lacks the field {exc.args[0]!r}.") from exc
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"{kind} trajectory has a malformed field ({exc}).") from exc


def resolve_trajectory_path(name_or_path: str | Path, search_dir: Path | None = None) -> Path:
    """``"fourier5"`` -> ``search_dir / "fourier5.traj.json"``; anything with a suffix or a
    directory part is taken as a path."""
    text = str(name_or_path)
    p = Path(text)
    if p.suffix or len(p.parts) > 1 or p.exists():
        return p
    return (search_dir or DEFAULT_SEARCH_DIR) / f"{text}{SUFFIX}"


def load_trajectory(name_or_path: str | Path, search_dir: Path | None = None) -> Trajectory:
    """Load a trajectory by name (looked up in ``search_dir``, default ``fixtures/rh06``)
    or by path. Raises :class:`TrajectoryError` with one sentence naming the file."""
    from daq.bounds import MAX_DURATION_S, MAX_TRAJ_FILE_BYTES, check_trajectory_tree

    path = resolve_trajectory_path(name_or_path, search_dir)
    try:
        if path.is_file() and path.stat().st_size > MAX_TRAJ_FILE_BYTES:
            raise TrajectoryError(
                f"{path}: trajectory file is larger than {MAX_TRAJ_FILE_BYTES} bytes."
            )
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise TrajectoryError(f"{path}: trajectory file not found.") from exc
    except IsADirectoryError as exc:
        raise TrajectoryError(f"{path}: is a folder, not a trajectory file.") from exc
    except OSError as exc:
        raise TrajectoryError(f"{path}: cannot read the trajectory file ({exc.strerror}).") from exc
    except UnicodeDecodeError as exc:
        raise TrajectoryError(f"{path}: trajectory file is not UTF-8 text.") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TrajectoryError(
            f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})."
        ) from exc
    except RecursionError:
        raise TrajectoryError(f"{path}: JSON nested too deeply.") from None
    try:
        check_trajectory_tree(data)
        traj = trajectory_from_dict(data)
    except TrajectoryError as exc:
        raise TrajectoryError(f"{path}: {exc}") from exc
    except RecursionError:
        raise TrajectoryError(f"{path}: trajectory nested too deeply.") from None
    if not (math.isfinite(traj.duration) and 0 <= traj.duration <= MAX_DURATION_S):
        raise TrajectoryError(
            f"{path}: the trajectory lasts {traj.duration:g} s; at most {MAX_DURATION_S:g} s."
        )
    return traj


def read_extra(path: str | Path) -> dict[str, Any]:
    """The whole JSON object of a trajectory file (design report etc.), unvalidated."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise TrajectoryError(f"{path}: cannot read the trajectory file ({exc}).") from exc
    if not isinstance(data, dict):
        raise TrajectoryError(f"{path}: a trajectory must be a JSON object.")
    return data


def _check_finite(obj: Any, where: str = "") -> None:
    if isinstance(obj, float) and not math.isfinite(obj):
        raise TrajectoryError(f"refusing to write a non-finite number at {where or 'top level'}.")
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{where}.{k}" if where else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{where}[{i}]")


def save_trajectory(
    traj: Trajectory, path: str | Path, extra: dict[str, Any] | None = None
) -> None:
    """Write ``traj.to_dict()`` (plus ``extra`` keys, which may not override it) atomically:
    a temporary file in the same folder, then a rename."""
    path = Path(path)
    data = traj.to_dict()
    for key, value in (extra or {}).items():
        if key in data:
            raise TrajectoryError(f"extra key {key!r} would override the trajectory's own field.")
        data[key] = value
    _check_finite(data)
    text = json.dumps(data, indent=1, allow_nan=False) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, text)  # ident.kit.atomic.FILE_MODE, rw-r--r--
