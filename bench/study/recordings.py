"""The sessions the study stands on: ``daq record --sim`` runs, several at a time.

One *set* is the training session (fifth-order Fourier) and the three validation
sessions (second Fourier, straight line, circular arc) of one noise draw on one preset.
Each recording is the command line ``daq record --sim --traj T --sim-seed S --sim-start
trajectory [--sim-preset P]`` run as its own process (so the recorder's SYNC loop owns
its interpreter, as on the cell PC); ``jobs`` of them run at once. ``--sim-start
trajectory`` starts the simulated robot at the trajectory's start pose: the slow approach
from the rest pose (half of a fourier5 recording) is left out, the trajectory rows are the
same. Every recording gets its own noise seed, so the measurement noise is drawn anew in
every session.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ident.errors import DynidError

__all__ = [
    "LABELS",
    "Recording",
    "RecordingError",
    "TrajectorySet",
    "plan_sets",
    "preset_supported",
    "record_all",
]

log = logging.getLogger(__name__)

#: Session labels in study order: the training session, then the validation sets.
LABELS = ("train", "fourier", "line", "arc")
#: ``daq record`` without a ``--sim-preset`` option: today's simulator, one preset.
TODAY = "today"


class RecordingError(DynidError):
    """A ``daq record --sim`` run of the study failed."""


@dataclass(frozen=True)
class TrajectorySet:
    """Trajectory names or files per label (``LABELS``)."""

    train: str = "fourier5"
    fourier: str = "fourier5_val"
    line: str = "line"
    arc: str = "arc"

    def get(self, label: str) -> str:
        return str(getattr(self, label))


@dataclass(frozen=True)
class Recording:
    """One session to record: where, which trajectory, noise seed, preset."""

    preset: str
    replicate: int
    label: str
    traj: str
    seed: int
    out: Path
    summary: dict[str, Any] = field(default_factory=dict, compare=False)

    def command(self, daq: Sequence[str], config: Path | None = None) -> list[str]:
        cmd = [*daq, "record", "--sim", "--traj", self.traj, "--out", str(self.out),
               "--force", "--no-progress", "--json", "--sim-seed", str(self.seed),
               "--sim-start", "trajectory"]
        if self.preset != TODAY:
            cmd += ["--sim-preset", self.preset]
        if config is not None:
            cmd += ["--config", str(config)]
        return cmd


def daq_command() -> list[str]:
    """The ``daq`` entry point next to this interpreter (the project's venv)."""
    exe = Path(sys.executable).with_name("daq")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("daq")
    if found is None:
        raise RecordingError("the daq command is not installed next to this Python.")
    return [found]


def preset_supported(daq: Sequence[str] | None = None) -> bool:
    """Does ``daq record`` have ``--sim-preset`` (the plant of issue 20)?"""
    out = subprocess.run([*(daq or daq_command()), "record", "--help"], capture_output=True,
                         text=True, check=False)
    return "--sim-preset" in out.stdout


def noise_seed(seed: int, replicate: int, label: str) -> int:
    """Each recording's own noise seed (the same for both presets: paired draws)."""
    return 1_000_000 * seed + 100 * replicate + LABELS.index(label) + 1


def plan_sets(work: Path, presets: Sequence[str], replicates: int, seed: int,
              trajs: TrajectorySet) -> list[Recording]:
    """Every recording of the study, preset by preset, replicate by replicate."""
    return [Recording(p, r, lab, trajs.get(lab), noise_seed(seed, r, lab),
                      work / p / f"rep{r}" / f"{lab}.parquet")
            for p in presets for r in range(replicates) for lab in LABELS]


#: Attempts per recording: a run the simulated cell stops early (a following error after
#: SYNC slots a loaded machine skipped) is recorded again, same seed; each failure is kept
#: in the summary's ``failed_attempts``.
ATTEMPTS = 6


def summary_path(out: Path) -> Path:
    """``<out>.study.json``: the ``daq record --json`` summary of a completed recording."""
    return out.with_name(out.name + ".study.json")


#: Following-error window of the study's cell copy (rad, every joint): the plant's default
#: CSP position gain (Kv 50/s, ``drivers.spec.ServoGains``) lags fourier5's joint 4 at its
#: peak 2.43 rad/s by about 0.049 rad plus the acceleration lag, past the shipped 0.05 rad.
FOLLOWING_ERROR_RAD = 0.15
#: Supervision times of the study's cell copy (ms): the in-process simulated drives share
#: the recorder's process, and a starved process (load 10+ on 2 cores) missed the shipped
#: 200 ms heartbeat timeout and 250 ms consumer time again and again.
HEARTBEAT_TIMEOUT_MS = 1000
CONSUMER_TIME_MS = 1000


def study_cell(work: Path) -> Path:
    """``work/cell/cell.toml``: the RH06 fixture folder copied, every joint's
    ``following_error_rad`` set to :data:`FOLLOWING_ERROR_RAD`, the heartbeat timeout and
    consumer time to :data:`HEARTBEAT_TIMEOUT_MS` and :data:`CONSUMER_TIME_MS` (nothing else
    changed)."""
    import re

    from ident.model.robot import load_robot

    src = Path(load_robot().urdf_path).parent
    dst = work / "cell"
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.py"))
    cfg = dst / "cell.toml"
    text = re.sub(r"(?m)^following_error_rad = .*$",
                  f"following_error_rad = {FOLLOWING_ERROR_RAD}", cfg.read_text())
    text = re.sub(r"(?m)^heartbeat_timeout_ms = \d+", f"heartbeat_timeout_ms = "
                  f"{HEARTBEAT_TIMEOUT_MS}", text)
    text = re.sub(r"(?m)^consumer_time_ms = \d+", f"consumer_time_ms = {CONSUMER_TIME_MS}",
                  text)
    cfg.write_text(text)
    return cfg


def _run_one(rec: Recording, daq: Sequence[str], config: Path | None = None) -> Recording:
    rec.out.parent.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    failures: list[str] = []
    for _ in range(ATTEMPTS):
        proc = subprocess.run(rec.command(daq, config), capture_output=True, text=True,
                              env=env, check=False)
        if proc.returncode == 0:
            break
        msg = (proc.stderr.strip().splitlines() or ["no message"])[-1]
        failures.append(msg)
        log.warning("%s: attempt %d failed: %s", rec.out, len(failures), msg)
    else:
        log.error("%s: failed %d times; left out of the study", rec.out, ATTEMPTS)
        return Recording(rec.preset, rec.replicate, rec.label, rec.traj, rec.seed, rec.out,
                         {"failed": failures[-1], "failed_attempts": failures})
    summary = {**json.loads(proc.stdout), "failed_attempts": failures}
    summary_path(rec.out).write_text(json.dumps(summary) + "\n")
    log.info("%s: %s samples, %s lost cycles", rec.out, summary.get("samples"),
             summary.get("lost_cycles"))
    return Recording(rec.preset, rec.replicate, rec.label, rec.traj, rec.seed, rec.out,
                     summary)


def _done_before(rec: Recording) -> Recording | None:
    path = summary_path(rec.out)
    if not (path.exists() and rec.out.exists()):
        return None
    return Recording(rec.preset, rec.replicate, rec.label, rec.traj, rec.seed, rec.out,
                     json.loads(path.read_text()))


def record_all(recs: Sequence[Recording], jobs: int = 2, reuse: bool = False,
               daq: Sequence[str] | None = None, config: Path | None = None
               ) -> list[Recording]:
    """Record ``recs``, ``jobs`` at a time; ``reuse``: keep sessions a completed earlier
    run left (their ``.study.json`` summary), recording only the others. A recording that
    failed every attempt comes back with ``summary["failed"]`` (its last message)."""
    cmd = list(daq or daq_command())
    done: dict[Path, Recording] = {}
    for r in recs:
        before = _done_before(r) if reuse else None
        if before is not None:
            done[r.out] = before
    todo = [r for r in recs if r.out not in done]
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        for rec in pool.map(lambda r: _run_one(r, cmd, config), todo):
            done[rec.out] = rec
    return [done[r.out] for r in recs]
