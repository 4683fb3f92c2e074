"""``ident run``: session -> preprocessing -> base regressor -> OLS / WLS / WLS-GA -> result.

The regressor is built in chunks of :data:`CHUNK` samples, reduced to the base
columns and streamed into :class:`ident.lsq.LSQBuilder`, so memory does not grow
with the session's length: the session is preprocessed block by block
(:meth:`ident.preprocess.PrepPlan.chunks`) straight from the file
(:func:`ident.session.open_session`): no ``(N, n)`` column of the session is held whole.
Validation sessions are read with the same robot model and preprocessed with the
same (resolved) settings; their torque RMS per joint and method, and the
improvement over WLS, are the paper's Tables 2 and 3.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import ident
from ident.config import PreprocessSettings
from ident.errors import ConfigError, InputError
from ident.params import I_FC, N_PARAMS, full_names
from ident.preprocess import Prepared, plan_preprocess
from ident.quality import assess, thresholds
from ident.result import RESULT_FORMAT, parameter_list, write_result
from ident.session import robot_for_session
from ident.session_stream import open_session

__all__ = [
    "CHUNK",
    "METHODS",
    "PLOT_POINTS",
    "ValidationData",
    "base_blocks",
    "predict_prepared",
    "run",
]

log = logging.getLogger(__name__)

#: Samples per regressor block (memory per block: CHUNK · n · 13n · 8 bytes).
CHUNK = 2000
#: Method keys in the result, in report order.
METHODS = ("ols", "wls", "wls-ga")
#: At most this many samples of each validation set are kept for the torque plots.
PLOT_POINTS = 4000


@dataclass
class ValidationData:
    """Measured and predicted torque of one validation set, thinned for plotting."""

    label: str
    path: Path
    t: np.ndarray
    measured: np.ndarray
    predicted: dict[str, np.ndarray] = field(default_factory=dict)


def base_blocks(
    robot: Any, base: Any, prep: Prepared, *, chunk: int = CHUNK, progress: bool = False
) -> Iterator[tuple[slice, np.ndarray]]:
    """Yield ``(rows, Yb)``: base regressor blocks ``(len(rows), n, rank)`` of ``prep``.

    The Coulomb columns take ``prep.coulomb`` (``sign(dq)``, filtered like tau when the
    settings say so) so the model matches the filtered torque.
    """
    from ident.regressor import regressor_chunks

    n = robot.n
    rows_j = np.arange(n)
    cols_fc = N_PARAMS * rows_j + I_FC
    for rows, y in regressor_chunks(
        robot, prep.q, prep.dq, prep.ddq, chunk=chunk, progress=progress
    ):
        y[:, rows_j, cols_fc] = prep.coulomb[rows]
        yield rows, base.reduce(y)


def predict_prepared(robot: Any, parameters: np.ndarray, prep: Prepared, *,
                     chunk: int = CHUNK) -> np.ndarray:
    """Joint torque ``(M, n)`` N·m of the full ``(13n,)`` parameters on preprocessed states.

    Uses the same Coulomb regressor as the identification (``prep.coulomb``), so the
    prediction is comparable with the filtered measured torque ``prep.tau``.
    """
    from ident.regressor import regressor_chunks

    p = np.asarray(parameters, dtype=float)
    n = robot.n
    rows_j = np.arange(n)
    cols_fc = N_PARAMS * rows_j + I_FC
    out = np.empty(prep.q.shape)
    for rows, y in regressor_chunks(robot, prep.q, prep.dq, prep.ddq, chunk=chunk):
        y[:, rows_j, cols_fc] = prep.coulomb[rows]
        out[rows] = y @ p
    return out


def _estimate(method: str, lsq: Any, done: dict[str, Any], ga: Any, progress: bool) -> Any:
    from ident.estimators import ols, wls, wls_ga

    if method == "ols":
        return ols(lsq)
    if method == "wls":
        return wls(lsq)
    if "wls" not in done:  # the GA searches around the WLS estimate
        done["wls"] = wls(lsq)
    return wls_ga(lsq, done["wls"], ga, progress=progress)


def _finite_or_zero(values: Any) -> list[float]:
    return [float(x) if math.isfinite(x) else 0.0 for x in np.asarray(values, dtype=float)]


def _finite_or_none(values: Any) -> list[float | None]:
    return [float(x) if math.isfinite(x) else None for x in np.asarray(values, dtype=float)]


def _ga_record(est: Any) -> dict[str, Any]:
    extra = dict(getattr(est, "extra", {}) or {})
    rec = {k: v for k, v in extra.items() if _jsonable(v)}
    rec["best_fitness"] = [float(x) for x in extra.get("best_fitness", [])]
    return rec


def _jsonable(v: Any) -> bool:
    if isinstance(v, bool | int | str) or v is None:
        return True
    if isinstance(v, float):
        return math.isfinite(v)
    if isinstance(v, list | tuple):
        return all(_jsonable(x) for x in v)
    return False


def _check_outputs(out_dir: Path, inputs: Sequence[Path]) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"{out_dir}: the output folder is an existing file.")
    resolved = {p.resolve() for p in inputs}
    for name in ("result.json", "report.md"):
        if (out_dir / name).resolve() in resolved:
            raise ConfigError(f"{out_dir / name}: output would overwrite an input file.")


def run(
    session_path: str | os.PathLike[str],
    *,
    robot_urdf: str | os.PathLike[str] | None = None,
    out_dir: str | os.PathLike[str],
    settings: PreprocessSettings | None = None,
    validations: Sequence[tuple[str, str | os.PathLike[str]]] = (),
    methods: Sequence[str] = METHODS,
    ga: Any = None,
    progress: bool = True,
    plots: bool = True,
    chunk: int = CHUNK,
    base_seed: int = 0,
    phase: str | None = None,
) -> dict[str, Any]:
    """Identify the robot's base parameters from one session and validate them.

    Writes ``result.json`` (``dynid.result/1``), ``report.md`` and (unless ``plots`` is
    false) PNG figures into ``out_dir``, and returns the result object. ``phase``: use
    only the rows of that ``phase`` (e.g. ``trajectory`` in ``daq`` sessions) of the
    session and of every validation set. Raises
    :class:`ident.errors.InputError` subclasses for bad files or settings and
    :class:`ident.errors.IdentificationError` when the data do not identify the model.
    """
    from ident.base import compute_base
    from ident.lsq import LSQBuilder

    settings = settings or PreprocessSettings()
    asked = [m.lower() for m in methods]
    unknown = [m for m in asked if m not in METHODS]
    methods = tuple(m for m in METHODS if m in asked)
    if unknown or not methods:
        raise ConfigError(
            f"unknown method {unknown[0] if unknown else '(none)'!r}; choose from "
            f"{', '.join(METHODS)}."
        )
    session_path = Path(session_path)
    out = Path(out_dir)
    labels = [lab for lab, _ in validations]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"validation labels must be unique, got {', '.join(labels)}.")
    _check_outputs(out, [session_path, *(Path(p) for _, p in validations)])
    if ga is None and "wls-ga" in methods:
        from ident.estimators import GASettings

        ga = GASettings()
    t_start = time.perf_counter()

    robot = robot_for_session(session_path, robot_urdf)
    session = open_session(session_path, robot, phase=phase)
    plan = plan_preprocess(session, settings)
    notes: list[str] = list(session.notes) + list(plan.notes)
    session_record: dict[str, Any] = {
        "path": str(session_path),
        "sha256": session.sha256,
        "samples": session.samples,
        "duration_s": session.duration_s,
        "valid_samples": session.valid_samples,
        "notes": notes,
    }
    recorded = session.meta.get("robot")
    sha = recorded.get("urdf_sha256") if isinstance(recorded, dict) else None
    if isinstance(sha, str) and sha and sha != robot.urdf_sha256:
        notes.append(
            f"{session_path.name} was recorded with another URDF (sha256 {sha[:12]}…) than "
            f"the one identified with ({robot.urdf_sha256[:12]}…)."
        )
    for note in notes:
        log.info("%s", note)
    quality = {**plan.quality, "thresholds": thresholds()}
    warnings = assess(plan.quality, plan.info["time_base"], robot.joint_names)
    for w in warnings:  # in result.json and the report; the CLI prints them after the run
        log.info("%s: warning: %s", session_path.name, w)
    log.info("%s: %d samples after preprocessing (%s)", session_path.name, plan.samples,
             plan.info)
    base = compute_base(robot, seed=base_seed)
    builder = LSQBuilder(robot.n, base.rank)
    with tqdm(total=plan.samples, desc="regressor", unit="sample", file=sys.stderr,
              disable=not progress) as bar:
        for block in plan.chunks():  # preprocessed block by block: memory stays bounded
            for rows, yb in base_blocks(robot, base, block, chunk=chunk):
                builder.add(yb, block.tau[rows])
                bar.update(rows.stop - rows.start)
    lsq = builder.build()
    m_samples, prep_info, prep_settings = plan.samples, plan.info, plan.settings
    del plan, session  # only the normal-equation factors are needed from here on
    records: dict[str, Any] = {}
    betas: dict[str, np.ndarray] = {}
    done: dict[str, Any] = {}
    for m in methods:
        est = _estimate(m, lsq, done, ga, progress)
        done[m] = est
        beta = np.asarray(est.base, dtype=float)
        betas[m] = beta
        train_rms = np.sqrt(np.asarray(lsq.residual_ss(beta), dtype=float) / m_samples)
        rec: dict[str, Any] = {
            "parameters": parameter_list(robot.joint_names, base.to_full(beta)),
            "base": [float(x) for x in beta],
        }
        if est.base_std is not None:
            rec["base_std"] = _finite_or_zero(est.base_std)
            rec["base_rel_std_pct"] = _finite_or_none(est.relative_std_pct())
            rec["base_std_source"] = m
        elif "wls" in done and done["wls"].base_std is not None:
            # the GA gives none; its search box is scaled by the WLS ones
            rec["base_std"] = _finite_or_zero(done["wls"].base_std)
            rec["base_std_source"] = "wls"
        else:
            rec["base_std"] = [0.0] * base.rank
            rec["base_std_source"] = "none (the method gives no standard deviation)"
        rec["train_rms"] = [float(x) for x in train_rms]
        rec["seconds"] = float(est.seconds)
        if m == "wls-ga":
            rec["ga"] = _ga_record(est)
        else:
            rec["extra"] = {k: v for k, v in dict(est.extra or {}).items() if _jsonable(v)}
        records[m] = rec

    val_records: list[dict[str, Any]] = []
    val_data: list[ValidationData] = []
    val_settings = replace(prep_settings, rate_hz=settings.rate_hz)
    for label, vpath in validations:
        rec, data = _validate(robot, base, betas, label, Path(vpath), val_settings, chunk,
                              phase)
        val_records.append(rec)
        val_data.append(data)

    fn = full_names(robot.joint_names)
    result: dict[str, Any] = {
        "format": RESULT_FORMAT,
        "tool_version": ident.__version__,
        "robot": {
            "name": robot.name,
            "urdf": str(robot.urdf_path),
            "urdf_sha256": robot.urdf_sha256,
            "joints": list(robot.joint_names),
            "locked": [list(x) for x in getattr(robot, "locked", ())],
        },
        "session": session_record,
        "preprocessing": {**prep_info, "phase": phase, "settings": prep_settings.to_dict()},
        "base": {
            "rank": base.rank,
            "names": list(base.names),
            "independent": [fn[c] for c in base.independent],
            "condition_number": float(_condition_number(lsq)),
        },
        "methods": records,
        "validation": val_records,
        "data_quality": quality,
        "warnings": warnings + [f"validation set {v['label']!r}: {w}" for v in val_records
                                for w in v.get("warnings", [])],
        "seconds_total": time.perf_counter() - t_start,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_result(out / "result.json", result)
    figures: list[str] = []
    if plots:
        from ident import plots as plotting

        figures = plotting.write_all(out, result, val_data)
    from ident.report import write_report

    write_report(out / "report.md", result, figures)
    return result


def _condition_number(lsq: Any) -> float:
    """2-norm condition number of the stacked (unweighted) base regressor of all joints."""
    a, _ = lsq.stacked()
    sv = np.linalg.svd(a, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def _validate(
    robot: Any,
    base: Any,
    betas: dict[str, np.ndarray],
    label: str,
    path: Path,
    settings: PreprocessSettings,
    chunk: int,
    phase: str | None,
) -> tuple[dict[str, Any], ValidationData]:
    try:
        session = open_session(path, robot, phase=phase)
        plan = plan_preprocess(session, settings)
    except InputError as exc:
        raise type(exc)(f"validation set {label!r}: {exc}") from exc
    n = robot.n
    ss = {m: np.zeros(n) for m in betas}
    tau_ss = np.zeros(n)
    m_samples = plan.samples
    step = max(1, math.ceil(m_samples / PLOT_POINTS))
    keep = np.arange(0, m_samples, step)
    data = ValidationData(label, path, np.empty(keep.shape[0]), np.empty((keep.shape[0], n)))
    pred_keep = {m: np.empty((keep.shape[0], n)) for m in betas}
    pos = 0
    for block in plan.chunks():
        for rows, yb in base_blocks(robot, base, block, chunk=chunk):
            tau = block.tau[rows]
            start, stop = pos + rows.start, pos + rows.stop
            sel = (keep >= start) & (keep < stop)
            local = keep[sel] - pos
            data.t[sel], data.measured[sel] = block.t[local], block.tau[local]
            tau_ss += np.sum(tau**2, axis=0)
            for m, beta in betas.items():
                pred = yb @ beta
                ss[m] += np.sum((tau - pred) ** 2, axis=0)
                pred_keep[m][sel] = pred[keep[sel] - start]
        pos += block.samples
    data.predicted = pred_keep
    rms = {m: np.sqrt(v / m_samples) for m, v in ss.items()}
    imp: dict[str, list[float]] = {}
    if "wls" in rms:
        ref = rms["wls"]
        for m, v in rms.items():
            if m != "wls":
                with np.errstate(divide="ignore", invalid="ignore"):
                    pct = np.where(ref > 0, (ref - v) / ref * 100.0, 0.0)
                imp[m] = [float(x) for x in pct]
    record = {
        "session": str(path),
        "label": label,
        "sha256": session.sha256,
        "samples": session.samples,
        "rms": {m: [float(x) for x in v] for m, v in rms.items()},
        "torque_rms": [float(x) for x in np.sqrt(tau_ss / m_samples)],
        "improvement_vs_wls_pct": imp,
        "preprocessing": plan.info,
        "data_quality": plan.quality,
        "warnings": assess(plan.quality, plan.info["time_base"], robot.joint_names),
    }
    return record, data
