"""``result.json`` files (``dynid.result/1``, ``../shared/RESULT_FORMAT.md``).

:func:`write_result` validates a result object and writes it atomically;
:func:`read_result` reads one back and raises :class:`ident.errors.ResultError`
(one sentence naming the file and the offending field) when it breaks the
contract. :func:`parameter_vector` turns a method's ``parameters`` list into the
``(13n,)`` contract-order vector by joint and parameter *name*, never by position.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ident.atomic import write_text_atomic
from ident.errors import ResultError
from ident.params import PARAM_NAMES

__all__ = [
    "OPTIONAL_PARAMS",
    "PREPROCESSING_KEYS",
    "RESULT_FORMAT",
    "offset_vector",
    "parameter_list",
    "parameter_vector",
    "read_result",
    "settings_of",
    "validate_result",
    "write_result",
]

RESULT_FORMAT = "dynid.result/1"
#: Fields every ``preprocessing`` object carries (the contract's example).
PREPROCESSING_KEYS = ("filter", "order", "cutoff_hz", "zero_phase", "derivative", "trim_s",
                      "decimate")  # fmt: skip
#: Per-joint parameters a method may add beyond the 13 (contract: ``fo``, a constant offset).
OPTIONAL_PARAMS = ("fo",)
GA_KEYS = ("population", "gene_bits", "crossover", "mutation", "generations", "seed",
           "best_fitness")  # fmt: skip


def _fail(path: Path | str, where: str, what: str) -> ResultError:
    return ResultError(f"{path}: {where} {what}.")


def _num(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _need(obj: Mapping[str, Any], key: str, path: Path | str, where: str) -> Any:
    if not isinstance(obj, Mapping) or key not in obj:
        raise _fail(path, f"{where}.{key}" if where else key, "is missing")
    return obj[key]


def _num_list(x: Any, length: int | None, path: Path | str, where: str) -> list[float]:
    if not isinstance(x, list) or not all(_num(v) for v in x):
        raise _fail(path, where, "is not a list of finite numbers")
    if length is not None and len(x) != length:
        raise _fail(path, where, f"has {len(x)} entries, expected {length}")
    return [float(v) for v in x]


def parameter_list(joint_names: Sequence[str], values: np.ndarray) -> list[dict[str, Any]]:
    """``[{joint, name, value}]`` for a ``(13n,)`` contract-order vector."""
    v = np.asarray(values, dtype=float).reshape(len(joint_names), len(PARAM_NAMES))
    return [
        {"joint": j, "name": nm, "value": float(v[k, i])}
        for k, j in enumerate(joint_names)
        for i, nm in enumerate(PARAM_NAMES)
    ]


def parameter_vector(
    result: Mapping[str, Any], method: str, path: Path | str = "result.json"
) -> np.ndarray:
    """The ``(13n,)`` contract-order vector of ``method``'s ``parameters``, matched by name.

    Raises :class:`ResultError` for an unknown method or a missing / repeated parameter,
    and for a method whose model has extra terms (``fo`` or a ``model`` field) this
    reader cannot apply.
    """
    methods = result.get("methods", {})
    if method not in methods:
        raise ResultError(
            f"{path}: method {method!r} is not in the result (it has {', '.join(methods)})."
        )
    joints = list(result["robot"]["joints"])
    out = np.full((len(joints), len(PARAM_NAMES)), np.nan)
    for k, entry in enumerate(methods[method]["parameters"]):
        j, nm = entry["joint"], entry["name"]
        if nm in OPTIONAL_PARAMS:
            continue  # see offset_vector
        if j not in joints or nm not in PARAM_NAMES:
            raise ResultError(
                f"{path}: methods.{method}.parameters[{k}] names an unknown joint or parameter "
                f"({j!r}, {nm!r})."
            )
        a, b = joints.index(j), PARAM_NAMES.index(nm)
        if not np.isnan(out[a, b]):
            raise ResultError(f"{path}: methods.{method}.parameters lists {j} {nm} twice.")
        out[a, b] = float(entry["value"])
    if np.isnan(out).any():
        a, b = np.argwhere(np.isnan(out))[0]
        raise ResultError(
            f"{path}: methods.{method}.parameters lacks {joints[a]} {PARAM_NAMES[b]}."
        )
    return out.reshape(-1)


def offset_vector(
    result: Mapping[str, Any], method: str, path: Path | str = "result.json"
) -> np.ndarray:
    """Per-joint constant torque offsets ``fo`` ``(n,)`` N·m of a method (0 where absent)."""
    joints = list(result["robot"]["joints"])
    out = np.zeros(len(joints))
    for k, entry in enumerate(result["methods"][method]["parameters"]):
        if entry["name"] == "fo":
            if entry["joint"] not in joints:
                raise ResultError(
                    f"{path}: methods.{method}.parameters[{k}] names an unknown joint "
                    f"{entry['joint']!r}."
                )
            out[joints.index(entry["joint"])] = float(entry["value"])
    return out


def settings_of(result: Mapping[str, Any], path: Path | str = "result.json") -> Any:
    """The :class:`ident.config.PreprocessSettings` a result was produced with.

    Taken from ``preprocessing.settings`` (written by ``ident run``); results from
    other tools fall back to the contract fields (order, cutoff, trim, decimate).
    """
    from ident.config import PreprocessSettings
    from ident.errors import ConfigError

    prep = result["preprocessing"]
    raw = prep.get("settings")
    if not isinstance(raw, Mapping):
        raw = {
            "filter_order": prep["order"],
            "cutoff_hz": prep["cutoff_hz"],
            "trim_s": prep["trim_s"],
            "decimate": prep["decimate"],
        }
    known = PreprocessSettings.__dataclass_fields__
    values = {k: v for k, v in raw.items() if k in known}
    values["rate_hz"] = None  # re-derived from the session being predicted
    try:
        return PreprocessSettings(**values)
    except (TypeError, ConfigError) as exc:
        raise ResultError(f"{path}: preprocessing settings are invalid ({exc}).") from exc


def validate_result(result: Any, path: Path | str = "result.json") -> None:
    """Check a result object against ``dynid.result/1``; raise :class:`ResultError` if not."""
    if not isinstance(result, Mapping):
        raise ResultError(f"{path}: the result is not a JSON object.")
    fmt = result.get("format")
    if fmt != RESULT_FORMAT:
        raise ResultError(f"{path}: format is {fmt!r}, expected {RESULT_FORMAT!r}.")
    robot = _need(result, "robot", path, "")
    joints = _need(robot, "joints", path, "robot")
    if not isinstance(joints, list) or not joints or not all(isinstance(j, str) for j in joints):
        raise _fail(path, "robot.joints", "is not a non-empty list of joint names")
    n = len(joints)
    session = _need(result, "session", path, "")
    for key in ("path", "sha256"):
        if not isinstance(_need(session, key, path, "session"), str):
            raise _fail(path, f"session.{key}", "is not a string")
    if not isinstance(_need(session, "samples", path, "session"), int):
        raise _fail(path, "session.samples", "is not an integer")
    if not _num(_need(session, "duration_s", path, "session")):
        raise _fail(path, "session.duration_s", "is not a finite number")
    prep = _need(result, "preprocessing", path, "")
    for key in PREPROCESSING_KEYS:
        _need(prep, key, path, "preprocessing")
    base = _need(result, "base", path, "")
    rank = _need(base, "rank", path, "base")
    if not isinstance(rank, int) or rank < 1:
        raise _fail(path, "base.rank", "is not a positive integer")
    names = _need(base, "names", path, "base")
    if not isinstance(names, list) or len(names) != rank:
        raise _fail(path, "base.names", f"is not a list of {rank} names")
    if not _num(_need(base, "condition_number", path, "base")):
        raise _fail(path, "base.condition_number", "is not a finite number")
    methods = _need(result, "methods", path, "")
    if not isinstance(methods, Mapping) or not methods:
        raise _fail(path, "methods", "is not a non-empty object")
    for m, rec in methods.items():
        where = f"methods.{m}"
        if m != m.lower():
            raise _fail(path, where, "is not a lower-case method name")
        params = _need(rec, "parameters", path, where)
        if not isinstance(params, list):
            raise _fail(path, f"{where}.parameters", "is not a list")
        for k, e in enumerate(params):
            if not (isinstance(e, Mapping) and isinstance(e.get("joint"), str)
                    and isinstance(e.get("name"), str) and _num(e.get("value"))):
                raise _fail(path, f"{where}.parameters[{k}]",
                            "is not a {joint, name, value} object with a finite value")
        if "model" not in rec:
            parameter_vector(result, m, path)
        _num_list(_need(rec, "base", path, where), rank, path, f"{where}.base")
        _num_list(_need(rec, "base_std", path, where), rank, path, f"{where}.base_std")
        _num_list(_need(rec, "train_rms", path, where), n, path, f"{where}.train_rms")
        if not _num(_need(rec, "seconds", path, where)):
            raise _fail(path, f"{where}.seconds", "is not a finite number")
        _check_consistency_fields(rec, rank, path, where)
        if m == "wls-ga":
            ga = _need(rec, "ga", path, where)
            for key in GA_KEYS:
                _need(ga, key, path, f"{where}.ga")
            _num_list(ga["best_fitness"], None, path, f"{where}.ga.best_fitness")
    validation = _need(result, "validation", path, "")
    if not isinstance(validation, list):
        raise _fail(path, "validation", "is not a list")
    for k, v in enumerate(validation):
        where = f"validation[{k}]"
        for key in ("session", "label"):
            if not isinstance(_need(v, key, path, where), str):
                raise _fail(path, f"{where}.{key}", "is not a string")
        rms = _need(v, "rms", path, where)
        if not isinstance(rms, Mapping):
            raise _fail(path, f"{where}.rms", "is not an object")
        for m, values in rms.items():
            _num_list(values, n, path, f"{where}.rms.{m}")
        imp = _need(v, "improvement_vs_wls_pct", path, where)
        if not isinstance(imp, Mapping):
            raise _fail(path, f"{where}.improvement_vs_wls_pct", "is not an object")
        for m, values in imp.items():
            _num_list(values, n, path, f"{where}.improvement_vs_wls_pct.{m}")


def _check_consistency_fields(rec: Mapping[str, Any], rank: int, path: Path | str,
                              where: str) -> None:
    """The contract's optional friction/consistency fields, when present, are well formed."""
    pc = rec.get("physically_consistent")
    if pc is not None and not isinstance(pc, bool):
        raise _fail(path, f"{where}.physically_consistent", "is not true or false")
    bad = rec.get("inconsistent")
    if bad is not None and not (isinstance(bad, list) and all(
            isinstance(e, Mapping) and isinstance(e.get("joint"), str)
            and isinstance(e.get("what"), str) for e in bad)):
        raise _fail(path, f"{where}.inconsistent", "is not a list of {joint, what} objects")
    if pc is False and not bad:
        raise _fail(path, f"{where}.inconsistent", "is empty for an inconsistent method")
    rel = rec.get("base_rel_std_pct")
    if rel is not None and not (isinstance(rel, list) and len(rel) == rank
                                and all(v is None or _num(v) for v in rel)):
        raise _fail(path, f"{where}.base_rel_std_pct",
                    f"is not a list of {rank} finite numbers (or null)")


def write_result(path: str | os.PathLike[str], result: Mapping[str, Any]) -> Path:
    """Validate ``result`` and write it as JSON atomically (temp file, fsync, rename)."""
    p = Path(path)
    validate_result(result, p)
    try:
        text = json.dumps(result, indent=2, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ResultError(f"{p}: the result cannot be written as JSON ({exc}).") from exc
    return write_text_atomic(p, text + "\n")


def read_result(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate a ``result.json``; raise :class:`ResultError` when it is broken."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ResultError(f"{p}: no such result file.") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultError(f"{p}: cannot read the result file ({exc}).") from exc
    try:
        result = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ResultError(f"{p}: not valid JSON ({exc}).") from exc
    validate_result(result, p)
    return dict(result)
