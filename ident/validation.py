"""Validation of identified models on held-out sessions (the paper's Tables 2 and 3).

:func:`validate` preprocesses a validation session with the identification's resolved
settings, predicts its torque with every method's extended base parameters and returns
the ``validation`` record of ``result.json`` (RMS per joint and method, improvement
over WLS) and a thinned :class:`ValidationData` for the plots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ident.config import PreprocessSettings
from ident.errors import InputError
from ident.model.design import Design
from ident.prep.preprocess import plan_preprocess
from ident.session.quality import assess

__all__ = ["PLOT_POINTS", "ValidationData", "validate"]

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




def validate(
    design: Design,
    betas: dict[str, np.ndarray],
    label: str,
    session: Any,
    settings: PreprocessSettings,
    chunk: int,
) -> tuple[dict[str, Any], ValidationData]:
    """``(record, data)`` of one validation ``session`` (a Session or SessionFile)."""
    robot = design.robot
    path = session.path
    try:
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
        for rows, yb in design.blocks(block, chunk=chunk):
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
