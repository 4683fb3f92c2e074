"""The array API: identify a robot's dynamic parameters from numpy arrays.

:func:`identify` takes stacked ``(N, n)`` arrays (times, positions, torques, optional
drive velocities), preprocesses them exactly as ``ident run`` does a session file
(:mod:`ident.prep.preprocess`), builds the (friction-extended) base regressor, runs the
asked methods and validates on further arrays; it returns an :class:`Identification`
(settings, estimates per method, validation). :func:`identify_plan` is the shared
core over a preprocessing plan; :func:`ident.pipeline.run` is the file wrapper that
opens sessions, calls it and writes ``result.json``, the plots and the report.

``Identification.result`` holds the very method and validation records
``result.json`` carries, so a controller can go from arrays to
:class:`ident.model.dynamic.DynamicModel` without files (:meth:`Identification.model`).
"""

from __future__ import annotations

import hashlib
import logging
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ident.config import PreprocessSettings
from ident.errors import ConfigError
from ident.model.design import Design, parameter_record
from ident.model.friction import FrictionModel
from ident.model.params import full_names
from ident.prep.preprocess import plan_preprocess
from ident.report.markdown import BAD_REL_STD_PCT
from ident.result import parameter_list
from ident.validation import PLOT_POINTS, ValidationData, validate

__all__ = [
    "ALL_METHODS",
    "METHODS",
    "PLOT_POINTS",
    "Identification",
    "ValidationData",
    "identify",
    "identify_plan",
]

log = logging.getLogger(__name__)

#: Method keys in the result, in report order (the paper's three are the default).
METHODS = ("ols", "wls", "wls-ga")
#: Methods beyond the paper, run when asked for (``--methods pc-wls``).
EXTRA_METHODS = ("pc-wls", "pc-wls-ga")
ALL_METHODS = METHODS + EXTRA_METHODS
#: Samples per regressor block.
CHUNK = 2000



@dataclass(frozen=True)
class Identification:
    """What one identification produced.

    Attributes:
        robot: the :class:`ident.model.robot.RobotModel`.
        design: the (friction-extended) base regressor (:class:`ident.model.design.Design`).
        settings: the resolved :class:`ident.config.PreprocessSettings`.
        preprocessing: the preprocessing record (``result.json``'s ``preprocessing``).
        base: the ``base`` record (rank, names, independent columns, condition number).
        methods: per method key, the record ``result.json`` carries (parameters, base,
            base_std, base_rel_std_pct, train_rms, consistency, model, ...).
        validation: one record per validation set (RMS per joint and method).
        cross_validation: k-fold record (held-out RMS per method and joint), if asked.
        samples: training samples used.
        seconds: wall time of the identification (s).
    """

    robot: Any
    design: Design
    settings: PreprocessSettings
    preprocessing: dict[str, Any]
    base: dict[str, Any]
    methods: dict[str, dict[str, Any]]
    validation: list[dict[str, Any]]
    samples: int
    seconds: float
    val_data: list[Any] = field(default_factory=list, repr=False)
    cross_validation: dict[str, Any] | None = None

    def base_estimate(self, method: str) -> np.ndarray:
        """``(width,)`` extended base parameters of ``method``."""
        return np.asarray(self._method(method)["base"], dtype=float)

    def parameters(self, method: str) -> np.ndarray:
        """The method's extended full vector (13n contract parameters, then the extras)."""
        from ident.model.design import extended_parameters

        return extended_parameters(self._as_result(), method)[1]

    def model(self, method: str) -> Any:
        """The :class:`ident.model.dynamic.DynamicModel` of ``method`` (feed-forward torque)."""
        from ident.model.dynamic import DynamicModel

        return DynamicModel.from_result(self._as_result(), method, robot=self.robot)

    def _method(self, method: str) -> dict[str, Any]:
        if method not in self.methods:
            raise ConfigError(f"method {method!r} was not run (ran {', '.join(self.methods)}).")
        return self.methods[method]

    def _as_result(self) -> dict[str, Any]:
        return {"robot": {"joints": list(self.robot.joint_names),
                          "urdf": str(self.robot.urdf_path)},
                "methods": self.methods}


