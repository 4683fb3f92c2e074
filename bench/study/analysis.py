"""Identification and validation of one set of recordings (training + three validations).

What ``ident run --phase trajectory --friction threshold`` does (:data:`STUDY_FRICTION`),
taken apart so the regressor is built once and every
estimator and every GA seed reuse the same normal-equation factors: OLS, WLS, pc-wls, and
WLS-GA / pc-wls-GA once per GA seed. Validation RMS per method, joint and validation set,
the true base parameters from the simulator's truth file, each method's run time.

Method keys: ``ols``, ``wls``, ``pc-wls``, and ``wls-ga#k`` / ``pc-wls-ga#k`` for GA seed
``k``; :func:`family` maps a key to its method.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "GA_METHODS",
    "LSQ_METHODS",
    "PAPER_GA",
    "PROJECT_METHODS",
    "SetResult",
    "analyse_set",
    "available",
    "family",
    "servo_acceleration_gain",
    "truth_floor",
    "truth_full",
]

#: Methods without a random seed, in report order.
LSQ_METHODS = ("ols", "wls", "pc-wls")
#: Methods of the project run through :func:`ident.api.identify_plan` when this checkout
#: has them: ``irls`` (Huber IRLS from WLS) and ``wls-auto`` (WLS with ``--friction auto``,
#: the friction model chosen per joint by cross-validation; its base has extra columns).
PROJECT_METHODS = ("irls", "wls-auto")
#: The friction model of every method but ``wls-auto``: the paper's Eq. 2 (Coulomb +
#: viscous) with the standstill-aware Coulomb sign (``ident run --friction threshold``).
STUDY_FRICTION = "threshold"
#: Methods run once per GA seed.
GA_METHODS = ("wls-ga", "pc-wls-ga")
#: The paper's GA settings (§4.3): population 60, 17-bit genes, crossover 0.6,
#: mutation 0.02, 120 generations (the rest: ``ident.estimators.GASettings`` defaults).
PAPER_GA = {"population": 60, "gene_bits": 17, "crossover": 0.6, "mutation": 0.02,
            "generations": 120}


def available(methods: Sequence[str]) -> tuple[str, ...]:
    """``methods`` less the project methods this checkout does not have."""
    from ident.api import ALL_METHODS

    def have(m: str) -> bool:
        if m == "irls":
            return "irls" in ALL_METHODS
        if m == "wls-auto":
            import importlib.util

            return importlib.util.find_spec("ident.friction_auto") is not None
        return True

    return tuple(m for m in methods if have(m))


def family(key: str) -> str:
    """``wls-ga#3`` -> ``wls-ga``."""
    return key.split("#", 1)[0]


@dataclass
class SetResult:
    """Everything one set gave. Arrays per method key; joints last.

    Attributes:
        base_names: names of the base parameters (r,).
        truth: true base parameters (r,) from the training session's truth file.
        base: per key, the estimate (r,); ``wls_std``: WLS's own std (r,).
        train_rms: per key (n,) N·m; ``val_rms``: per validation label, per key (n,).
        seconds: per key, the estimator's wall time (s).
        ga_fitness: per GA key, ``(seed fitness, final best fitness)`` (Equation 7).
        cond: condition number of the stacked base regressor of the training session.
        lost_cycles: per label, SYNC cycles the recording lost (from ``daq record --json``).
        plot: per validation label, ``t``, ``q`` (trajectory rows), measured and predicted
            torque (thinned), for the figures.
    """

    base_names: list[str]
    truth: np.ndarray
    base: dict[str, np.ndarray]
    wls_std: np.ndarray
    train_rms: dict[str, np.ndarray]
    val_rms: dict[str, dict[str, np.ndarray]]
    seconds: dict[str, float]
    ga_fitness: dict[str, tuple[float, float]]
    cond: float
    samples: int
    lost_cycles: dict[str, int] = field(default_factory=dict)
    plot: dict[str, dict[str, Any]] = field(default_factory=dict)
    settings: Any = None  # the resolved ident.config.PreprocessSettings


def truth_full(truth_file: Path, joint_names: Sequence[str]) -> np.ndarray:
    """(13n,) true parameters in the result-contract order from ``<session>.truth.json``."""
    from ident.model.params import PARAM_NAMES

    data = json.loads(Path(truth_file).read_text())
    joints = data["joints"]
    return np.array([float(joints[j][p]) for j in joint_names for p in PARAM_NAMES])


def _lsq(design: Any, plan: Any, chunk: int) -> Any:
    from ident.estimators.lsq import LSQBuilder

    builder = LSQBuilder(design.n, design.width)
    for block in plan.chunks():
        for rows, yb in design.blocks(block, chunk=chunk):
            builder.add(yb, block.tau[rows])
    return builder.build()


