"""K-fold cross-validation over trajectory periods, from per-fold least-squares factors.

The training samples are dealt into ``k`` folds by time: with a periodic excitation
(the session metadata's trajectory base frequency) period ``p`` of the trajectory
goes to fold ``p mod k``, so every fold holds whole periods; otherwise the session is
cut into ``k`` contiguous spans. Model selection (:mod:`ident.estimators.friction_auto`)
deals short interleaved blocks instead (``block_s``): see :meth:`FoldBuilders.block_length`.
One :class:`ident.estimators.lsq.LSQBuilder` per fold collects
the fold's factors in the same streaming pass that builds the training problem;
fold ``i``'s estimate is then computed from the merged factors of the other folds
(:func:`merge`) and judged on fold ``i``'s own (``||y - Phi b||² = ||z - R b||² + rss0``),
so no sample is read twice.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import scipy.linalg

from ident.estimators.lsq import JointLSQ, LSQBuilder

__all__ = ["FoldBuilders", "cross_validate", "merge", "trajectory_period_s"]

_HZ_KEYS = ("base_frequency_hz", "base_hz", "f0_hz", "fundamental_hz", "freq_hz")
_RAD_KEYS = ("base_frequency_rad_s", "wf", "omega_f", "base_omega")


def trajectory_period_s(meta: Mapping[str, Any]) -> float | None:
    """The excitation's period (s) from the session metadata's trajectory, if stated."""
    traj = meta.get("trajectory")
    if not isinstance(traj, Mapping):
        return None
    for k in _HZ_KEYS:
        v = traj.get(k)
        if isinstance(v, int | float) and v > 0:
            return 1.0 / float(v)
    for k in _RAD_KEYS:
        v = traj.get(k)
        if isinstance(v, int | float) and v > 0:
            return 2 * math.pi / float(v)
    return None


def merge(parts: Sequence[JointLSQ]) -> JointLSQ:
    """One :class:`JointLSQ` of the union of the parts' samples (re-factored per joint)."""
    first = parts[0]
    n, r = first.n, first.r
    R = np.zeros((n, r, r))
    z = np.zeros((n, r))
    rss0 = np.zeros(n)
    rows = np.zeros(n, dtype=np.int64)
    for j in range(n):
        A = np.vstack([p.R[j] for p in parts])
        b = np.concatenate([p.z[j] for p in parts])
        Q, Rj = scipy.linalg.qr(A, mode="economic", check_finite=False)
        zj = Q.T @ b
        res = b - Q @ zj
        R[j], z[j] = Rj, zj
        rss0[j] = float(res @ res) + sum(float(p.rss0[j]) for p in parts)
        rows[j] = sum(int(p.rows[j]) for p in parts)
    return JointLSQ(R=R, z=z, rss0=rss0, rows=rows)


class FoldBuilders:
    """``k`` builders; :meth:`add` deals a block's rows into folds by their times.

    ``block_s``: deal interleaved blocks of about this length (s), block ``b`` to fold
    ``b mod k`` (:meth:`block_length`), instead of whole periods or contiguous spans.
    """

    def __init__(self, n: int, r: int, k: int, t0: float, duration: float,
                 period: float | None, *, block_s: float | None = None) -> None:
        if k < 2:
            raise ValueError(f"cross-validation needs at least 2 folds, got {k}")
        self.k, self.t0, self.period = int(k), float(t0), period
        n_periods = math.ceil(duration / period - 1e-9) if period else 0
        self.block = self.block_length(block_s, period, self.k) if block_s else None
        self.by_period = self.block is None and period is not None and n_periods >= k
        self.span = duration / k if duration > 0 else 1.0
        self.builders = [LSQBuilder(n, r) for _ in range(self.k)]

    @staticmethod
    def block_length(block_s: float, period: float | None, k: int) -> float:
        """The interleaved blocks' length (s): ``block_s``, or with a periodic excitation
        the nearest whole fraction ``period / m`` of the period whose ``m`` is not a
        multiple of ``k`` (so consecutive periods' blocks rotate through the folds and no
        fold holds one phase of the trajectory only).

        Why blocks for model selection: a term that acts only in part of the recording
        (an offset against direction-dependent Coulomb levels, told apart only at
        standstill) is judged only if every training set holds some of that part. Whole
        periods or spans can put every standstill into one fold; blocks a few seconds
        long spread each standstill over several folds, and are still far longer than
        the filtered residual's correlation time (tens of ms), so held-out blocks stay
        held out."""
        if not period or period <= 0:
            return float(block_s)
        m = max(1, round(period / block_s))
        while m % k == 0:
            m += 1
        return float(period) / m

    @property
    def split(self) -> str:
        if self.block is not None:
            return (f"interleaved blocks of {self.block:.4g} s, block b in fold b mod {self.k}")
        if self.by_period:
            return f"trajectory periods of {self.period:g} s, period p in fold p mod {self.k}"
        return f"{self.k} contiguous spans of {self.span:.4g} s"

    def fold_of(self, t: np.ndarray) -> np.ndarray:
        """Fold index ``(N,)`` of sample times ``t`` (s)."""
        if self.block is not None:
            return np.floor((t - self.t0) / self.block).astype(np.int64) % self.k
        if self.by_period:
            assert self.period is not None
            return np.floor((t - self.t0) / self.period).astype(np.int64) % self.k
        return np.clip(np.floor((t - self.t0) / self.span).astype(np.int64), 0, self.k - 1)

    def add(self, yb: np.ndarray, tau: np.ndarray, t: np.ndarray) -> None:
        fold = self.fold_of(np.asarray(t, dtype=float))
        if fold.size == 0:
            return
        cuts = np.flatnonzero(np.diff(fold)) + 1
        if cuts.size < self.k:  # time-ordered rows: a few runs, added as views (no copy)
            for a, b in zip([0, *cuts], [*cuts, fold.size], strict=True):
                self.builders[int(fold[a])].add(yb[a:b], tau[a:b])
            return
        for i in range(self.k):
            sel = fold == i
            if sel.any():
                self.builders[i].add(yb[sel], tau[sel])

    def build(self) -> list[JointLSQ]:
        return [b.build() for b in self.builders]


def cross_validate(folds: Sequence[JointLSQ], estimators: Mapping[str, Callable[[JointLSQ],
                   np.ndarray]], split: str) -> dict[str, Any]:
    """Per method, the held-out RMS per joint of every fold and their pooled RMS.

    ``estimators``: method -> function from a training :class:`JointLSQ` to its base
    estimate. A fold whose training part cannot identify the model is skipped (noted).
    """
    k = len(folds)
    n = folds[0].n
    fold_rms: dict[str, list[list[float] | None]] = {m: [] for m in estimators}
    ss = {m: np.zeros(n) for m in estimators}
    cnt = {m: np.zeros(n) for m in estimators}
    notes: list[str] = []
    from ident.errors import IdentificationError

    for i in range(k):
        train = merge([f for j, f in enumerate(folds) if j != i])
        held = folds[i]
        for m, fn in estimators.items():
            try:
                beta = fn(train)
            except IdentificationError as exc:
                fold_rms[m].append(None)
                notes.append(f"fold {i + 1}, {m}: {exc}")
                continue
            res = held.residual_ss(beta)
            rows = np.maximum(held.rows, 1)
            fold_rms[m].append([float(x) for x in np.sqrt(res / rows)])
            ss[m] += res
            cnt[m] += held.rows
    rms = {m: [float(x) for x in np.sqrt(ss[m] / np.maximum(cnt[m], 1))] for m in estimators}
    return {"folds": k, "split": split, "rms": rms, "fold_rms": fold_rms, "notes": notes}