def check_methods(methods: Sequence[str]) -> tuple[str, ...]:
    """The asked methods in report order; :class:`ConfigError` for an unknown one."""
    asked = [m.lower() for m in methods]
    unknown = [m for m in asked if m not in ALL_METHODS]
    out = tuple(m for m in ALL_METHODS if m in asked)
    if unknown or not out:
        raise ConfigError(
            f"unknown method {unknown[0] if unknown else '(none)'!r}; choose from "
            f"{', '.join(ALL_METHODS)}."
        )
    return out


def friction_settings(settings: PreprocessSettings | None, friction: FrictionModel
                      ) -> PreprocessSettings:
    """``settings`` with the friction model's Coulomb sign: the preprocessing builds the
    Coulomb regressor (parallel filtering), and predictions re-create it from these."""
    return replace(settings or PreprocessSettings(), coulomb_sign=friction.sign,
                   coulomb_v0=friction.v0)


def identify_plan(
    robot: Any,
    plan: Any,
    *,
    methods: Sequence[str] = METHODS,
    friction: FrictionModel | None = None,
    ga: Any = None,
    pc_bound: float | None = None,
    validations: Sequence[tuple[str, Any]] = (),
    rate_hz: float | None = None,
    chunk: int = CHUNK,
    base_seed: int = 0,
    progress: bool = False,
    cv_folds: int = 0,
) -> Identification:
    """The core of :func:`identify` and ``ident run`` over a preprocessing ``plan``.

    ``cv_folds``: k >= 2 adds k-fold cross-validation over trajectory periods
    (:mod:`ident.estimators.crossval`) of the LSQ methods asked (ols, wls, pc-wls; else wls).

    ``validations``: ``(label, session)`` pairs (:class:`ident.session.files.Session` or a
    streamed :class:`ident.session.stream.SessionFile`), preprocessed with the plan's
    resolved settings at ``rate_hz`` (``None``: each set's own rate).
    """
    from ident.model.base import compute_base

    t0 = time.perf_counter()
    methods = check_methods(methods)
    friction = friction or FrictionModel()
    if ga is None and ("wls-ga" in methods or "pc-wls-ga" in methods
                       or (friction.stribeck and friction.vs is None)):
        from ident.estimators import GASettings

        ga = GASettings()
    base = compute_base(robot, seed=base_seed)
    vs_search: dict[str, Any] | None = None
    if friction.stribeck and friction.vs is None:
        vs, vs_search = _search_stribeck(robot, base, friction, plan, ga, chunk, progress)
        design = Design(robot, base, friction, vs)
    else:
        design = Design(robot, base, friction,
                        friction.stribeck_velocity(None, robot.n) if friction.stribeck else None)
    if design.vs is not None:  # the preprocessing builds (and filters) the Stribeck column
        plan = replace(plan, settings=replace(plan.settings,
                                              stribeck_vs=tuple(float(v) for v in design.vs)))
    folds = _fold_builders(design, plan, cv_folds) if cv_folds else None
    lsq = _build_lsq(design, plan, chunk, progress, folds)
    m_samples, prep_info, prep_settings = plan.samples, plan.info, plan.settings
    del plan  # only the normal-equation factors are needed from here on
    records: dict[str, Any] = {}
    betas: dict[str, np.ndarray] = {}
    done: dict[str, Any] = {}
    checks: dict[str, Any] = {}
    for m in methods:
        est = _estimate(m, lsq, done, ga, progress, design, pc_bound)
        done[m] = est
        beta = np.asarray(est.base, dtype=float)
        betas[m] = beta
        train_rms = np.sqrt(np.asarray(lsq.residual_ss(beta), dtype=float) / m_samples)
        full = est.extra.get("full_parameters") if est.extra else None
        p_ext = np.asarray(full, dtype=float) if full is not None else design.to_full(beta)
        rec: dict[str, Any] = {
            "parameters": (parameter_list(robot.joint_names, p_ext)
                           if friction.is_default else
                           parameter_record(robot.joint_names, friction, p_ext, design.vs)),
            "base": [float(x) for x in beta],
        }
        rec.update(_consistency_record(design, beta, p_ext, robot.joint_names,
                                       full is not None, checks))
        if not friction.is_default:
            rec["model"] = _model_record(design, vs_search)
        std, source = est.base_std, m
        if std is None and "wls" in done and done["wls"].base_std is not None:
            # the GA and pc-wls give none: WLS's, the weights they use / the box they scale
            std, source = done["wls"].base_std, "wls"
        if std is not None:
            rec["base_std"] = _finite_or_zero(std)
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = np.where(beta == 0.0, np.inf, 100.0 * np.asarray(std) / np.abs(beta))
            rec["base_rel_std_pct"] = _finite_or_none(rel)
            rec["base_poorly_identified"] = [
                i for i, x in enumerate(np.asarray(rel, dtype=float)) if not x <= BAD_REL_STD_PCT]
            rec["base_std_source"] = source
        else:
            rec["base_std"] = [0.0] * design.width
            rec["base_std_source"] = "none (the method gives no standard deviation)"
        rec["train_rms"] = [float(x) for x in train_rms]
        rec["seconds"] = float(est.seconds)
        if m in ("wls-ga", "pc-wls-ga"):
            rec["ga"] = _ga_record(est)
        else:
            rec["extra"] = {k: v for k, v in dict(est.extra or {}).items()
                            if _jsonable(v) and k != "full_parameters"}
        records[m] = rec

    val_records: list[dict[str, Any]] = []
    val_data: list[ValidationData] = []
    val_settings = replace(prep_settings, rate_hz=rate_hz)
    for label, vsession in validations:
        rec, data = validate(design, betas, label, vsession, val_settings, chunk)
        val_records.append(rec)
        val_data.append(data)

    cv = _cross_validation(folds, design, methods, pc_bound) if folds is not None else None
    fn = full_names(robot.joint_names)
    base_rec = {
        "rank": design.width,
        "names": design.names,
        "independent": [fn[c] for c in base.independent],
        "condition_number": float(_condition_number(lsq)),
    }
    return Identification(
        robot=robot, design=design, settings=prep_settings, preprocessing=dict(prep_info),
        base=base_rec, methods=records, validation=val_records, samples=m_samples,
        seconds=time.perf_counter() - t0, val_data=val_data, cross_validation=cv,
    )


