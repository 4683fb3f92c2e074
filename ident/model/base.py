"""Base (identifiable) parameters: which combinations of the 13·n parameters the torques see.

:func:`compute_base` stacks the regressor of random states (positions uniform
within the joint limits, velocities uniform in ``±dq_max`` so both signs excite
the Coulomb columns, accelerations uniform in ``±ACC_SCALE·dq_max`` per second)
and then:

1. drops the columns that are identically zero (parameters no joint torque
   depends on, e.g. the inertia of the first link about axes other than its own);
2. scales every remaining column to unit norm and finds the rank with a pivoted
   QR (``scipy.linalg.qr(..., pivoting=True)``): the number of ``|R_ii| > tol·|R_00|``;
3. chooses *which* columns are the independent ones deterministically, by a
   greedy Gram-Schmidt pass in a fixed priority order (joints from the base out;
   inside a joint ``Ixx Iyy Izz Ixy Ixz Iyz mx my mz m Im fc fv``). The pivoted
   QR alone would break ties between exactly equal columns (``joint1.Izz`` and
   ``joint1.Im``) by rounding noise, so its choice could change with the seed;
   with this order the result does not, and it reads like the classical
   regrouping (distal masses folded into proximal first moments and inertias,
   rotor inertia into the link's own axis inertia). If the greedy pass does not
   reach the QR rank (never seen on a well-posed model) the pivoted QR's own
   columns are used;
4. computes the regrouping coefficients ``K = R1^{-1} R2`` from a QR of the
   columns ordered ``[independent, dependent]``, cleaning entries with
   ``|K| < 1e-10`` to exactly 0. Then ``beta = P[independent] + K · P[dependent]``.

Because the dependencies are structural, the rank and the chosen columns do
not depend on the seed or the number of samples (tested).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ident.model.params import N_PARAMS, PARAM_NAMES, full_names
from ident.model.regressor import regressor
from ident.model.robot import RobotModel

log = logging.getLogger(__name__)

#: Default relative rank tolerance on the unit-norm columns.
DEFAULT_TOL = 1e-8
#: Combination coefficients smaller than this are set to exactly 0.
CLEAN = 1e-10
#: Random accelerations are uniform in ``±ACC_SCALE * dq_max`` (1/s · rad/s).
ACC_SCALE = 2.0
#: Order in which one joint's parameters are offered to the greedy selection.
PRIORITY: tuple[str, ...] = (
    "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz", "mx", "my", "mz", "m", "Im", "fc", "fv",
)  # fmt: skip


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class BaseParameters:
    """Map between the full ``(n_full,)`` parameters and the ``(rank,)`` base parameters.

    Attributes:
        n_full: number of full parameters (13·n).
        rank: number of base parameters.
        independent: ``(rank,)`` ascending indices of the full columns kept.
        beta_map: ``(rank, n_full)``; ``beta = beta_map @ P``.
        names: human-readable base names, ``"joint2.Ixx + 0.3481*joint3.m - ..."``.
        dropped: indices of full columns that are identically zero (unidentifiable).
    """

    n_full: int
    rank: int
    independent: np.ndarray
    beta_map: np.ndarray
    names: tuple[str, ...]
    dropped: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    def reduce(self, Y: np.ndarray) -> np.ndarray:
        """``(..., n_full)`` regressor columns -> ``(..., rank)`` base regressor."""
        Y = np.asarray(Y)
        if Y.shape[-1] != self.n_full:
            raise ValueError(f"expected {self.n_full} regressor columns, got shape {Y.shape}")
        return Y[..., self.independent]

    def from_full(self, P: np.ndarray) -> np.ndarray:
        """``(n_full,)`` (or ``(..., n_full)``) full parameters -> base parameters."""
        P = np.asarray(P, dtype=float)
        if P.shape[-1] != self.n_full:
            raise ValueError(f"expected {self.n_full} parameters, got shape {P.shape}")
        return P @ self.beta_map.T

    def to_full(self, beta: np.ndarray) -> np.ndarray:
        """``(rank,)`` (or ``(..., rank)``) base -> full vector that reproduces it.

        The independent parameters take the base values, every other one is 0, so
        ``Y @ to_full(beta) == reduce(Y) @ beta`` for every sample.
        """
        beta = np.asarray(beta, dtype=float)
        if beta.shape[-1] != self.rank:
            raise ValueError(f"expected {self.rank} base parameters, got shape {beta.shape}")
        out = np.zeros((*beta.shape[:-1], self.n_full))
        out[..., self.independent] = beta
        return out


def random_states(
    robot: RobotModel, rng: np.random.Generator, n_samples: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random ``(n_samples, n)`` states within the limits (see the module docstring)."""
    shape = (n_samples, robot.n)
    q = rng.uniform(robot.q_min, robot.q_max, size=shape)
    dq = rng.uniform(-1.0, 1.0, size=shape) * robot.dq_max
    ddq = rng.uniform(-1.0, 1.0, size=shape) * ACC_SCALE * robot.dq_max
    return q, dq, ddq


