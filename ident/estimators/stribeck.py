"""The GA stage that finds each joint's Stribeck velocity ``vs``; linear parameters from WLS.

The Stribeck column of joint ``j``, ``s(dq_j)·exp(-(dq_j/vs_j)²)``, is nonlinear in
``vs_j`` only. For a log-spaced grid of ``G = 2^bits`` candidate velocities
(:meth:`ident.model.friction.FrictionModel.vs_grid`) :class:`StribeckStats` accumulates, in
the same streaming pass that builds the :class:`ident.estimators.lsq.JointLSQ` of every other
column ``Phi_j``, the cross products each candidate needs: ``Phi_j^T f_jg`` ``(p,)``,
``f_jg^T f_jg`` and ``f_jg^T y_j``. A candidate ``vs`` vector (one grid index per joint)
is then scored without touching the data again: the weighted normal equations of
``[Phi, f(vs)]`` (``p + n`` unknowns, Jacobi-scaled) give the WLS fit and its weighted
residual ``RSS_w``; fitness ``1 / (1 + sqrt(RSS_w))``.

Search: a binary GA (roulette selection, one-point crossover, bit-flip mutation,
elitism; :class:`ident.estimators.GASettings` for its sizes and seed), each gene a grid
index, followed by a coordinate polish (each joint's index over the whole grid, until
no move improves). The caller then re-identifies with ``vs`` fixed, by QR on a fresh
pass (the normal equations here only rank candidates).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ident.estimators.ga import GASettings, encode
from ident.estimators.lsq import JointLSQ
from ident.model.friction import FrictionModel

__all__ = ["VS_BITS", "StribeckStats", "search_vs"]

#: Bits per gene: the grid has ``2**VS_BITS`` candidate velocities.
VS_BITS = 7


@dataclass
class StribeckStats:
    """Cross products of the Stribeck grid columns with the other columns and the torque."""

    friction: FrictionModel
    n: int
    p: int
    grid: np.ndarray = field(init=False)
    C: np.ndarray = field(init=False)  # (n, p, G)  Phi_j^T f_jg
    d: np.ndarray = field(init=False)  # (n, G)     f_jg^T f_jg
    e: np.ndarray = field(init=False)  # (n, G)     f_jg^T y_j

    def __post_init__(self) -> None:
        self.grid = self.friction.vs_grid(1 << VS_BITS)
        g = self.grid.size
        self.C = np.zeros((self.n, self.p, g))
        self.d = np.zeros((self.n, g))
        self.e = np.zeros((self.n, g))

    def add(self, phi: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> None:
        """Add a block: ``phi (N, n, p)`` other columns, ``dq (N, n)`` rad/s, ``tau (N, n)``."""
        s = self.friction.coulomb_sign(dq)
        for j in range(self.n):
            ph, y = phi[:, j, :], tau[:, j]
            ok = np.isfinite(y) & np.all(np.isfinite(ph), axis=1) & np.isfinite(dq[:, j])
            if not ok.all():
                ph, y = ph[ok], y[ok]
            f = s[ok, j, None] * np.exp(-((dq[ok, j, None] / self.grid[None, :]) ** 2))
            self.C[j] += ph.T @ f
            self.d[j] += np.einsum("ig,ig->g", f, f)
            self.e[j] += y @ f


def _scores(lsq: JointLSQ, st: StribeckStats, w2: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Weighted RSS ``(P,)`` of candidate grid indices ``idx (P, n)``."""
    n, p = lsq.n, lsq.r
    P = idx.shape[0]
    g0 = np.einsum("j,jab,jac->bc", w2, lsq.R, lsq.R)  # (p, p)
    b0 = np.einsum("j,jab,ja->b", w2, lsq.R, lsq.z)
    y2 = float(np.sum(w2 * (np.einsum("ja,ja->j", lsq.z, lsq.z) + lsq.rss0)))
    m = p + n
    A = np.zeros((P, m, m))
    b = np.zeros((P, m))
    A[:, :p, :p] = g0
    b[:, :p] = b0
    jj = np.arange(n)
    cross = st.C[jj[None, :], :, idx]  # (P, n, p)
    cross = cross * w2[None, :, None]
    A[:, :p, p:] = np.transpose(cross, (0, 2, 1))
    A[:, p:, :p] = cross
    A[:, p + jj, p + jj] = st.d[jj[None, :], idx] * w2[None, :]
    b[:, p:] = st.e[jj[None, :], idx] * w2[None, :]
    diag = np.einsum("pii->pi", A)
    scale = 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0))
    As = A * scale[:, :, None] * scale[:, None, :]
    As[:, np.arange(m), np.arange(m)] += 1e-12
    bs = b * scale
    x = np.linalg.solve(As, bs[..., None])[..., 0]
    rss = y2 - np.einsum("pi,pi->p", x, bs)
    return np.maximum(rss, 0.0)


