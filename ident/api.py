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
EXTRA_METHODS = ("pc-wls", "pc-wls-ga", "irls", "idim-iv")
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
    #: ``--friction auto``: the choice, its score and runners-up (``friction_selection``).
    friction_selection: dict[str, Any] | None = None
    #: what the run had to do beyond the asked (e.g. terms held because undetermined).
    notes: list[str] = field(default_factory=list)
    #: several sessions stacked: their weights and leave-one-session-out validation.
    sessions: dict[str, Any] | None = None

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


def friction_settings(settings: PreprocessSettings | None, friction: Any
                      ) -> PreprocessSettings:
    """``settings`` with the friction model's Coulomb sign: the preprocessing builds the
    Coulomb regressor (parallel filtering), and predictions re-create it from these."""
    if not isinstance(friction, FrictionModel):  # auto: the candidates are built apart
        friction = FrictionModel()
    return replace(settings or PreprocessSettings(), coulomb_sign=friction.sign,
                   coulomb_v0=friction.v0)


def identify_plan(
    robot: Any,
    plan: Any,
    *,
    methods: Sequence[str] = METHODS,
    friction: Any = None,
    ga: Any = None,
    pc_bound: float | None = None,
    validations: Sequence[tuple[str, Any]] = (),
    rate_hz: float | None = None,
    chunk: int = CHUNK,
    base_seed: int = 0,
    progress: bool = False,
    cv_folds: int = 0,
    reference: Any = None,
    prior_hold_pct: float | None = None,
) -> Identification:
    """The core of :func:`identify` and ``ident run`` over a preprocessing ``plan``.

    ``prior_hold_pct``: hold every purely inertial base parameter whose WLS relative
    standard deviation exceeds this (%) at its a-priori URDF value (``prior`` in the
    result's ``base``; :func:`_hold_at_prior`).

    ``reference``: for ``idim-iv``, the :class:`ident.estimators.idim_iv.Reference` the
    drive tracked (with its controller model), row-aligned with the session.

    ``cv_folds``: k >= 2 adds k-fold cross-validation over trajectory periods
    (:mod:`ident.estimators.crossval`) of the LSQ methods asked (ols, wls, pc-wls; else wls).

    ``validations``: ``(label, session)`` pairs (:class:`ident.session.files.Session` or a
    streamed :class:`ident.session.stream.SessionFile`), preprocessed with the plan's
    resolved settings at ``rate_hz`` (``None``: each set's own rate).
    """
    from ident.estimators.friction_auto import AutoFriction
    from ident.estimators.lsq_select import keep_map, project, undetermined
    from ident.model.base import compute_base

    t0 = time.perf_counter()
    methods = check_methods(methods)
    auto = friction if isinstance(friction, AutoFriction) else None
    friction = FrictionModel() if auto is not None or friction is None else friction
    if ga is None and ("wls-ga" in methods or "pc-wls-ga" in methods
                       or (friction.stribeck and friction.vs is None)):
        from ident.estimators import GASettings

        ga = GASettings()
    base = compute_base(robot, seed=base_seed)
    vs_search: dict[str, Any] | None = None
    notes: list[str] = []
    selection: dict[str, Any] | None = None
    held: list[str] = []
    fold_lsqs: list[Any] | None = None
    split = ""
    plans = list(plan) if isinstance(plan, list | tuple) else [plan]
    if not plans:
        raise ConfigError("no session to identify from.")
    plan = plans[0]
    m_samples = sum(int(p.samples) for p in plans)
    if auto is not None:
        from ident.estimators.friction_auto import auto_pass

        ap = auto_pass(robot, base, auto, plans, chunk=chunk, progress=progress,
                       folds=cv_folds)
        design, theta_map, held = ap.design, ap.theta_map, list(ap.held)
        session_lsqs = ap.sessions
        friction = design.friction
        fold_lsqs, split = (ap.folds, ap.split) if cv_folds else (None, "")
        selection = ap.choice.record(auto, robot.joint_names)
        log.info("friction auto: %s", selection["coulomb_sign"])
        plans = [replace(p, settings=replace(
            p.settings, coulomb_sign=friction.sign, coulomb_v0=friction.v0,
            stribeck_vs=None if design.vs is None else tuple(float(v) for v in design.vs)))
            for p in plans]
        prep_settings = plans[0].settings
        prep_info = dict(plan.info)
        from ident.prep.friction_columns import sign_text

        prep_info["coulomb_regressor"] = (
            f"{sign_text(prep_settings)} low-pass filtered like tau (parallel filtering)"
            if prep_settings.filter_coulomb else sign_text(prep_settings))
    else:
        if friction.stribeck and friction.vs is None:
            if len(plans) > 1:
                notes.append("the Stribeck velocities were searched on the first session")
            vs, vs_search = _search_stribeck(robot, base, friction, plan, ga, chunk, progress)
            design = Design(robot, base, friction, vs)
        else:
            design = Design(robot, base, friction, friction.stribeck_velocity(None, robot.n)
                            if friction.stribeck else None)
        if design.vs is not None:  # the preprocessing builds (and filters) the Stribeck column
            plans = [replace(p, settings=replace(
                p.settings, stribeck_vs=tuple(float(v) for v in design.vs))) for p in plans]
        session_lsqs = []
        per_fold: list[list[Any]] = []
        for p in plans:
            folds = _fold_builders(design, p, cv_folds) if cv_folds else None
            session_lsqs.append(_build_lsq(design, p, chunk, progress, folds))
            if folds is not None:
                per_fold.append(folds.build())
                split = split or folds.split
        if per_fold:
            from ident.estimators.crossval import merge

            fold_lsqs = [merge([f[i] for f in per_fold]) for i in range(len(per_fold[0]))]
        theta_map = np.eye(design.width)
        prep_info, prep_settings = plans[0].info, plans[0].settings
    lsq_u, lsq, session_record = _stack_sessions(session_lsqs)
    # from here on only the normal-equation factors are needed (irls streams again)
    plan = plans[0]
    n = robot.n
    # the free parameters: the design's, less the terms held, less what the data do not see
    theta_names = [design.names[int(np.flatnonzero(theta_map[:, c])[0])]
                   for c in range(theta_map.shape[1])]
    identity = theta_map.shape[0] == theta_map.shape[1]
    lsq_theta = lsq if identity else project(lsq, [theta_map] * n)
    und = undetermined(lsq_theta)
    if und:
        names = [theta_names[c] for c in und]
        notes.append("the data do not determine " + ", ".join(names)
                     + ": held at 0, the rest identified")
        for nm in names:
            log.warning("the data do not determine %s: held at 0", nm)
        km = keep_map(theta_map.shape[1], und)
        lsq_theta = project(lsq_theta, [km] * n)
        theta_map = theta_map @ km
        held += names
        identity = False
    beta_offset = np.zeros(design.width)
    prior_rec: dict[str, Any] | None = None
    if prior_hold_pct is not None:
        lsq_theta, theta_map, beta_offset, prior_rec = _hold_at_prior(
            lsq_theta, theta_map, design, base, prior_hold_pct, theta_names)
        if prior_rec["held"]:
            identity = False
            held += [f"{nm} (prior)" for nm in prior_rec["held"]]
    records: dict[str, Any] = {}
    betas: dict[str, np.ndarray] = {}
    done: dict[str, Any] = {}
    checks: dict[str, Any] = {}
    for m in methods:
        if m == "irls":
            from ident.estimators import wls
            from ident.estimators.irls import irls

            start = done.get("wls") or wls(lsq_theta)
            done.setdefault("wls", start)
            est = irls(_irls_stream(design, plans, theta_map, chunk, beta_offset), start,
                       np.asarray(start.extra["sigma"], dtype=float))
        elif m == "idim-iv":
            from ident.estimators import wls
            from ident.estimators.idim_iv import idim_iv

            start = done.get("wls") or wls(lsq_theta)
            done.setdefault("wls", start)
            if len(plans) > 1:
                raise ConfigError("idim-iv identifies from one session (its reference).")
            est = idim_iv(design, theta_map, start, np.asarray(start.extra["sigma"], dtype=float),
                          _iv_instruments(design, plan, theta_map, reference, chunk,
                                          beta_offset), lsq=lsq_theta)
        else:
            est = _estimate(m, lsq_theta, done, ga, progress, design, pc_bound, lsq)
        done[m] = est
        in_design = m in ("pc-wls", "pc-wls-ga")
        beta = np.asarray(est.base, dtype=float)
        if not in_design:
            beta = theta_map @ beta + beta_offset
        betas[m] = beta
        train_rms = np.sqrt(np.asarray(lsq_u.residual_ss(beta), dtype=float) / m_samples)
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
        if held:
            rec["held"] = list(held)
        std, source = est.base_std, m
        from_theta = not in_design
        if std is None and "wls" in done and done["wls"].base_std is not None:
            # the GA and pc-wls give none: WLS's, the weights they use / the box they scale
            std, source, from_theta = done["wls"].base_std, "wls", True
        if std is not None:
            std = np.asarray(std, dtype=float)
            if from_theta and not identity:
                std = np.sqrt((theta_map**2) @ std**2)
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

    del plan
    val_records: list[dict[str, Any]] = []
    val_data: list[ValidationData] = []
    val_settings = replace(prep_settings, rate_hz=rate_hz)
    for label, vsession in validations:
        rec, data = validate(design, betas, label, vsession, val_settings, chunk)
        val_records.append(rec)
        val_data.append(data)

    session_cv = None
    if len(session_lsqs) > 1:
        session_cv = _session_cross_validation(
            [s if identity else project(s, [theta_map] * n) for s in session_record["scaled"]],
            [s if identity else project(s, [theta_map] * n) for s in session_lsqs])
    cv = None
    if fold_lsqs is not None:
        theta_folds = fold_lsqs if identity else [project(f, [theta_map] * n) for f in fold_lsqs]
        cv = _cross_validation(theta_folds, split, design, methods, pc_bound,
                               design_space=identity)
    fn = full_names(robot.joint_names)
    base_rec: dict[str, Any] = {
        "rank": design.width,
        "names": design.names,
        "independent": [fn[c] for c in base.independent],
        "condition_number": float(_condition_number(lsq_theta)),
    }
    if held:
        base_rec["held"] = list(held)
    if prior_rec is not None:
        base_rec["prior"] = prior_rec
    return Identification(
        robot=robot, design=design, settings=prep_settings, preprocessing=dict(prep_info),
        base=base_rec, methods=records, validation=val_records, samples=m_samples,
        seconds=time.perf_counter() - t0, val_data=val_data, cross_validation=cv,
        friction_selection=selection, notes=notes,
        sessions=None if len(session_lsqs) < 2 else {
            "weights": session_record["weights"],
            "weighting": ("each session's rows of joint j weighted by sigma_j (all sessions) / "
                          "sigma_sj (its own OLS residual), before the method's own weights"),
            "cross_validation": session_cv},
    )


