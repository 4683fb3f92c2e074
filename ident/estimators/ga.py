"""WLS-GA: a binary genetic algorithm searching a box around the WLS solution (the paper, §3).

Steps, as the paper describes them, with the choices it leaves open made here:

* **Search box.** Around the seed estimate ``beta`` (normally WLS), parameter
  ``i`` may move by ``w_i = box · s_i`` with the scale
  ``s_i = max(std_i, rel_floor·|beta_i|, abs_floor)``: ``box`` is a number of WLS
  standard deviations, floored so a very well determined parameter still gets a
  box of ``box·rel_floor`` relative width (``abs_floor`` in the base parameter's
  own unit for parameters at 0). Grid step ``h_i = w_i / 2^(l-1)``; the paper's
  bounds are ``R_i = beta_i - 2^(l-1) h_i`` and ``T_i = R_i + (2^l - 1) h_i``, so
  the box is ``[beta_i - w_i, beta_i + w_i - h_i]`` and the seed is exactly the
  grid point of integer code ``2^(l-1)``.
* **Coding and decoding.** A chromosome is ``r`` genes of ``l`` bits (``l = 17``);
  gene bit ``b_i1`` is the least significant. :func:`decode_eq8` is the paper's
  Equation 8, ``F = R_i + (T_i - R_i)/(2^l - 1) · sum_j b_ij 2^(j-1)``; the GA
  evaluates the algebraically identical ``beta_i + (k - 2^(l-1)) h_i`` so the
  seed decodes to the seed bit for bit.
* **Initial population.** The seed's chromosome plus ``population - 1`` random
  chromosomes (uniform bits: uniform over the box grid).
* **Fitness** (Equation 7): ``F = 1/(1 + ||eps||)``, ``||eps||`` the Frobenius
  ("matrix") norm of the ``rows × n`` torque residual. Reading of the paper: the
  residual is the plain joint torque error (``fitness="unweighted"``, default),
  the quantity the paper's RMS tables judge; WLS already minimises the weighted
  norm exactly, so a GA on ``fitness="weighted"`` (each joint's residual divided
  by its WLS sigma) can at best tie it. Evaluated from :class:`JointLSQ` for the
  whole population at once: cost does not depend on the session length.
* **Selection:** roulette wheel (probability proportional to fitness), with
  replacement; **crossover:** consecutive selected pairs, with probability
  ``crossover``, swap their tails after one random point of the whole chromosome;
  **mutation:** every bit flips independently with probability ``mutation``.
* **Elitism:** the best individual so far replaces the worst child. So the best
  fitness per generation never decreases and never ends below the seed's.
  (With ``elitism=False`` a generation's best may drop; the estimate returned is
  still the best individual ever evaluated.)
* **History:** ``extra["best_fitness"]`` has ``generations + 1`` floats: the
  initial population's best, then the best of each generation's population.
  ``extra["seed_fitness"]`` is the seed's own fitness, ``extra["box_lower"]`` and
  ``extra["box_upper"]`` the bounds ``R`` and ``T``.

Reproducible: every random draw comes from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from ident.errors import ConfigError
from ident.estimators.common import Estimate
from ident.estimators.lsq import JointLSQ

FITNESS_KINDS = ("unweighted", "weighted")


@dataclass(frozen=True)
class GASettings:
    """Settings of the WLS-GA (defaults: the paper's §4.2 values).

    Attributes:
        population: individuals per generation (paper: 60).
        gene_bits: bits per parameter ``l`` (paper: 17).
        crossover: probability that a selected pair exchanges tails (paper: 0.6).
        mutation: probability that one bit flips (paper: 0.02).
        generations: number of generations (paper: 120).
        seed: seed of the numpy Generator.
        box: half-width of the search box in units of the scale ``s_i`` (module docstring).
        rel_floor: relative floor of ``s_i`` (fraction of ``|beta_i|``).
        abs_floor: absolute floor of ``s_i`` (base parameter units).
        elitism: keep the best individual from one generation to the next.
        fitness: ``"unweighted"`` or ``"weighted"`` torque residual in Equation 7.
    """

    population: int = 60
    gene_bits: int = 17
    crossover: float = 0.6
    mutation: float = 0.02
    generations: int = 120
    seed: int = 0
    box: float = 3.0
    rel_floor: float = 0.01
    abs_floor: float = 1e-6
    elitism: bool = True
    fitness: str = "unweighted"

    def __post_init__(self) -> None:
        checks = [
            (self.population >= 2, "population must be at least 2"),
            (1 <= self.gene_bits <= 52, "gene_bits must be between 1 and 52"),
            (0.0 <= self.crossover <= 1.0, "crossover must be a probability in [0, 1]"),
            (0.0 <= self.mutation <= 1.0, "mutation must be a probability in [0, 1]"),
            (self.generations >= 0, "generations must not be negative"),
            (self.box > 0 and np.isfinite(self.box), "box must be a positive number"),
            (self.rel_floor >= 0 and self.abs_floor > 0, "rel_floor >= 0 and abs_floor > 0"),
            (self.fitness in FITNESS_KINDS, f"fitness must be one of {FITNESS_KINDS}"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(f"GA settings: {msg} (got {self!r}).")


def decode_eq8(bits: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The paper's Equation 8: genes ``(..., r, l)`` of 0/1 -> values ``(..., r)``.

    ``bits[..., i, j-1]`` is ``b_ij`` (``j = 1`` least significant); ``lower`` and
    ``upper`` are ``R_i`` and ``T_i`` ``(r,)``.
    """
    bits = np.asarray(bits)
    nbits = bits.shape[-1]
    k = bits.astype(np.int64) @ (np.int64(1) << np.arange(nbits, dtype=np.int64))
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    return lower + (upper - lower) / (2.0**nbits - 1.0) * k


def encode(k: np.ndarray, nbits: int) -> np.ndarray:
    """Integer codes ``(..., r)`` in ``[0, 2^nbits)`` -> genes ``(..., r, nbits)`` (LSB first)."""
    k = np.asarray(k, dtype=np.int64)
    return ((k[..., None] >> np.arange(nbits, dtype=np.int64)) & 1).astype(np.uint8)


@dataclass(frozen=True)
class SearchBox:
    """The GA's box: ``center`` (the seed), grid ``step`` h, bounds ``lower``=R, ``upper``=T."""

    center: np.ndarray
    step: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    bits: int

    def decode(self, genes: np.ndarray) -> np.ndarray:
        """Genes ``(P, r, l)`` -> ``(P, r)``; equals :func:`decode_eq8` with ``lower, upper``."""
        nb = self.bits
        k = genes.astype(np.int64) @ (np.int64(1) << np.arange(nb, dtype=np.int64))
        return self.center + (k - (1 << (nb - 1))) * self.step


def search_box(seed: Estimate, settings: GASettings) -> SearchBox:
    """Box around ``seed.base`` (module docstring)."""
    beta = np.asarray(seed.base, dtype=float)
    std = np.zeros_like(beta) if seed.base_std is None else np.asarray(seed.base_std, float)
    scale = np.maximum.reduce([np.nan_to_num(std), settings.rel_floor * np.abs(beta),
                               np.full_like(beta, settings.abs_floor)])
    nb = settings.gene_bits
    half = float(1 << (nb - 1))
    step = settings.box * scale / half
    lower = beta - half * step
    upper = lower + (2.0**nb - 1.0) * step
    return SearchBox(center=beta, step=step, lower=lower, upper=upper, bits=nb)


def _fitness_fn(lsq: JointLSQ, seed: Estimate, kind: str):
    if kind == "weighted":
        sigma = seed.extra.get("sigma") if seed.extra else None
        if sigma is None:
            raise ConfigError("GA settings: fitness 'weighted' needs a WLS seed with sigma.")
        c = 1.0 / np.asarray(sigma, dtype=float) ** 2
    else:
        c = np.ones(lsq.n)

    def fitness(x: np.ndarray) -> np.ndarray:
        norm = np.sqrt(lsq.residual_ss(x) @ c)
        f = 1.0 / (1.0 + norm)
        return np.nan_to_num(f, nan=0.0, posinf=0.0)

    return fitness


def wls_ga(
    lsq: JointLSQ, seed: Estimate, settings: GASettings, *, progress: bool = False,
    fitness_fn: Callable[[np.ndarray], np.ndarray] | None = None, method: str = "wls-ga",
) -> Estimate:
    """Genetic search around ``seed`` (normally the WLS estimate); see the module docstring.

    ``fitness_fn``: ``(P, r)`` candidates -> ``(P,)`` fitness, replacing Equation 7 (the
    physically consistent variant searches full parameters with an infeasibility
    penalty, :mod:`ident.estimators.pcga`); ``method`` names the estimate.
    """
    t0 = time.perf_counter()
    s = settings
    rng = np.random.default_rng(s.seed)
    box = search_box(seed, s)
    r, nb, P = box.center.size, s.gene_bits, s.population
    L = r * nb
    fitness = fitness_fn if fitness_fn is not None else _fitness_fn(lsq, seed, s.fitness)

    pop = rng.integers(0, 2, size=(P, L), dtype=np.uint8)
    pop[0] = encode(np.full(r, 1 << (nb - 1)), nb).reshape(L)
    fit = fitness(box.decode(pop.reshape(P, r, nb)))
    seed_fitness = float(fit[0])
    best_i = int(np.argmax(fit))
    best, best_fit = pop[best_i].copy(), float(fit[best_i])
    history = [best_fit]
    cols = np.arange(L)
    n_pairs = P // 2

    gens = range(s.generations)
    it = tqdm(gens, desc="wls-ga", unit="gen", file=sys.stderr) if progress else gens
    for _ in it:
        total = float(fit.sum())
        prob = fit / total if total > 0 else np.full(P, 1.0 / P)
        children = pop[rng.choice(P, size=P, p=prob)]
        a, b = children[0 : 2 * n_pairs : 2], children[1 : 2 * n_pairs : 2]
        cross = rng.random(n_pairs) < s.crossover
        point = rng.integers(1, L, size=n_pairs) if L > 1 else np.ones(n_pairs, dtype=int)
        swap = (cols[None, :] >= point[:, None]) & cross[:, None]
        a_new = np.where(swap, b, a)
        b_new = np.where(swap, a, b)
        children[0 : 2 * n_pairs : 2], children[1 : 2 * n_pairs : 2] = a_new, b_new
        children ^= (rng.random((P, L)) < s.mutation).astype(np.uint8)
        fit = fitness(box.decode(children.reshape(P, r, nb)))
        if s.elitism:
            worst = int(np.argmin(fit))
            children[worst], fit[worst] = best, best_fit
        pop = children
        gi = int(np.argmax(fit))
        if fit[gi] > best_fit:  # best ever (what elitism carries and what is returned)
            best, best_fit = pop[gi].copy(), float(fit[gi])
        history.append(float(fit[gi]))

    beta = box.decode(best.reshape(1, r, nb))[0]
    seconds = time.perf_counter() - t0
    extra = {
        **dataclasses.asdict(s),
        "best_fitness": history,
        "seed_fitness": seed_fitness,
        "seed_method": seed.method,
        "box_lower": box.lower.tolist(),
        "box_upper": box.upper.tolist(),
    }
    return Estimate(method=method, base=beta, base_std=None, seconds=seconds, extra=extra)
