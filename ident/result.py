"""``result.json`` files (``dynid.result/1``, ``../shared/RESULT_FORMAT.md``).

:func:`write_result` validates a result object and writes it atomically;
:func:`read_result` reads one back and raises :class:`ident.errors.ResultError`
(one sentence naming the file and the offending field) when it breaks the
contract. :func:`parameter_vector` turns a method's ``parameters`` list into the
``(13n,)`` contract-order vector by joint and parameter *name*, never by position.
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ident.errors import ResultError
from ident.kit.atomic import write_text_atomic
from ident.model.params import PARAM_NAMES

__all__ = [
    "OPTIONAL_PARAMS",
    "PREPROCESSING_KEYS",
    "RESULT_FORMAT",
    "offset_vector",
    "parameter_list",
    "parameter_vector",
    "read_result",
    "result_schema",
    "settings_of",
    "validate_result",
    "write_result",
]

RESULT_FORMAT = "dynid.result/1"
#: Fields every ``preprocessing`` object carries (the contract's example; the schema's
#: ``preprocessing.required``, which a test keeps equal).
PREPROCESSING_KEYS = ("filter", "order", "cutoff_hz", "zero_phase", "derivative", "trim_s",
                      "decimate")  # fmt: skip
#: Per-joint parameters a method may add beyond the 13 (contract: ``fo``, a constant offset).
OPTIONAL_PARAMS = ("fo",)


def _fail(path: Path | str, where: str, what: str) -> ResultError:
    return ResultError(f"{path}: {where} {what}.")


def _num(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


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


#: The JSON Schema of ``dynid.result/1``, shipped in the package (``docs/result.schema.json``
#: in the source tree, beside ``RESULT_FORMAT.md``).
SCHEMA_RESOURCE = "result.schema.json"

_TYPE_WORDS = {"object": "an object", "array": "a list", "string": "a string",
               "integer": "an integer", "number": "a number", "boolean": "true or false",
               "null": "null"}  # fmt: skip


def result_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a result file, as shipped with the package."""
    return dict(_validator().schema)


@functools.lru_cache(maxsize=1)
def _validator() -> Any:
    import jsonschema

    text = resources.files("ident").joinpath(SCHEMA_RESOURCE).read_text(encoding="utf-8")
    schema = json.loads(text)
    base = jsonschema.Draft202012Validator
    base.check_schema(schema)
    # JSON Schema's integer includes 1.0; a count in a result file is a JSON integer
    checker = base.TYPE_CHECKER.redefine(
        "integer", lambda _c, x: isinstance(x, int) and not isinstance(x, bool)
    )
    return jsonschema.validators.extend(base, type_checker=checker)(schema)


def _field(path: Sequence[Any]) -> str:
    """``methods.wls.train_rms`` / ``validation[0].rms.ols`` for a JSON path."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _schema_sentence(path: Path | str, err: Any) -> ResultError:
    """One sentence for a jsonschema error: the file, the offending field, what is wrong."""
    where = _field(list(err.absolute_path))
    kind, expected = err.validator, err.validator_value
    if kind == "required":
        missing = next((k for k in expected if k not in err.instance), expected[0])
        return _fail(path, f"{where}.{missing}" if where else missing, "is missing")
    where = where or "the result"
    if kind == "type":
        kinds = [expected] if isinstance(expected, str) else list(expected)
        wanted = " or ".join(_TYPE_WORDS.get(k, k) for k in kinds)
        value = err.instance
        if isinstance(value, str | int | float | bool) or value is None:  # say what it is
            shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
            return _fail(path, where, f"is {shown}, not {wanted}")
        return _fail(path, where, f"is not {wanted}")
    if kind in ("minItems", "minProperties"):
        return _fail(path, where, "is empty")
    if kind == "minimum":
        return _fail(path, where, f"is below {expected}")
    if kind == "const":
        return _fail(path, where, f"is {err.instance!r}, expected {expected!r}")
    return _fail(path, where, f"does not follow the schema ({err.message})")


def validate_result(result: Any, path: Path | str = "result.json") -> None:
    """Check a result object against ``dynid.result/1``; raise :class:`ResultError` if not.

    The structure (required fields, types) is checked against the shipped JSON Schema
    (:func:`result_schema`); then what a schema cannot express: list lengths matching the
    joint count and base rank, finite numbers, every parameter of every joint present
    once, lower-case method names, an inconsistent method naming what is inconsistent.
    """
    import jsonschema

    if not isinstance(result, Mapping):
        raise ResultError(f"{path}: the result is not a JSON object.")
    fmt = result.get("format")
    if fmt != RESULT_FORMAT:
        raise ResultError(f"{path}: format is {fmt!r}, expected {RESULT_FORMAT!r}.")
    err = jsonschema.exceptions.best_match(_validator().iter_errors(result))
    if err is not None:
        raise _schema_sentence(path, err)
    n = len(result["robot"]["joints"])
    if not _num(result["session"]["duration_s"]):
        raise _fail(path, "session.duration_s", "is not a finite number")
    base = result["base"]
    rank = base["rank"]
    if len(base["names"]) != rank:
        raise _fail(path, "base.names", f"is not a list of {rank} names")
    if not _num(base["condition_number"]):
        raise _fail(path, "base.condition_number", "is not a finite number")
    for m, rec in result["methods"].items():
        where = f"methods.{m}"
        if m != m.lower():
            raise _fail(path, where, "is not a lower-case method name")
        for k, e in enumerate(rec["parameters"]):
            if not _num(e["value"]):
                raise _fail(path, f"{where}.parameters[{k}]",
                            "is not a {joint, name, value} object with a finite value")
        if "model" not in rec:
            parameter_vector(result, m, path)
        _num_list(rec["base"], rank, path, f"{where}.base")
        _num_list(rec["base_std"], rank, path, f"{where}.base_std")
        _num_list(rec["train_rms"], n, path, f"{where}.train_rms")
        if not _num(rec["seconds"]):
            raise _fail(path, f"{where}.seconds", "is not a finite number")
        _check_consistency_fields(rec, rank, path, where)
        if m == "wls-ga":
            _num_list(rec["ga"]["best_fitness"], None, path, f"{where}.ga.best_fitness")
    for k, v in enumerate(result["validation"]):
        where = f"validation[{k}]"
        for m, values in v["rms"].items():
            _num_list(values, n, path, f"{where}.rms.{m}")
        for m, values in v["improvement_vs_wls_pct"].items():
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