def _iv_instruments(design: Design, plan: Any, theta_map: np.ndarray, reference: Any,
                    chunk: int, beta_offset: np.ndarray) -> Any:
    """``instruments(beta)`` for :func:`ident.estimators.idim_iv.idim_iv`: simulate the
    loop with ``beta``, preprocess the simulated positions like the measured ones, and
    accumulate the per-joint cross products ``Z'Phi``, ``Z'y``, ``Z'Z`` row by row."""
    from ident.estimators.idim_iv import simulate_closed_loop

    session = plan.session
    if reference is None or not hasattr(session, "q") or session.q is None:
        raise ConfigError("idim-iv needs the reference trajectory and the controller model: "
                          "ident.identify(..., reference=ident.estimators.idim_iv.Reference(...)) "
                          "on arrays.")
    ok = np.asarray(session.valid, dtype=bool)
    t, q_meas = session.t[ok], session.q[ok]
    ref = reference
    if ref.q.shape != session.q.shape:
        raise ConfigError(f"idim-iv: the reference must have the shape of q {session.q.shape}, "
                          f"got {ref.q.shape}.")
    from ident.estimators.idim_iv import Reference

    ref_ok = Reference(t=t, q=ref.q[ok], dq=ref.dq[ok], controller=ref.controller)
    n, p = design.n, theta_map.shape[1]
    robot = design.robot

    def instruments(beta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p_ext = design.to_full(beta + beta_offset)
        q_sim = simulate_closed_loop(robot, design.friction, p_ext, design.vs, ref_ok,
                                     q_meas[0], ref_ok.dq[0])
        sim = _array_session(robot, t, q_sim, np.zeros_like(q_sim), None, None,
                             plan.settings.rate_hz, "<closed-loop simulation>")
        plan_s = plan_preprocess(sim, plan.settings)
        zp, zy, zz = np.zeros((n, p, p)), np.zeros((n, p)), np.zeros((n, p, p))
        for bm, bs in zip(plan.chunks(), plan_s.chunks(), strict=True):
            if bm.t.shape != bs.t.shape or not np.allclose(bm.t, bs.t, rtol=0, atol=1e-9):
                raise ConfigError("idim-iv: the simulated and measured grids differ.")
            for (rows, ym), (_r, ys) in zip(design.blocks(bm, chunk=chunk),
                                            design.blocks(bs, chunk=chunk), strict=True):
                phi, z = ym @ theta_map, ys @ theta_map
                y = bm.tau[rows] - ym @ beta_offset
                zp += np.einsum("sja,sjb->jab", z, phi)
                zy += np.einsum("sja,sj->ja", z, y)
                zz += np.einsum("sja,sjb->jab", z, z)
        return zp, zy, zz

    return instruments


def _hold_at_prior(lsq: Any, theta_map: np.ndarray, design: Design, base: Any, pct: float,
                   names: Sequence[str]) -> tuple[Any, np.ndarray, np.ndarray, dict[str, Any]]:
    """Hold the poorly excited base parameters at the URDF's values (a bound of zero width).

    A free parameter is held when it is a combination of inertial parameters only (no
    rotor inertia, friction or extra term, which a URDF does not know) and its WLS
    relative standard deviation is above ``pct`` %: the data barely see it, so the
    a-priori value carries better to moves beyond the excitation. Returns the problem
    of the remaining parameters, the map, the design-column offset (the held values) and
    the ``base.prior`` record.
    """
    from ident.estimators import wls
    from ident.estimators.lsq_select import keep_map, project
    from ident.model.params import N_INERTIAL, N_PARAMS, model_parameters

    if not (math.isfinite(pct) and pct > 0):
        raise ConfigError(f"the prior's hold threshold must be a positive percentage, got {pct}.")
    prior_design = np.zeros(design.width)
    r = int(base.rank)
    prior_design[:r] = base.from_full(model_parameters(design.robot))
    inertial_only = np.zeros(design.width, dtype=bool)
    cols = np.arange(base.n_full)
    for i in range(r):
        used = cols[np.abs(base.beta_map[i]) > 0]
        inertial_only[i] = used.size > 0 and bool(np.all(used % N_PARAMS < N_INERTIAL))
    est = wls(lsq)
    theta = np.asarray(est.base)
    std = np.asarray(est.base_std)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(theta != 0, 100.0 * std / np.abs(theta), np.inf)
    hold = []
    for c in range(theta_map.shape[1]):
        d = np.flatnonzero(theta_map[:, c])
        if d.size == 1 and inertial_only[d[0]] and rel[c] > pct:
            hold.append(c)
    rec: dict[str, Any] = {
        "kind": "hold",
        "rule": (f"purely inertial base parameters whose WLS relative standard deviation is "
                 f"above {pct:g} % are held at the URDF's value"),
        "threshold_pct": float(pct),
        "held": [names[c] for c in hold],
        "values": [float(prior_design[int(np.flatnonzero(theta_map[:, c])[0])]) for c in hold],
        "rel_std_pct": [float(rel[c]) for c in hold],
    }
    offset = np.zeros(design.width)
    if not hold:
        return lsq, theta_map, offset, rec
    u0 = np.zeros(theta_map.shape[1])
    for c in hold:
        dcol = int(np.flatnonzero(theta_map[:, c])[0])
        u0[c] = prior_design[dcol]
        offset[dcol] = prior_design[dcol]
    km = keep_map(theta_map.shape[1], hold)
    lsq2 = project(lsq, [km] * lsq.n, offsets=[u0] * lsq.n)
    for nm in rec["held"]:
        log.info("held at the URDF's value (poorly excited): %s", nm)
    return lsq2, theta_map @ km, offset, rec


def _stack_sessions(parts: Sequence[Any]) -> tuple[Any, Any, dict[str, Any]]:
    """``(unweighted, weighted, record)`` problems of the stacked sessions.

    Each session keeps its own preprocessing; its rows of joint ``j`` are weighted by
    ``sigma_j / sigma_sj`` (the pooled residual scale over its own, at the unweighted
    least-squares fit of all sessions), so a noisier session counts less, as WLS weighs
    joints. One session: both are that session's problem.
    """
    from ident.estimators.crossval import merge
    from ident.estimators.lsq import JointLSQ

    if len(parts) == 1:
        return parts[0], parts[0], {"weights": [[1.0] * parts[0].n], "scaled": list(parts)}
    whole = merge(list(parts))
    a, b = whole.stacked()
    beta = np.linalg.lstsq(a, b, rcond=1e-12)[0]
    rss = np.array([p.residual_ss(beta) for p in parts])  # (S, n)
    rows = np.array([np.maximum(p.rows, 1) for p in parts], dtype=float)
    sig_s = np.sqrt(rss / rows)
    sig = np.sqrt(rss.sum(axis=0) / rows.sum(axis=0))
    w = np.where(sig_s > 0, sig[None, :] / np.where(sig_s > 0, sig_s, 1.0), 1.0)
    scaled = [JointLSQ(R=p.R * w[i][:, None, None], z=p.z * w[i][:, None],
                       rss0=p.rss0 * w[i] ** 2, rows=np.array(p.rows))
              for i, p in enumerate(parts)]
    return whole, merge(scaled), {"weights": w.tolist(), "scaled": scaled}


def _session_cross_validation(scaled: Sequence[Any], raw: Sequence[Any]) -> dict[str, Any]:
    """Leave one session out: WLS on the others (weighted), RMS on the one left out."""
    from ident.errors import IdentificationError
    from ident.estimators import wls
    from ident.estimators.crossval import merge

    rms: list[list[float] | None] = []
    notes: list[str] = []
    for i in range(len(raw)):
        try:
            beta = wls(merge([s for k, s in enumerate(scaled) if k != i])).base
        except IdentificationError as exc:
            rms.append(None)
            notes.append(f"session {i + 1} left out: {exc}")
            continue
        res = raw[i].residual_ss(beta)
        rms.append([float(x) for x in np.sqrt(res / np.maximum(raw[i].rows, 1))])
    return {"method": "wls", "split": "leave one session out", "rms": rms, "notes": notes}


#: Residuals kept per joint for IRLS's robust scale (every k-th sample, bounded memory).
IRLS_SCALE_SAMPLES = 100_000


def _irls_stream(design: Design, plans: Sequence[Any], theta_map: np.ndarray,
                 chunk: int, beta_offset: np.ndarray) -> Any:
    """``stream(beta, sigma)`` for :func:`ident.estimators.irls.irls`: one pass over the
    ``plans`` building the Huber-reweighted problem of the free parameters at ``beta``."""
    from ident.estimators.irls import huber_weights
    from ident.estimators.lsq import LSQBuilder

    step = max(1, math.ceil(sum(p.samples for p in plans) / IRLS_SCALE_SAMPLES))
    n, p = design.n, theta_map.shape[1]

    def stream(beta: np.ndarray, sigma: np.ndarray) -> tuple[Any, np.ndarray]:
        builder = LSQBuilder(n, p)
        kept: list[np.ndarray] = []
        pos = 0
        for block in (b for p in plans for b in p.chunks()):
            for rows, yb in design.blocks(block, chunk=chunk):
                phi = yb @ theta_map
                tau = block.tau[rows] - yb @ beta_offset
                r = tau - phi @ beta
                w = np.sqrt(huber_weights(r, sigma))
                builder.add(phi * w[:, :, None], tau * w)
                first = (-pos) % step
                kept.append(np.abs(r[first::step]))
                pos += r.shape[0]
        mad = np.median(np.concatenate(kept), axis=0) if kept else np.zeros(n)
        return builder.build(), mad

    return stream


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
    friction: Any = None,
    ga: Any = None,
    pc_bound: float | None = None,
    validations: Mapping[str, tuple[Any, Any, Any]] | None = None,
    base_seed: int = 0,
    cv_folds: int = 0,
    reference: Any = None,
    prior_hold_pct: float | None = None,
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
        reference: for ``idim-iv``, the reference and controller model
            (:class:`ident.estimators.idim_iv.Reference`, rows as ``t``).
        prior_hold_pct: hold poorly excited inertial base parameters (WLS relative std
            above this, %) at the URDF's values.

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
                         base_seed=base_seed, cv_folds=cv_folds, reference=reference,
                         prior_hold_pct=prior_hold_pct)




