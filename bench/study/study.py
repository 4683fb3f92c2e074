"""The study's run: plan and record every session, analyse every set, write ``docs/study/``."""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from bench.study import excitation, figures, readme, recordings, report
from bench.study.analysis import (
    PAPER_GA,
    SetResult,
    analyse_set,
    available,
    servo_acceleration_gain,
    truth_floor,
)
from bench.study.recordings import Recording, TrajectorySet

__all__ = ["SHORT", "StudyConfig", "StudyRun", "run_study"]

log = logging.getLogger(__name__)

_TRAJ = Path(__file__).resolve().parents[1] / "study_traj"
#: The short sessions of ``--short`` (tests): 5 s Fourier trajectories, one line leg,
#: a 90° arc (commands in bench/study_traj/*.traj.json).
SHORT = TrajectorySet(train=str(_TRAJ / "short_train.traj.json"),
                      fourier=str(_TRAJ / "short_val.traj.json"),
                      line=str(_TRAJ / "short_line.traj.json"),
                      arc=str(_TRAJ / "short_arc.traj.json"))


@dataclass(frozen=True)
class StudyConfig:
    out: Path
    work: Path
    seed: int = 0
    presets: tuple[str, ...] = (recordings.TODAY,)
    replicates: int = 5
    ga_seeds: int = 10
    generations: int = 120
    jobs: int = 2
    short: bool = False
    excitation: bool = True
    reuse: bool = False
    methods: tuple[str, ...] = ("ols", "wls", "pc-wls", "wls-ga", "pc-wls-ga", "irls",
                                "wls-auto")
    trajectories: TrajectorySet = field(default_factory=TrajectorySet)

    def trajs(self) -> TrajectorySet:
        return SHORT if self.short else self.trajectories

    def ga_seed_list(self) -> list[int]:
        return [100 * self.seed + k for k in range(self.ga_seeds)]


@dataclass
class StudyRun:
    """What :func:`run_study` produced: ``summary`` (findings, times), ``sets`` per preset,
    ``excitation`` rows (reading, grid condition, analysed set)."""

    summary: dict[str, Any]
    sets: dict[str, list[SetResult]]
    excitation: list[dict[str, Any]]


def _excitation_recordings(cfg: StudyConfig) -> list[Recording]:
    preset = cfg.presets[0]
    return [Recording(preset, 0, "train", r.traj,
                      recordings.noise_seed(cfg.seed, 90 + i, "train"),
                      cfg.work / preset / "excitation" / f"{r.key}.parquet")
            for i, r in enumerate(excitation.READINGS)]


def _sets(recs: list[Recording]) -> dict[tuple[str, int], dict[str, Recording]]:
    out: dict[tuple[str, int], dict[str, Recording]] = {}
    for r in recs:
        out.setdefault((r.preset, r.replicate), {})[r.label] = r
    return out