def _array_session(robot: Any, t: Any, q: Any, tau: Any, dq: Any, valid: Any,
                   rate_hz: float | None, name: str) -> Any:
    """A :class:`ident.session.files.Session` over arrays (checked shapes, in robot joint order)."""
    from ident.errors import SessionError
    from ident.session.files import Session

    n = robot.n
    t = np.asarray(t, dtype=float)
    arrs = {"q": np.asarray(q, dtype=float), "tau": np.asarray(tau, dtype=float)}
    if dq is not None:
        arrs["dq"] = np.asarray(dq, dtype=float)
    if t.ndim != 1:
        raise SessionError(f"{name}: t must have shape (N,), got {t.shape}.")
    for key, a in arrs.items():
        if a.shape != (t.shape[0], n):
            raise SessionError(f"{name}: {key} must have shape ({t.shape[0]}, {n}) for joints "
                               f"{list(robot.joint_names)}, got {a.shape}.")
    ok = np.ones(t.shape[0], dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if ok.shape != t.shape:
        raise SessionError(f"{name}: valid must have shape {t.shape}, got {ok.shape}.")
    if not np.all(np.diff(t) > 0):
        raise SessionError(f"{name}: t must increase strictly.")
    finite = np.isfinite(arrs["q"]).all(axis=1) & np.isfinite(arrs["tau"]).all(axis=1)
    ok = ok & finite
    h = hashlib.sha256()
    for a in (t, arrs["q"], arrs["tau"]):
        h.update(np.ascontiguousarray(a).tobytes())
    meta: dict[str, Any] = {"format": "dynid.session/1", "source": "arrays"}
    if rate_hz:
        meta["rate_hz"] = float(rate_hz)
    return Session(path=Path(name), sha256=h.hexdigest(), t=t, q=arrs["q"], tau=arrs["tau"],
                   dq=arrs.get("dq"), valid=ok, joint_names=tuple(robot.joint_names),
                   meta=meta)


def identify(
    robot: Any,
    t: Any,
    q: Any,
    tau: Any,
    *,
    dq: Any = None,
    valid: Any = None,
    rate_hz: float | None = None,
    settings: PreprocessSettings | None = None,
    methods: Sequence[str] = ("ols", "wls"),
    friction: FrictionModel | None = None,
    ga: Any = None,
    pc_bound: float | None = None,
    validations: Mapping[str, tuple[Any, Any, Any]] | None = None,
    base_seed: int = 0,
    cv_folds: int = 0,
) -> Identification:
    """Identify from arrays: ``t (N,)`` s, ``q (N, n)`` rad, ``tau (N, n)`` N·m.

    Args:
        robot: an :class:`ident.model.robot.RobotModel`, or a URDF path (all its movable joints).
        dq: optional drive velocity ``(N, n)`` rad/s (used with
            ``settings.use_drive_velocity``).
        valid: optional ``(N,)`` bool mask; rows with non-finite q or tau are invalid too.
        rate_hz: the nominal sample rate, if known (else the median interval's).
        settings: preprocessing settings (default: derived from the data, as ``ident run``).
        methods: any of ``ols, wls, wls-ga, pc-wls``.
        friction: the :class:`ident.model.friction.FrictionModel` (default: the paper's).
        validations: ``{label: (t, q, tau)}`` held-out arrays to validate on.
        cv_folds: k >= 2 for k-fold cross-validation (contiguous spans of the arrays).

    Raises :class:`ident.errors.InputError` for bad arrays or settings and
    :class:`ident.errors.IdentificationError` when the data do not identify the model.
    """
    if not hasattr(robot, "joint_names"):
        from ident.model.robot import load_robot

        robot = load_robot(robot)
    friction = friction or FrictionModel()
    session = _array_session(robot, t, q, tau, dq, valid, rate_hz, "<arrays>")
    plan = plan_preprocess(session, friction_settings(settings, friction))
    vals = [(label, _array_session(robot, *arrs, None, None, rate_hz, f"<{label}>"))
            for label, arrs in (validations or {}).items()]
    return identify_plan(robot, plan, methods=methods, friction=friction, ga=ga,
                         pc_bound=pc_bound, validations=vals,
                         rate_hz=settings.rate_hz if settings else None,
                         base_seed=base_seed, cv_folds=cv_folds)




def _estimate(method: str, lsq: Any, done: dict[str, Any], ga: Any, progress: bool,
              design: Any = None, pc_bound: float | None = None) -> Any:
    from ident.estimators import ols, wls, wls_ga

    if method == "ols":
        return ols(lsq)
    if method == "wls":
        return wls(lsq)
    if "wls" not in done:  # the GA searches around the WLS estimate; pc-wls takes its weights
        done["wls"] = wls(lsq)
    if method in ("pc-wls", "pc-wls-ga") and "pc-wls" not in done:
        from ident.estimators.pcwls import pc_wls

        done["pc-wls"] = pc_wls(lsq, design, bound=pc_bound,
                                sigma=np.asarray(done["wls"].extra["sigma"], dtype=float))
    if method == "pc-wls":
        return done["pc-wls"]
    if method == "pc-wls-ga":  # the GA over full parameters, seeded by pc-wls
        from ident.estimators.pcga import pc_wls_ga

        return pc_wls_ga(lsq, design, done["pc-wls"], ga, progress=progress)
    return wls_ga(lsq, done["wls"], ga, progress=progress)


def _finite_or_zero(values: Any) -> list[float]:
    return [float(x) if math.isfinite(x) else 0.0 for x in np.asarray(values, dtype=float)]


def _finite_or_none(values: Any) -> list[float | None]:
    return [float(x) if math.isfinite(x) else None for x in np.asarray(values, dtype=float)]


def _ga_record(est: Any) -> dict[str, Any]:
    extra = dict(getattr(est, "extra", {}) or {})
    rec = {k: v for k, v in extra.items() if _jsonable(v) and k != "full_parameters"}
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




def _consistency_record(design: Design, beta: np.ndarray, p_ext: np.ndarray,
                        joints: Sequence[str], physical_full: bool,
                        checks: dict[str, Any]) -> dict[str, Any]:
    """``physically_consistent`` and ``inconsistent`` (contract), and, when some full vector
    reproducing the base is consistent, that vector as ``physical_parameters``.
    ``checks`` caches the design's compiled :class:`ident.model.consistency.BaseCheck`."""
    from ident.model.consistency import BaseCheck, check_full

    if physical_full:  # the method's own full vector is the one to judge
        bad = check_full(joints, design.friction, p_ext)
        return {"physically_consistent": not bad, "inconsistent": bad}
    if "check" not in checks:
        checks["check"] = BaseCheck(design)
    ok, bad, phys = checks["check"](beta)
    rec: dict[str, Any] = {"physically_consistent": ok, "inconsistent": bad}
    if ok and phys is not None:
        rec["physical_parameters"] = (
            parameter_list(joints, phys) if design.friction.is_default
            else parameter_record(joints, design.friction, phys, design.vs))
    return rec


def _build_lsq(design: Design, plan: Any, chunk: int, progress: bool,
               folds: Any = None) -> Any:
    """One streaming pass: preprocessed blocks -> extended base regressor -> JointLSQ
    (and, given :class:`ident.estimators.crossval.FoldBuilders`, each fold's own factors)."""
    from ident.estimators.lsq import LSQBuilder

    builder = LSQBuilder(design.n, design.width)
    with tqdm(total=plan.samples, desc="regressor", unit="sample", file=sys.stderr,
              disable=not progress) as bar:
        for block in plan.chunks():  # preprocessed block by block: memory stays bounded
            for rows, yb in design.blocks(block, chunk=chunk):
                builder.add(yb, block.tau[rows])
                if folds is not None:
                    folds.add(yb, block.tau[rows], block.t[rows])
                bar.update(rows.stop - rows.start)
    return builder.build()


def _fold_builders(design: Design, plan: Any, k: int) -> Any:
    from ident.estimators.crossval import FoldBuilders, trajectory_period_s

    if k < 2:
        raise ConfigError(f"cross-validation needs at least 2 folds, got {k}.")
    rate = float(plan.settings.rate_hz)
    first, last = plan.segments[0], plan.segments[-1]
    t_end = last.t0 + (last.n_grid - 1) / rate
    return FoldBuilders(design.n, design.width, k, first.t0, t_end - first.t0,
                        trajectory_period_s(plan.session.meta))


def _cross_validation(folds: Any, design: Design, methods: Sequence[str],
                      pc_bound: float | None) -> dict[str, Any]:
    from ident.estimators import ols, wls
    from ident.estimators.crossval import cross_validate

    def pcwls(lsq: Any) -> np.ndarray:
        from ident.estimators.pcwls import pc_wls

        return np.asarray(pc_wls(lsq, design, bound=pc_bound).base)

    table = {"ols": lambda lsq: ols(lsq).base, "wls": lambda lsq: wls(lsq).base,
             "pc-wls": pcwls}
    chosen = {m: fn for m, fn in table.items() if m in methods} or {"wls": table["wls"]}
    return cross_validate(folds.build(), chosen, folds.split)


def _search_stribeck(robot: Any, base: Any, friction: FrictionModel, plan: Any, ga: Any,
                     chunk: int, progress: bool) -> tuple[np.ndarray, dict[str, Any]]:
    """First pass without the Stribeck column, with the grid statistics; WLS; GA over vs."""
    from ident.estimators import GASettings, wls
    from ident.estimators.lsq import LSQBuilder
    from ident.estimators.stribeck import StribeckStats, search_vs

    design0 = Design(robot, base, replace(friction, stribeck=False))
    builder = LSQBuilder(design0.n, design0.width)
    stats = StribeckStats(friction, design0.n, design0.width)
    with tqdm(total=plan.samples, desc="regressor (vs search)", unit="sample",
              file=sys.stderr, disable=not progress) as bar:
        for block in plan.chunks():
            for rows, yb in design0.blocks(block, chunk=chunk):
                builder.add(yb, block.tau[rows])
                stats.add(yb, block.dq[rows], block.tau[rows])
                bar.update(rows.stop - rows.start)
    lsq0 = builder.build()
    sigma = np.asarray(wls(lsq0).extra["sigma"], dtype=float)
    vs, info = search_vs(lsq0, stats, sigma, ga or GASettings())
    log.info("Stribeck velocities found by the GA stage: %s rad/s", np.round(vs, 5).tolist())
    return vs, info


def _model_record(design: Design, vs_search: dict[str, Any] | None) -> dict[str, Any]:
    rec = design.friction.to_record()
    if design.vs is not None:
        rec["vs"] = [float(x) for x in design.vs]
        rec["vs_source"] = "ga search" if vs_search is not None else "given"
    if vs_search is not None:
        rec["vs_search"] = {k: v for k, v in vs_search.items() if _jsonable(v)}
    return rec


def _condition_number(lsq: Any) -> float:
    """2-norm condition number of the stacked (unweighted) base regressor of all joints."""
    a, _ = lsq.stacked()
    sv = np.linalg.svd(a, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
