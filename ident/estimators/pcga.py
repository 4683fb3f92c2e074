"""PC-WLS-GA: the paper's genetic search, over full parameters, penalising infeasibility.

The WLS-GA searches base parameters, where physical consistency cannot be judged
cheaply. This variant searches the *full* extended vector ``P`` in a box around the
PC-WLS solution (so the seed is feasible), with the GA of :mod:`ident.estimators.ga`
(same coding, selection, crossover, mutation, elitism) and the fitness

    F = 1 / (1 + ||eps(beta_map·P)|| + mu·v(P))

where ``||eps||`` is Equation 7's unweighted torque residual norm of the base the
candidate reproduces and ``v(P)`` its infeasibility: the sum over links of the
negative part of the smallest pseudo-inertia eigenvalue, plus the negative parts of
``Im``, ``fc`` (``fc_pos``, ``fc_neg``) and ``fv``. ``mu`` (:data:`MU` times the seed's
``1 + ||eps||``, per unit of violation) makes any visibly infeasible candidate lose
against the seed, so with elitism the result is never worse than PC-WLS on Equation 7
and stays consistent (up to :data:`ident.model.consistency.TOL`).

The search box: ``box`` times ``max(rel_floor·|P_i|, abs_floor)``, from the GA settings
(:data:`REL_FLOOR` replaces the settings' floor when that is smaller: full parameters
have no standard deviations).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ident.estimators.common import Estimate
from ident.estimators.ga import GASettings, wls_ga
from ident.estimators.lsq import JointLSQ

__all__ = ["MU", "REL_FLOOR", "pc_wls_ga", "penalised_fitness", "violation"]

#: Penalty per unit of violation, relative to the seed's ``1 + ||eps||``.
MU = 1e3
#: Relative box scale of each full parameter (no standard deviation to scale by).
REL_FLOOR = 0.05


def violation(p_ext: np.ndarray, n: int, friction: Any) -> np.ndarray:
    """Infeasibility ``(P,)`` of candidates ``(P, 13n + n·k)`` (0: consistent)."""
    from ident.model.consistency import _friction_terms, pseudo_inertia
    from ident.model.params import N_INERTIAL, N_PARAMS

    p = np.atleast_2d(np.asarray(p_ext, dtype=float))
    p13 = p[:, : N_PARAMS * n].reshape(-1, n, N_PARAMS)
    eig = np.linalg.eigvalsh(pseudo_inertia(p13[..., :N_INERTIAL]))[..., 0]  # (P, n)
    v = np.sum(np.maximum(-eig, 0.0), axis=1)
    k = len(friction.extra_linear)
    ex = p[:, N_PARAMS * n:].reshape(-1, n, k) if k else None
    for term, idx in _friction_terms(friction):
        if idx is not None:
            vals = p13[..., idx]
        else:
            assert ex is not None
            vals = ex[..., friction.extra_linear.index(term)]
        v = v + np.sum(np.maximum(-vals, 0.0), axis=1)
    return np.asarray(v)


def _to_base(design: Any, p: np.ndarray) -> np.ndarray:
    from ident.model.params import N_PARAMS

    m13 = N_PARAMS * design.n
    bmap = np.asarray(design.base.beta_map)
    return np.concatenate([p[:, :m13] @ bmap.T, p[:, m13:]], axis=1)


def penalised_fitness(lsq: JointLSQ, design: Any, seed_base: np.ndarray
                      ) -> tuple[Any, float]:
    """``(fitness, mu)``: candidates ``(P, 13n + n·k)`` -> ``(P,)`` (module docstring)."""
    seed_norm = float(np.sqrt(np.sum(lsq.residual_ss(np.asarray(seed_base)))))
    mu = MU * (1.0 + seed_norm)
    n = design.n

    def fitness(p: np.ndarray) -> np.ndarray:
        norm = np.sqrt(np.sum(lsq.residual_ss(_to_base(design, p)), axis=1))
        f = 1.0 / (1.0 + norm + mu * violation(p, n, design.friction))
        return np.asarray(np.nan_to_num(f, nan=0.0, posinf=0.0))

    return fitness, mu


def pc_wls_ga(lsq: JointLSQ, design: Any, seed: Estimate, settings: GASettings, *,
              progress: bool = False) -> Estimate:
    """GA over full parameters around the PC-WLS ``seed`` (module docstring)."""
    full0 = np.asarray(seed.extra["full_parameters"], dtype=float)
    n = design.n
    fitness, mu = penalised_fitness(lsq, design, np.asarray(seed.base))

    s = dataclasses.replace(settings, rel_floor=max(settings.rel_floor, REL_FLOOR))
    start = Estimate(method="pc-wls", base=full0, base_std=None, seconds=0.0)
    est = wls_ga(lsq, start, s, progress=progress, fitness_fn=fitness, method="pc-wls-ga")
    p_best = np.asarray(est.base, dtype=float)
    extra = dict(est.extra)
    extra.pop("box_lower", None)
    extra.pop("box_upper", None)
    extra["full_parameters"] = p_best.tolist()
    extra["violation"] = float(violation(p_best, n, design.friction)[0])
    extra["mu"] = mu
    return Estimate(method="pc-wls-ga", base=_to_base(design, p_best[None, :])[0], base_std=None,
                    seconds=est.seconds + seed.seconds, extra=extra)
