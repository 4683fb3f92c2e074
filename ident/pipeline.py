"""``ident run``: session -> preprocessing -> base regressor -> OLS / WLS / WLS-GA -> result.

The regressor is built in chunks of :data:`CHUNK` samples, reduced to the base
columns and streamed into :class:`ident.estimators.lsq.LSQBuilder`, so memory does not grow
with the session's length: the session is preprocessed block by block
(:meth:`ident.prep.preprocess.PrepPlan.chunks`) straight from the file
(:func:`ident.session.files.open_session`): no ``(N, n)`` column of the session is held whole.
Validation sessions are read with the same robot model and preprocessed with the
same (resolved) settings; their torque RMS per joint and method, and the
improvement over WLS, are the paper's Tables 2 and 3.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import ident
from ident.api import (
    METHODS,
    PLOT_POINTS,
    ValidationData,
    check_methods,
    friction_settings,
    identify_plan,
)
from ident.config import PreprocessSettings
from ident.errors import ConfigError, InputError
from ident.model.friction import FrictionModel
from ident.model.params import I_FC, N_PARAMS
from ident.prep.preprocess import Prepared, plan_preprocess
from ident.result import RESULT_FORMAT, write_result
from ident.session.files import robot_for_session
from ident.session.quality import assess, thresholds
from ident.session.stream import open_session

__all__ = [
    "CHUNK",
    "METHODS",
    "PLOT_POINTS",
    "ValidationData",
    "base_blocks",
    "identify_session",
    "predict_prepared",
    "run",
]

log = logging.getLogger(__name__)

#: Samples per regressor block (memory per block: CHUNK · n · 13n · 8 bytes).
CHUNK = 2000


def base_blocks(
    robot: Any, base: Any, prep: Prepared, *, chunk: int = CHUNK, progress: bool = False
) -> Iterator[tuple[slice, np.ndarray]]:
    """Yield ``(rows, Yb)``: base regressor blocks ``(len(rows), n, rank)`` of ``prep``.

    The Coulomb columns take ``prep.coulomb`` (``sign(dq)``, filtered like tau when the
    settings say so) so the model matches the filtered torque.
    """
    from ident.model.regressor import regressor_chunks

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
    from ident.model.regressor import regressor_chunks

    p = np.asarray(parameters, dtype=float)
    n = robot.n
    rows_j = np.arange(n)
    cols_fc = N_PARAMS * rows_j + I_FC
    out = np.empty(prep.q.shape)
    for rows, y in regressor_chunks(robot, prep.q, prep.dq, prep.ddq, chunk=chunk):
        y[:, rows_j, cols_fc] = prep.coulomb[rows]
        out[rows] = y @ p
    return out


def _check_outputs(out_dir: Path, inputs: Sequence[tuple[str, Path]]) -> None:
    """Before any identification work: the outputs are no input (symbolic and hard links
    resolved), the folder is one, and it (or the nearest folder that exists, where it
    will be made) takes a new file."""
    from ident.kit.paths import check_folder_writable, check_outputs

    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"{out_dir}: the output folder is an existing file.")
    outputs = {"result file": out_dir / "result.json", "report": out_dir / "report.md"}
    check_outputs(outputs, inputs, writable=False)
    folder = out_dir
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    check_folder_writable(folder)


def run(
    session_path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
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
    friction: Any = None,
    pc_bound: float | None = None,
    cv_folds: int = 0,
    locked: Mapping[str, float] | None = None,
    prior_hold_pct: float | None = None,
) -> dict[str, Any]:
    """Identify the robot's base parameters from one session (or several, stacked: each
    with its own preprocessing and per-joint weights, ``sessions`` and a leave-one-session-out
    ``session_cross_validation`` in the result; ``session`` is the first's) and validate.

    Writes ``result.json`` (``dynid.result/1``), ``report.md`` and (unless ``plots`` is
    false) PNG figures into ``out_dir``, and returns the result object. ``phase``: use
    only the rows of that ``phase`` (e.g. ``trajectory`` in ``daq`` sessions) of the
    session and of every validation set. ``friction``: an
    :class:`ident.model.friction.FrictionModel` (default: the paper's ``fc·sign(dq) + fv·dq``);
    a Stribeck term with unknown ``vs`` costs a second pass over the session (the
    GA stage of :mod:`ident.estimators.stribeck` picks ``vs`` in between). ``cv_folds``:
    k-fold cross-validation over trajectory periods (``cross_validation`` in the result).
    ``locked``: position (rad, or m) of each model joint the session does not record; a
    session naming fewer joints than the model is refused unless every missing joint is
    locked here (recorded in the result's ``robot.locked``, which ``ident predict``
    reuses). Raises
    :class:`ident.errors.InputError` subclasses for bad files or settings and
    :class:`ident.errors.IdentificationError` when the data do not identify the model.
    """
    paths = _session_paths(session_path)
    out = Path(out_dir)
    labels = [lab for lab, _ in validations]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"validation labels must be unique, got {', '.join(labels)}.")
    _check_outputs(out, [*(("session", p) for p in paths),
                         *((f"validation session {lab!r}", Path(p)) for lab, p in validations),
                         *(() if robot_urdf is None else (("URDF", Path(robot_urdf)),))])
    result, val_data = identify_session(
        paths, robot_urdf=robot_urdf, settings=settings, validations=validations,
        methods=methods, ga=ga, progress=progress, chunk=chunk, base_seed=base_seed,
        phase=phase, friction=friction, pc_bound=pc_bound, cv_folds=cv_folds, locked=locked,
        prior_hold_pct=prior_hold_pct)
    out.mkdir(parents=True, exist_ok=True)
    write_result(out / "result.json", result)
    figures: list[str] = []
    if plots:
        from ident.report import plots as plotting
        figures = plotting.write_all(out, result, val_data)
    from ident.report.markdown import write_report

    write_report(out / "report.md", result, figures)
    return result


def _session_paths(
        session_path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> list[Path]:
    """One session or several (stacked), each once."""
    paths = ([Path(session_path)] if isinstance(session_path, str | os.PathLike)
             else [Path(p) for p in session_path])
    if not paths:
        raise ConfigError("no session file given.")
    if len(set(paths)) != len(paths):
        raise ConfigError("a session file is given twice.")
    return paths


def identify_session(
    session_path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    *,
    robot_urdf: str | os.PathLike[str] | None = None,
    settings: PreprocessSettings | None = None,
    validations: Sequence[tuple[str, str | os.PathLike[str]]] = (),
    methods: Sequence[str] = METHODS,
    ga: Any = None,
    progress: bool = False,
    chunk: int = CHUNK,
    base_seed: int = 0,
    phase: str | None = None,
    friction: Any = None,
    pc_bound: float | None = None,
    cv_folds: int = 0,
    locked: Mapping[str, float] | None = None,
    prior_hold_pct: float | None = None,
) -> tuple[dict[str, Any], list[ValidationData]]:
    """The result object of one session (as :func:`run` writes it) and the validation
    data for its plots, without writing anything (``ident fleet`` writes the result
    itself). Arguments and errors as :func:`run`."""
    friction = friction or FrictionModel()
    settings = friction_settings(settings, friction)
    methods = check_methods(methods)
    paths = _session_paths(session_path)
    session_path = paths[0]
    t_start = time.perf_counter()

    robot = robot_for_session(session_path, robot_urdf, locked=dict(locked or {}))
    plans, records = [], []
    warnings: list[str] = []
    quality: dict[str, Any] = {}
    for k, spath in enumerate(paths):
        session = open_session(spath, robot, phase=phase)
        plan = plan_preprocess(session, settings)  # each session its own preprocessing
        notes: list[str] = list(session.notes) + list(plan.notes)
        rec: dict[str, Any] = {
            "path": str(spath),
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
                f"{spath.name} was recorded with another URDF (sha256 {sha[:12]}…) than "
                f"the one identified with ({robot.urdf_sha256[:12]}…)."
            )
        for note in notes:
            log.info("%s", note)
        q_rec = {**plan.quality, "thresholds": thresholds()}
        w_s = assess(plan.quality, plan.info["time_base"], robot.joint_names)
        for w in w_s:  # in result.json and the report; the CLI prints them after the run
            log.info("%s: warning: %s", spath.name, w)
        log.info("%s: %d samples after preprocessing (%s)", spath.name, plan.samples,
                 plan.info)
        if k == 0:
            quality = q_rec
            warnings += w_s
        else:
            rec["preprocessing"] = plan.info
            rec["data_quality"] = q_rec
            warnings += [f"session {spath.name}: {w}" for w in w_s]
        plans.append(plan)
        records.append(rec)
    session_record = records[0]
    vals = []
    for label, vpath in validations:
        try:
            vals.append((label, open_session(Path(vpath), robot, phase=phase)))
        except InputError as exc:
            raise type(exc)(f"validation set {label!r}: {exc}") from exc
    ident_ = identify_plan(robot, plans if len(plans) > 1 else plans[0], methods=methods,
                           friction=friction, ga=ga,
                           pc_bound=pc_bound, validations=vals, rate_hz=settings.rate_hz,
                           chunk=chunk, base_seed=base_seed, progress=progress,
                           cv_folds=cv_folds, prior_hold_pct=prior_hold_pct)
    del plans, plan, session
    result: dict[str, Any] = {
        "format": RESULT_FORMAT,
        "tool_version": ident.__version__,
        "robot": {
            "name": robot.name,
            "urdf": str(robot.urdf_path),
            "urdf_sha256": robot.urdf_sha256,
            "joints": list(robot.joint_names),
            "locked": {str(n): float(v) for n, v in getattr(robot, "locked", ())},
        },
        "session": session_record,
        "preprocessing": {**ident_.preprocessing, "phase": phase,
                          "settings": ident_.settings.to_dict()},
        "base": ident_.base,
        "methods": ident_.methods,
        "validation": ident_.validation,
        **({"cross_validation": ident_.cross_validation} if ident_.cross_validation else {}),
        **({"friction_selection": ident_.friction_selection}
           if ident_.friction_selection else {}),
        **({"sessions": [{**r, "weights": w} for r, w in
                         zip(records, ident_.sessions["weights"], strict=True)],
            "session_cross_validation": {**ident_.sessions["cross_validation"],
                                         "weighting": ident_.sessions["weighting"]}}
           if ident_.sessions else {}),
        "data_quality": quality,
        "warnings": warnings + list(ident_.notes)
        + [f"validation set {v['label']!r}: {w}"
           for v in ident_.validation for w in v.get("warnings", [])],
        "seconds_total": time.perf_counter() - t_start,
    }
    return result, ident_.val_data