def _greedy(ws: np.ndarray, order: np.ndarray, tol: float) -> list[int]:
    """Columns of ``ws`` (unit norm) not in the span of the ones accepted before them."""
    basis = np.zeros((ws.shape[0], 0))
    chosen: list[int] = []
    for c in order:
        v = ws[:, c].copy()
        for _ in range(2):  # re-orthogonalise once for stability
            v -= basis @ (basis.T @ v)
        norm = float(np.linalg.norm(v))
        if norm > tol:
            basis = np.column_stack([basis, v / norm])
            chosen.append(int(c))
    return chosen


def _format_name(head: str, coefs: np.ndarray, dep_names: list[str]) -> str:
    parts = [head]
    for c, nm in zip(coefs, dep_names, strict=True):
        if c == 0.0:
            continue
        sign = "-" if c < 0 else "+"
        mag = abs(c)
        unit = abs(mag - 1.0) < 1e-9
        parts.append(f"{sign} {nm}" if unit else f"{sign} {mag:.6g}*{nm}")
    return " ".join(parts)


def compute_base(
    robot: RobotModel, *, seed: int = 0, n_samples: int = 200, tol: float | None = None
) -> BaseParameters:
    """Base parameters of ``robot`` from ``n_samples`` random states (seeded).

    Args:
        seed: seed of the numpy Generator drawing the states.
        n_samples: number of random states (each gives ``n`` regressor rows).
        tol: relative rank tolerance on unit-norm columns (default :data:`DEFAULT_TOL`).
    """
    n_full = N_PARAMS * robot.n
    if n_samples * robot.n < 2 * n_full:
        raise ValueError(f"n_samples={n_samples} is too few for {n_full} parameters")
    tol = DEFAULT_TOL if tol is None else float(tol)
    rng = np.random.default_rng(seed)
    W = regressor(robot, *random_states(robot, rng, n_samples)).reshape(-1, n_full)
    norms = np.linalg.norm(W, axis=0)
    live = np.flatnonzero(norms > CLEAN * max(float(norms.max()), 1.0))
    dropped = np.setdiff1d(np.arange(n_full), live)
    ws = np.zeros_like(W)
    ws[:, live] = W[:, live] / norms[live]

    _, R, piv = scipy.linalg.qr(ws[:, live], mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    rank = int(np.sum(diag > tol * diag[0])) if diag.size else 0

    prio = {nm: k for k, nm in enumerate(PRIORITY)}
    order = sorted(live, key=lambda c: (c // N_PARAMS, prio[PARAM_NAMES[c % N_PARAMS]]))
    chosen = _greedy(ws, np.array(order, dtype=int), tol)
    if len(chosen) != rank:
        log.warning("greedy base selection found %d columns, QR rank %d: using QR pivots",
                    len(chosen), rank)
        chosen = [int(c) for c in live[piv[:rank]]]
    indep = np.array(sorted(chosen), dtype=int)
    dep = np.setdiff1d(live, indep)

    _, R2full = scipy.linalg.qr(np.column_stack([ws[:, indep], ws[:, dep]]), mode="economic")
    r1, r2 = R2full[:rank, :rank], R2full[:rank, rank:]
    ks = scipy.linalg.solve_triangular(r1, r2) if dep.size else np.zeros((rank, 0))
    K = ks * norms[dep][None, :] / norms[indep][:, None]
    K[np.abs(K) < CLEAN] = 0.0

    beta_map = np.zeros((rank, n_full))
    beta_map[np.arange(rank), indep] = 1.0
    beta_map[:, dep] = K
    fn = full_names(robot.joint_names)
    dep_names = [fn[c] for c in dep]
    names = tuple(_format_name(fn[c], K[i], dep_names) for i, c in enumerate(indep))
    log.debug("base parameters: rank %d of %d (%d zero columns)", rank, n_full, dropped.size)
    return BaseParameters(
        n_full=n_full,
        rank=rank,
        independent=_ro(indep),
        beta_map=_ro(beta_map),
        names=names,
        dropped=_ro(dropped),
    )
