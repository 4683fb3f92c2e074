"""The fleet table: one row per stored result and method, as one Parquet file.

Columns (``n`` joints named ``J``; validation labels ``L``):

- identity and time: ``key``, ``session_sha256``, ``settings_hash``, ``session``,
  ``robot_id``, ``robot_name``, ``robot_serial``, ``robot_cell``, ``time`` (UTC
  timestamp), ``time_source``, ``method``, ``samples``, ``duration_s``;
- per joint: ``fc.J``, ``fv.J``, ``Im.J`` (the method's full parameter values) and
  ``fc_std.J``, ``fv_std.J``, ``Im_std.J`` (the standard deviation of the base
  parameter that is that term alone; NaN where the term is identifiable only in a
  combination, e.g. joint 1's rotor inertia with the link inertias about its axis),
  ``train_rms.J`` and ``val_rms.L.J`` (N·m);
- the base parameters: ``base_names``, ``base``, ``base_std`` (lists, the result's
  order), ``condition_number``;
- data quality: ``warnings`` (list of sentences) and ``n_warnings``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["FRICTION_TERMS", "TERMS", "refresh_table", "rows_of", "table_of", "write_table"]

#: per-joint terms the table lists by joint
TERMS = ("fc", "fv", "Im")
#: friction parameter names (the rest of a joint's parameters are inertial)
FRICTION_TERMS = ("fc", "fv", "fo", "fs", "vs", "fc_pos", "fc_neg")


def _num(x: Any) -> float:
    return float(x) if isinstance(x, int | float) and math.isfinite(x) else math.nan


def rows_of(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The table rows of one stored result (one per method)."""
    fleet = result.get("fleet", {})
    robot = fleet.get("robot", {})
    joints = list(result["robot"]["joints"])
    names = list(result["base"]["names"])
    index = {nm: i for i, nm in enumerate(names)}
    rows = []
    for method, rec in result["methods"].items():
        base = [_num(v) for v in rec["base"]]
        std = [_num(v) for v in rec.get("base_std", [math.nan] * len(base))]
        values = {(e["joint"], e["name"]): _num(e["value"]) for e in rec["parameters"]}
        row: dict[str, Any] = {
            "key": fleet.get("key"),
            "session_sha256": result["session"]["sha256"],
            "settings_hash": fleet.get("settings_hash"),
            "session": result["session"]["path"],
            "robot_id": robot.get("robot_id", result["robot"].get("name", "unknown")),
            "robot_name": robot.get("name"),
            "robot_serial": robot.get("serial"),
            "robot_cell": robot.get("cell"),
            "time": fleet.get("time"),
            "time_source": fleet.get("time_source"),
            "method": method,
            "samples": int(result["session"]["samples"]),
            "duration_s": float(result["session"]["duration_s"]),
        }
        for k, j in enumerate(joints):
            for term in TERMS:
                row[f"{term}.{j}"] = values.get((j, term), math.nan)
                i = index.get(f"{j}.{term}")
                row[f"{term}_std.{j}"] = std[i] if i is not None else math.nan
            row[f"train_rms.{j}"] = _num(rec["train_rms"][k])
        for v in result.get("validation", []):
            for k, j in enumerate(joints):
                rms = v.get("rms", {}).get(method)
                row[f"val_rms.{v['label']}.{j}"] = _num(rms[k]) if rms else math.nan
        row.update(base_names=names, base=base, base_std=std,
                   condition_number=_num(result["base"]["condition_number"]),
                   warnings=[str(w) for w in result.get("warnings", [])])
        row["n_warnings"] = len(row["warnings"])
        rows.append(row)
    return rows


def table_of(results: Iterable[dict[str, Any]]) -> Any:
    """A :class:`pandas.DataFrame` of :func:`rows_of` every result, by robot and time."""
    import pandas as pd

    rows = [r for res in results for r in rows_of(res)]
    frame = pd.DataFrame(rows)
    if frame.empty:
        return frame
    frame["time"] = pd.to_datetime(frame["time"], utc=True)
    return frame.sort_values(["robot_id", "time", "method", "key"], kind="stable"
                             ).reset_index(drop=True)


def write_table(path: Path, frame: Any) -> Path:
    """Write ``frame`` as Parquet atomically."""
    from ident.kit.atomic import write_atomic

    return write_atomic(path, lambda tmp: frame.to_parquet(tmp, index=False))


def refresh_table(store: Any, new_rows: Iterable[dict[str, Any]]) -> Path:
    """Rewrite ``store``'s table: the rows of the old table whose results are still
    there, ``new_rows`` (of results just written), and rows read from the results of
    any other key (a table lost or out of date); the cost grows with the new results,
    not with the fleet."""
    import pandas as pd

    done = store.done_keys()
    frames = []
    have: set[str] = set()
    if store.table.is_file():
        try:
            old = pd.read_parquet(store.table)
            old = old[old["key"].isin(done)]
            frames.append(old)
            have = set(old["key"])
        except (OSError, ValueError, KeyError):
            have = set()  # unreadable: rebuilt from the results below
            frames = []
    new = pd.DataFrame(list(new_rows))
    if not new.empty:
        new = new[~new["key"].isin(have)]
        frames.append(new)
        have |= set(new["key"])
    missing = sorted(done - have)
    if missing:
        import json

        results = []
        for key in missing:
            with open(store.result_path(key), encoding="utf-8") as f:
                results.append(json.load(f))
        frames.append(pd.DataFrame([r for res in results for r in rows_of(res)]))
    frame = pd.concat([f for f in frames if not f.empty], ignore_index=True) if any(
        not f.empty for f in frames) else pd.DataFrame()
    if not frame.empty:
        frame["time"] = pd.to_datetime(frame["time"], utc=True)
        frame = frame.sort_values(["robot_id", "time", "method", "key"], kind="stable"
                                  ).reset_index(drop=True)
    return write_table(store.table, frame)
