"""Means and spreads over noise draws (recording sets) and GA seeds.

A table cell of a seedless method pools one value per recording set; a GA method's cell
pools every (set, seed) pair. The spread is the sample standard deviation of the pooled
values; for GA methods :func:`seed_spread` also gives the part due to the GA seed alone
(the mean over sets of the standard deviation over seeds). Improvements over WLS are
formed per set (paired: the same recordings), then pooled.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bench.study.analysis import SetResult, family

__all__ = ["Cell", "improvement", "method_order", "pooled", "seed_spread"]


@dataclass(frozen=True)
class Cell:
    """Mean and sample standard deviation (``std`` 0 for a single value) of ``count`` values."""

    mean: float
    std: float
    count: int

    def text(self, digits: int = 3) -> str:
        return f"{self.mean:.{digits}f} ± {self.std:.{digits}f}"

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.mean) and np.isfinite(self.std))


def _cell(values: Sequence[float]) -> Cell:
    v = np.asarray(values, dtype=float)
    return Cell(float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0, int(v.size))


def method_order(sets: Sequence[SetResult]) -> list[str]:
    """Method families present, in report order."""
    order = ("ols", "wls", "wls-ga", "pc-wls", "pc-wls-ga", "irls", "wls-auto")
    have = {family(k) for s in sets for k in s.base}
    return [m for m in order if m in have] + sorted(have - set(order))


def _values(sets: Sequence[SetResult], method: str, get) -> list[np.ndarray]:
    return [np.asarray(get(s, k)) for s in sets for k in s.base if family(k) == method]


def pooled(sets: Sequence[SetResult], method: str, label: str | None) -> list[Cell]:
    """Per joint: validation RMS on ``label`` (``None``: training RMS) of ``method``."""
    def get(s: SetResult, k: str) -> np.ndarray:
        return s.train_rms[k] if label is None else s.val_rms[label][k]

    v = np.array(_values(sets, method, get))
    return [_cell(v[:, j]) for j in range(v.shape[1])]


def improvement(sets: Sequence[SetResult], method: str, label: str) -> list[Cell]:
    """Per joint: ``(RMS_WLS - RMS_m) / RMS_WLS · 100`` on ``label``, paired per set."""
    vals = [100.0 * (s.val_rms[label]["wls"] - s.val_rms[label][k]) / s.val_rms[label]["wls"]
            for s in sets for k in s.base if family(k) == method]
    v = np.array(vals)
    return [_cell(v[:, j]) for j in range(v.shape[1])]


def seed_spread(sets: Sequence[SetResult], method: str, label: str) -> np.ndarray:
    """(n,) mean over sets of the std over GA seeds of the validation RMS on ``label``."""
    per = []
    for s in sets:
        v = np.array([s.val_rms[label][k] for k in s.base if family(k) == method])
        if v.shape[0] > 1:
            per.append(v.std(axis=0, ddof=1))
    return np.mean(per, axis=0) if per else np.full(len(sets[0].truth), np.nan)