def search_vs(lsq: JointLSQ, stats: StribeckStats, sigma: np.ndarray, settings: GASettings
              ) -> tuple[np.ndarray, dict[str, Any]]:
    """``(vs (n,), info)``: the GA over grid indices, then the coordinate polish.

    ``sigma``: per-joint WLS noise levels ``(n,)`` (the weights are ``1/sigma²``).
    """
    t0 = time.perf_counter()
    s = settings
    rng = np.random.default_rng(s.seed)
    n, nb = lsq.n, VS_BITS
    w2 = 1.0 / np.asarray(sigma, dtype=float) ** 2
    powers = np.int64(1) << np.arange(nb, dtype=np.int64)

    def decode(genes: np.ndarray) -> np.ndarray:
        return genes.reshape(genes.shape[0], n, nb).astype(np.int64) @ powers

    def fitness(genes: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.sqrt(_scores(lsq, stats, w2, decode(genes))))

    L, P = n * nb, s.population
    pop = rng.integers(0, 2, size=(P, L), dtype=np.uint8)
    pop[0] = encode(np.full(n, (1 << nb) // 2), nb).reshape(L)
    fit = fitness(pop)
    best_i = int(np.argmax(fit))
    best, best_fit = pop[best_i].copy(), float(fit[best_i])
    history = [best_fit]
    cols = np.arange(L)
    half = P // 2
    for _ in range(s.generations):
        total = float(fit.sum())
        prob = fit / total if total > 0 else np.full(P, 1.0 / P)
        ch = pop[rng.choice(P, size=P, p=prob)]
        a, bb = ch[0:2 * half:2], ch[1:2 * half:2]
        cross = rng.random(half) < s.crossover
        point = rng.integers(1, L, size=half)
        swap = (cols[None, :] >= point[:, None]) & cross[:, None]
        ch[0:2 * half:2], ch[1:2 * half:2] = np.where(swap, bb, a), np.where(swap, a, bb)
        ch ^= (rng.random((P, L)) < s.mutation).astype(np.uint8)
        fit = fitness(ch)
        worst = int(np.argmin(fit))
        ch[worst], fit[worst] = best, best_fit
        pop = ch
        gi = int(np.argmax(fit))
        if fit[gi] > best_fit:
            best, best_fit = pop[gi].copy(), float(fit[gi])
        history.append(float(fit[gi]))
    idx = decode(best[None, :])[0]
    ga_rss = float(_scores(lsq, stats, w2, idx[None, :])[0])
    rss = ga_rss
    g = stats.grid.size
    for _ in range(20):  # coordinate polish over the grid
        moved = False
        for j in range(n):
            cand = np.repeat(idx[None, :], g, axis=0)
            cand[:, j] = np.arange(g)
            sc = _scores(lsq, stats, w2, cand)
            k = int(np.argmin(sc))
            if sc[k] < rss * (1 - 1e-12) and k != idx[j]:
                idx[j], rss, moved = k, float(sc[k]), True
        if not moved:
            break
    vs = stats.grid[idx]
    info = {
        "search": "binary GA over a log grid of vs, then coordinate polish",
        "grid": [float(stats.grid[0]), float(stats.grid[-1]), int(g)],
        "population": s.population, "generations": s.generations, "seed": s.seed,
        "crossover": s.crossover, "mutation": s.mutation, "gene_bits": nb,
        "best_fitness": history,
        "weighted_rss_ga": ga_rss, "weighted_rss": rss,
        "vs": vs.tolist(), "seconds": time.perf_counter() - t0,
    }
    return vs, info
