"""The readings of "a base angular frequency of 0.05 rad/s and an interval angular
frequency of 0.3 rad/s" (the paper, §4.2), each designed with the same tool and settings.

* ``shipped`` (what ``fixtures/rh06/fourier5.traj.json`` is): 0.05 is a frequency in Hz,
  ``ω_f = 2π · 0.05 = 0.314 rad/s``, the "0.3 rad/s" its rounded angular value; harmonics
  0.31 … 1.57 rad/s, period 20 s.
* ``wf=0.3``: ``ω_f = 0.3 rad/s`` literally (the harmonic spacing, the "interval");
  harmonics 0.3 … 1.5 rad/s, period 20.9 s.
* ``wf=0.05``: ``ω_f = 0.05 rad/s`` literally; harmonics 0.05 … 0.25 rad/s, period 125.7 s.
* not designed: harmonics at ``0.05 + 0.3 (l - 1)`` rad/s (0.05, 0.35, …, 1.25; period
  125.7 s): the design tool has harmonics ``l · ω_f`` only.

Both designed alternatives were made by ``daq traj design --seed 0 --starts 4 --screen 10
--freq F`` (the command the shipped file records), ``F = ω_f / 2π``; the files are in
``bench/study_traj/``. Per reading: the condition number of the base regressor over one
period (dense, 50 Hz), and one ``daq record --sim`` session of it identified by WLS and
validated on the study's first validation sets.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["READINGS", "Reading", "grid_condition"]

HERE = Path(__file__).resolve().parents[1] / "study_traj"


@dataclass(frozen=True)
class Reading:
    key: str
    traj: str
    wf: float
    text: str


READINGS = (
    Reading("shipped", "fourier5", 2 * np.pi * 0.05,
            "0.05 read as Hz: ω_f = 2π·0.05 = 0.314 rad/s; harmonics 0.31–1.57 rad/s; "
            "period 20 s"),
    Reading("wf=0.3", str(HERE / "fourier5_wf0.3.traj.json"), 0.3,
            "ω_f = 0.3 rad/s (the 'interval' as harmonic spacing); harmonics 0.3–1.5 rad/s; "
            "period 20.9 s"),
    Reading("wf=0.05", str(HERE / "fourier5_wf0.05.traj.json"), 0.05,
            "ω_f = 0.05 rad/s literally; harmonics 0.05–0.25 rad/s; period 125.7 s"),
)


def grid_condition(traj: str, rate_hz: float = 50.0) -> dict[str, Any]:
    """Condition number of the stacked base regressor over one period of ``traj``, and
    the peak |q|, |dq|, |ddq| amplitudes about the offset (rad, rad/s, rad/s²)."""
    from daq.traj import load_trajectory
    from ident.model.base import compute_base
    from ident.model.regressor import regressor
    from ident.model.robot import load_robot

    robot = load_robot()
    tr = load_trajectory(traj, Path(robot.urdf_path).parent)
    t = np.arange(0.0, tr.duration, 1.0 / rate_hz)
    q, dq, ddq = tr.sample(t)
    w = compute_base(robot, seed=0).reduce(regressor(robot, q, dq, ddq))
    a = np.asarray(w).reshape(-1, w.shape[-1])
    sv = np.linalg.svd(a, compute_uv=False)
    return {"cond": float(sv[0] / sv[-1]), "duration_s": float(tr.duration),
            "ddq_peak": np.abs(ddq).max(axis=0).tolist(),
            "dq_peak": np.abs(dq).max(axis=0).tolist()}