def _estimate(method: str, lsq: Any, done: dict[str, Any], ga: Any, progress: bool,
              design: Any = None, pc_bound: float | None = None,
              lsq_design: Any = None) -> Any:
    """One method's estimate: OLS, WLS and the GA on ``lsq`` (the free parameters);
    pc-wls and its GA on ``lsq_design`` (every design column; default ``lsq``)."""
    from ident.estimators import ols, wls, wls_ga

    if method == "ols":
        return ols(lsq)
    if method == "wls":
        return wls(lsq)
    if "wls" not in done:  # the GA searches around the WLS estimate; pc-wls takes its weights
        done["wls"] = wls(lsq)
    if method in ("pc-wls", "pc-wls-ga") and "pc-wls" not in done:
        from ident.estimators.pcwls import pc_wls

        done["pc-wls"] = pc_wls(lsq if lsq_design is None else lsq_design, design,
                                bound=pc_bound,
                                sigma=np.asarray(done["wls"].extra["sigma"], dtype=float))
    if method == "pc-wls":
        return done["pc-wls"]
    if method == "pc-wls-ga":  # the GA over full parameters, seeded by pc-wls
        from ident.estimators.pcga import pc_wls_ga

        return pc_wls_ga(lsq if lsq_design is None else lsq_design, design, done["pc-wls"],
                         ga, progress=progress)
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
                if folds is not None:  # the whole problem is the folds' merge
                    folds.add(yb, block.tau[rows], block.t[rows])
                else:
                    builder.add(yb, block.tau[rows])
                bar.update(rows.stop - rows.start)
    if folds is not None:
        from ident.estimators.crossval import merge

        return merge(folds.build())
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


def _cross_validation(folds: Sequence[Any], split: str, design: Design,
                      methods: Sequence[str], pc_bound: float | None, *,
                      design_space: bool = True) -> dict[str, Any]:
    """k-fold record of the LSQ methods; ``folds`` over the free parameters (pc-wls only
    when they are the design's own columns, ``design_space``)."""
    from ident.estimators import ols, wls
    from ident.estimators.crossval import cross_validate

    def pcwls(lsq: Any) -> np.ndarray:
        from ident.estimators.pcwls import pc_wls

        return np.asarray(pc_wls(lsq, design, bound=pc_bound).base)

    table = {"ols": lambda lsq: ols(lsq).base, "wls": lambda lsq: wls(lsq).base,
             "pc-wls": pcwls}
    if not design_space:
        del table["pc-wls"]
    chosen = {m: fn for m, fn in table.items() if m in methods} or {"wls": table["wls"]}
    return cross_validate(list(folds), chosen, split)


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