def run_study(cfg: StudyConfig) -> StudyRun:
    """Record, analyse, write ``cfg.out``."""
    t0 = time.perf_counter()
    recs = recordings.plan_sets(cfg.work, cfg.presets, cfg.replicates, cfg.seed, cfg.trajs())
    exc = _excitation_recordings(cfg) if cfg.excitation else []
    # the long excitation sessions first, so the pool's two workers end together
    cell = recordings.study_cell(cfg.work)
    done = recordings.record_all(exc + recs, jobs=cfg.jobs, reuse=cfg.reuse, config=cell)
    t_rec = time.perf_counter() - t0
    # the recordings ran at normal priority (a soft real-time loop); the analysis is a
    # CPU burner on a shared machine
    os.nice(5)
    failed = [r for r in done if "failed" in r.summary]
    exc_done = [r for r in done[:len(exc)] if "failed" not in r.summary]
    bad_sets = {(r.preset, r.replicate) for r in failed if r.out.parent.name != "excitation"}
    recs_done = [r for r in done[len(exc):] if (r.preset, r.replicate) not in bad_sets]
    ga = {"generations": cfg.generations}
    by_preset: dict[str, list[SetResult]] = {p: [] for p in cfg.presets}
    floors: dict[str, dict[str, Any]] = {}
    t1 = time.perf_counter()
    for (preset, rep), labels in sorted(_sets(recs_done).items()):
        log.info("analysing %s set %d", preset, rep)
        res = analyse_set({lab: r.out for lab, r in labels.items()},
                          ga_seeds=cfg.ga_seed_list(), ga=ga, methods=available(cfg.methods),
                          lost_cycles={lab: int(r.summary.get("lost_cycles", 0) or 0)
                                       for lab, r in labels.items()},
                          keep_plot=not by_preset[preset])
        by_preset[preset].append(res)
        if preset not in floors:
            floors[preset] = truth_floor(labels["train"].out, res.settings)
    exc_rows = []
    by_key = {r.out: r for r in exc_done}
    first_key = min(k for k in _sets(recs_done) if k[0] == cfg.presets[0])
    for reading, planned in zip(excitation.READINGS if exc else (), exc, strict=True):
        rec = by_key.get(planned.out)
        if rec is None:
            continue
        first = _sets(recs_done)[first_key]
        res = analyse_set({"train": rec.out, **{lab: first[lab].out
                                                for lab in ("fourier", "line", "arc")}},
                          ga_seeds=(), methods=("ols", "wls"),
                          settings=replace(by_preset[cfg.presets[0]][0].settings,
                                           rate_hz=None))
        exc_rows.append({"reading": reading, "grid": excitation.grid_condition(reading.traj),
                         "set": res})
    t_an = time.perf_counter() - t1
    cfg.out.mkdir(parents=True, exist_ok=True)
    for pattern in ("README.md", "tables_*.md", "parameters_*.md", "figure2_*.png",
                    "timing.md", "study.json"):  # what an earlier run (other presets) left
        for old in cfg.out.glob(pattern):
            old.unlink()
    summary: dict[str, Any] = {
        "presets": list(cfg.presets), "record_s": round(t_rec, 1), "analyse_s": round(t_an, 1),
        "failed": [f"{r.out.relative_to(cfg.work)}: {r.summary['failed']}" for r in failed],
        "dropped_sets": sorted(f"{p} set {k}" for p, k in bad_sets),
        "retried": sum(len(r.summary.get("failed_attempts", [])) for r in done),
        "attempts": sum(len(r.summary.get("failed_attempts", [])) + ("failed" not in r.summary)
                        for r in done),
        "lost_cycles": {p: sum(int(r.summary.get("lost_cycles") or 0) for r in done
                               if r.preset == p and "failed" not in r.summary)
                        for p in cfg.presets}}
    files = []
    for preset, sets in by_preset.items():
        (cfg.out / f"tables_{preset}.md").write_text(
            report.table2_md(sets, preset) + "\n" + report.table3_md(sets, preset))
        (cfg.out / f"parameters_{preset}.md").write_text(
            report.params_md(sets, preset, floors.get(preset)))
        figures.figure2(sets, cfg.out / f"figure2_{preset}.png", preset,
                        f"wls-ga#{cfg.ga_seed_list()[0]}" if cfg.ga_seeds else "wls")
        files += [f"tables_{preset}.md", f"parameters_{preset}.md", f"figure2_{preset}.png"]
        summary[preset] = report.findings(sets, floors.get(preset))
        if preset == recordings.TODAY:
            summary[preset]["servo_acceleration_gain"] = servo_acceleration_gain()
    (cfg.out / "timing.md").write_text(
        "# Run time per method\n\nWall time of each estimator call on this machine "
        "(not deterministic; the study's other files are).\n\n"
        + report.timing_md(by_preset)
        + f"\nRecording {t_rec:.0f} s ({cfg.jobs} at a time), analysis {t_an:.0f} s.\n")
    (cfg.out / "study.json").write_text(json.dumps(
        _jsonable({"config": {**asdict(cfg), "ga": {**PAPER_GA, **ga}},
                   "sets": {p: [_set_record(s) for s in sets] for p, sets in by_preset.items()},
                   "excitation": [{"reading": r["reading"].key, "grid": r["grid"],
                                   "set": _set_record(r["set"])} for r in exc_rows],
                   "findings": {p: summary[p] for p in cfg.presets}}), indent=1) + "\n")
    (cfg.out / "README.md").write_text(readme.readme(cfg, by_preset, exc_rows, summary, files))
    return StudyRun(summary, by_preset, exc_rows)


def _set_record(s: SetResult) -> dict[str, Any]:
    return {"truth": s.truth, "base": s.base, "wls_std": s.wls_std, "train_rms": s.train_rms,
            "val_rms": s.val_rms, "ga_fitness": s.ga_fitness, "cond": s.cond,
            "samples": s.samples, "lost_cycles": s.lost_cycles}


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, float | np.floating):
        return round(float(x), 10) if np.isfinite(x) else None
    if isinstance(x, excitation.Reading):
        return asdict(x)
    if isinstance(x, TrajectorySet):
        return asdict(x)
    return x