def _timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    est = fn()
    return est, time.perf_counter() - t0


def _trajectory_q(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import pandas as pd

    df = pd.read_parquet(path)
    df = df[df["phase"] == "trajectory"]
    qcols = [c for c in df.columns if c.startswith("q") and c[1:].isdigit()]
    return df["t"].to_numpy() - float(df["t"].iloc[0]), df[qcols].to_numpy()


def analyse_set(
    sessions: dict[str, Path],
    *,
    ga_seeds: Sequence[int],
    ga: dict[str, Any] | None = None,
    methods: Sequence[str] = LSQ_METHODS + GA_METHODS,
    lost_cycles: dict[str, int] | None = None,
    keep_plot: bool = False,
    chunk: int = 2000,
    settings: Any = None,
) -> SetResult:
    """Identify from ``sessions["train"]``, validate on the other labels' sessions.

    ``settings``: preprocessing settings (default: derived from the training session, as
    ``ident run`` does; the excitation comparison passes one set's resolved settings so
    every reading is filtered and trimmed alike)."""
    from ident.api import friction_settings
    from ident.config import PreprocessSettings
    from ident.estimators import GASettings, ols, wls, wls_ga
    from ident.estimators.pcga import pc_wls_ga
    from ident.estimators.pcwls import pc_wls
    from ident.model.base import compute_base
    from ident.model.design import Design
    from ident.model.friction import parse_friction
    from ident.prep.preprocess import plan_preprocess
    from ident.session.files import robot_for_session
    from ident.session.stream import open_session
    from ident.validation import validate

    train = sessions["train"]
    robot = robot_for_session(train)
    friction = parse_friction(STUDY_FRICTION)
    settings = friction_settings(settings or PreprocessSettings(), friction)
    plan = plan_preprocess(open_session(train, robot, phase="trajectory"), settings)
    design = Design(robot, compute_base(robot, seed=0), friction)
    lsq = _lsq(design, plan, chunk)

    est: dict[str, Any] = {}
    seconds: dict[str, float] = {}
    est["ols"], seconds["ols"] = _timed(lambda: ols(lsq))
    est["wls"], seconds["wls"] = _timed(lambda: wls(lsq))
    sigma = np.asarray(est["wls"].extra["sigma"], dtype=float)
    if "pc-wls" in methods or "pc-wls-ga" in methods:
        est["pc-wls"], seconds["pc-wls"] = _timed(lambda: pc_wls(lsq, design, sigma=sigma))
    fitness: dict[str, tuple[float, float]] = {}
    for k in ga_seeds:
        s = GASettings(**{**PAPER_GA, **(ga or {}), "seed": int(k)})
        runs = {"wls-ga": lambda s=s: wls_ga(lsq, est["wls"], s),
                "pc-wls-ga": lambda s=s: pc_wls_ga(lsq, design, est["pc-wls"], s)}
        for m, fn in runs.items():
            if m not in methods:
                continue
            key = f"{m}#{k}"
            est[key], seconds[key] = _timed(fn)
            fit = est[key].extra
            fitness[key] = (float(fit["seed_fitness"]), float(fit["best_fitness"][-1]))
    keep = [k for k in est if family(k) in methods]
    betas = {k: np.asarray(est[k].base, dtype=float) for k in keep}
    train_rms = {k: np.sqrt(np.asarray(lsq.residual_ss(b), dtype=float) / plan.samples)
                 for k, b in betas.items()}
    val_settings = replace(plan.settings, rate_hz=settings.rate_hz)
    vals = [(lab, open_session(p, robot, phase="trajectory"))
            for lab, p in sessions.items() if lab != "train"]
    project: dict[str, dict[str, Any]] = {}
    if "irls" in methods:
        from ident.api import identify_plan

        t0 = time.perf_counter()
        ide = identify_plan(robot, plan, methods=("wls", "irls"), friction=friction,
                            chunk=chunk)
        betas["irls"] = np.asarray(ide.methods["irls"]["base"], dtype=float)
        train_rms["irls"] = np.sqrt(np.asarray(lsq.residual_ss(betas["irls"]), dtype=float)
                                    / plan.samples)
        seconds["irls"] = float(ide.methods["irls"].get("seconds", time.perf_counter() - t0))
        keep.append("irls")
    if "wls-auto" in methods:
        from ident.api import identify_plan
        from ident.friction_auto import parse_friction_spec

        t0 = time.perf_counter()
        ide = identify_plan(robot, plan, methods=("wls",), friction=parse_friction_spec("auto"),
                            validations=vals, rate_hz=settings.rate_hz, chunk=chunk)
        project["wls-auto"] = {
            "base": np.asarray(ide.methods["wls"]["base"], dtype=float),
            "train_rms": np.asarray(ide.methods["wls"]["train_rms"], dtype=float),
            "val_rms": {v["label"]: np.asarray(v["rms"]["wls"], dtype=float)
                        for v in ide.validation},
            "seconds": time.perf_counter() - t0}
    val_rms: dict[str, dict[str, np.ndarray]] = {}
    plot: dict[str, dict[str, Any]] = {}
    for label, path in sessions.items():
        if label == "train":
            continue
        vs = open_session(path, robot, phase="trajectory")
        rec, data = validate(design, betas, label, vs, val_settings, chunk)
        val_rms[label] = {k: np.asarray(v, dtype=float) for k, v in rec["rms"].items()}
        for k, pr in project.items():
            val_rms[label][k] = pr["val_rms"][label]
        if keep_plot:
            t_q, q = _trajectory_q(path)
            plot[label] = {"t": data.t - data.t[0], "measured": data.measured,
                           "predicted": data.predicted, "t_q": t_q, "q": q}
    truth = design.from_full(truth_full(train.with_name(train.name + ".truth.json"),
                                        robot.joint_names))
    for k, pr in project.items():  # a base of another width: tables only, not parameters
        betas[k], train_rms[k], seconds[k] = pr["base"], pr["train_rms"], pr["seconds"]
        keep.append(k)
    a, _ = lsq.stacked()
    sv = np.linalg.svd(a, compute_uv=False)
    return SetResult(
        base_names=list(design.names), truth=truth, base=betas,
        wls_std=np.asarray(est["wls"].base_std, dtype=float), train_rms=train_rms,
        val_rms=val_rms, seconds={k: seconds[k] for k in keep}, ga_fitness=fitness,
        cond=float(sv[0] / sv[-1]), samples=int(plan.samples),
        lost_cycles=dict(lost_cycles or {}), plot=plot, settings=plan.settings)


def truth_floor(train: Path, settings: Any) -> dict[str, Any]:
    """WLS on the simulator's own noise-free truth of a training session (``q``,
    ``tau_true`` at the SYNCs of its valid trajectory rows, from ``<session>.truth.json``;
    the truth also holds bring-up and approach, which the session's phases leave out),
    preprocessed with
    ``settings``: how far the simulator's torque is from the identification model at the
    true parameters, whatever the noise. Returns the base estimate, the truth, the RMS
    residual per joint."""
    import pandas as pd

    import ident
    from ident.model.friction import parse_friction

    path = train.with_name(train.name + ".truth.json")
    samples = json.loads(path.read_text())["samples"]
    row_of = {int(k): i for i, k in enumerate(samples["sync_index"])}
    df = pd.read_parquet(train, columns=["cycle", "phase", "valid"])
    df = df[(df["phase"] == "trajectory") & df["valid"]]
    # the TPDO answering SYNC k carries the state after SYNC k: cycle c is SYNC c + 1
    idx = np.array([row_of.get(int(c) + 1, -1) for c in df["cycle"]])
    idx = idx[idx >= 0]
    robot = ident.load_robot()
    res = ident.identify(robot, np.asarray(samples["t"])[idx], np.asarray(samples["q"])[idx],
                         np.asarray(samples["tau_true"])[idx], methods=("wls",),
                         friction=parse_friction(STUDY_FRICTION),
                         settings=replace(settings, rate_hz=None))
    truth = res.design.from_full(truth_full(path, robot.joint_names))
    return {"base": np.asarray(res.methods["wls"]["base"], dtype=float), "truth": truth,
            "train_rms": np.asarray(res.methods["wls"]["train_rms"], dtype=float)}


def servo_acceleration_gain(traj: str = "fourier5", rate_hz: float = 200.0) -> float:
    """Today's simulator (before the plant of issue 20): least-squares gain of the
    acceleration its torque is computed with (the servo filter's, at the end of each SYNC
    period) against the second derivative of the positions it reports, along ``traj``."""
    from daq.traj import load_trajectory
    from drivers.sim.servo import ServoFilter
    from ident.model.robot import load_robot

    tr = load_trajectory(traj, Path(load_robot().urdf_path).parent)
    dt = 1.0 / rate_hz
    t = np.arange(0.0, tr.duration, dt)
    ref = tr.sample(t)[0]
    servo = ServoFilter(ref.shape[1], 40.0)
    servo.reset(ref[0])
    out = [servo.step(r, dt) for r in ref]
    q = np.array([o[0] for o in out])
    acc = np.array([o[2] for o in out])
    fd = np.gradient(np.gradient(q, dt, axis=0), dt, axis=0)
    sl = slice(int(rate_hz), -int(rate_hz))
    return float(np.sum(acc[sl] * fd[sl]) / np.sum(fd[sl] ** 2))
