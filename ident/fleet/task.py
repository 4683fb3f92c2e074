"""One session's identification as a fleet task: what a worker runs, and what it returns.

:func:`identify_one` never raises for a bad session: every dynid error becomes a
failure record with its one sentence (``kind`` ``input`` for bad input, ``runtime``
for a session that does not identify the model), any other exception a failure record
naming it (``kind`` ``internal``), so one session cannot stop the others. A record is
a small plain dict (it crosses process boundaries): on success the result object
(``dynid.result/1`` plus its ``fleet`` object), the seconds it took and the worker's
peak memory so far.

The robot identity comes from the session metadata (``SESSION_FORMAT.md`` addition
proposed with ``ident fleet``): ``robot.name`` (the model), ``robot.serial`` (the arm's
serial number) and ``robot.cell`` (the cell it works in); :func:`robot_identity`
joins them into the ``robot_id`` the report groups by. The time is the metadata's
``created`` (UTC), else the file's modification time (and the record says so).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import resource
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ident.errors import DynidError, InputError

__all__ = ["identify_one", "peak_rss_mb", "robot_identity", "session_identity"]


def peak_rss_mb() -> float:
    """This process's peak resident memory, MiB."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == "darwin" else rss / 1024.0


def robot_identity(robot: Mapping[str, Any] | None) -> dict[str, str | None]:
    """``{name, serial, cell, robot_id}`` from a session's ``robot`` metadata object.

    ``robot_id``: ``serial`` when given (it is the arm's own), else ``name@cell``, else
    ``name``, else ``unknown``.
    """
    robot = robot if isinstance(robot, Mapping) else {}

    def text(key: str) -> str | None:
        v = robot.get(key)
        return str(v) if isinstance(v, str | int) and str(v).strip() else None

    name, serial, cell = text("name"), text("serial"), text("cell")
    rid = serial or (f"{name}@{cell}" if name and cell else None) or name or cell or "unknown"
    return {"name": name, "serial": serial, "cell": cell, "robot_id": rid}


def session_identity(path: Path) -> dict[str, Any]:
    """The robot identity and time of a session file (its metadata only)."""
    import pyarrow.parquet as pq

    meta: dict[str, Any] = {}
    try:
        raw = (pq.read_schema(path).metadata or {}).get(b"dynid")
        meta = json.loads(raw) if raw else {}
    except (OSError, ValueError, TypeError):
        meta = {}  # the identification itself says what is wrong with the file
    created = meta.get("created") if isinstance(meta, dict) else None
    when, source = None, "created"
    if isinstance(created, str):
        try:
            when = _dt.datetime.fromisoformat(created.replace("Z", "+00:00"))
        except ValueError:
            when = None
    if when is None:
        source = "file modification time"
        when = _dt.datetime.fromtimestamp(path.stat().st_mtime, _dt.UTC)
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.UTC)
    return {"robot": robot_identity(meta.get("robot") if isinstance(meta, dict) else None),
            "time": when.astimezone(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "time_source": source}


def identify_one(path: str, key: str, settings: Any, settings_hash: str) -> dict[str, Any]:
    """Identify the session ``path`` with ``settings`` (:class:`ident.fleet.settings.
    FleetSettings`); a success or failure record (module docstring)."""
    from ident.pipeline import identify_session

    t0 = time.perf_counter()
    p = Path(path)
    base: dict[str, Any] = {"key": key, "session": str(p), "pid": os.getpid()}
    try:
        result, _ = identify_session(p, **settings.run_kwargs())
        sha = key.partition("-")[0]
        if result["session"]["sha256"] != sha:
            raise InputError(f"{p}: the file changed while the fleet run was identifying it.")
        ident_ = session_identity(p)
    except InputError as exc:
        return {**base, "ok": False, "kind": "input", "sentence": str(exc),
                "seconds": time.perf_counter() - t0}
    except DynidError as exc:
        return {**base, "ok": False, "kind": "runtime", "sentence": str(exc),
                "seconds": time.perf_counter() - t0}
    except Exception as exc:  # one session's bug must not stop the fleet
        return {**base, "ok": False, "kind": "internal",
                "sentence": f"{p}: internal error ({type(exc).__name__}: {exc}).",
                "seconds": time.perf_counter() - t0}
    result["fleet"] = {"key": key, "settings_hash": settings_hash, **ident_}
    return {**base, "ok": True, "result": result, "seconds": time.perf_counter() - t0,
            "peak_rss_mb": peak_rss_mb()}
