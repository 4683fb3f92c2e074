"""IDIM-IV: instrumental variables from the closed loop simulated with the previous estimate.

In closed loop the drive's torque answers the measured positions, so a disturbance or
noise that enters the loop moves the positions the regressor is built from: the noise
correlates with the regressor and least squares is biased (Janot, Vandanjon, Gautier,
*IEEE TCST* 22(1), 2014). IDIM-IV replaces the regressor's own transpose by the
regressor of a *simulated* closed loop (the identified model driven by the same
reference through a model of the controller), which shares the excitation but none of
the noise:

    θ_{k+1} = (Σ_j w_j² Z_jᵀ Φ_j)⁻¹ Σ_j w_j² Z_jᵀ y_j,   Z = Φ(q_s, dq_s, ddq_s; θ_k)

starting from WLS (``w_j = 1/σ_j``, Gautier's weights), iterated until the estimate
stops moving (:data:`ITERATIONS` at most). The simulated positions go through the very
preprocessing of the measured ones (same grid, filter, derivatives, trim), so ``Z`` and
``Φ`` have the same rows.

Controller model (:class:`PDController`, gains are settings): per joint
``tau = kp (q_ref - q) + kd (dq_ref - dq)``, integrated by semi-implicit Euler with
``substeps`` steps per sample; the model's forward dynamics from the linear model
itself (mass matrix and bias torque by pinocchio's joint torque regressor and the
estimate, so any full vector reproducing the base one gives the same loop), rotor
inertia and the friction model explicitly.
Right choice: closed-loop data whose torque noise or disturbance reaches the positions
(stiff noise on the current loop, torque ripple, cogging) and a known reference and
controller; on open-loop or very stiffly tracked data it gives the answer of WLS.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from ident.errors import ConfigError, IdentificationError
from ident.estimators.common import Estimate
from ident.estimators.lsq import JointLSQ

__all__ = ["DIVERGED_RSS", "ITERATIONS", "PDController", "Reference", "idim_iv",
           "simulate_closed_loop"]

#: IV iterations at most (stops earlier when the relative change falls below TOL).
ITERATIONS = 6
TOL = 1e-4


@dataclass(frozen=True)
class PDController:
    """The drive's position loop, per joint: ``tau = kp (q_ref - q) + kd (dq_ref - dq)``.

    ``kp`` N·m/rad and ``kd`` N·m·s/rad ``(n,)``; ``substeps`` Euler steps per sample.
    """

    kp: tuple[float, ...]
    kd: tuple[float, ...]
    substeps: int = 4

    def __post_init__(self) -> None:
        if len(self.kp) != len(self.kd) or not all(k > 0 for k in (*self.kp, *self.kd)):
            raise ConfigError("the PD controller needs positive kp and kd per joint.")
        if self.substeps < 1:
            raise ConfigError("the PD controller needs at least one substep per sample.")


@dataclass(frozen=True)
class Reference:
    """The reference the controller tracked: ``t (N,)`` s, ``q (N, n)`` rad, ``dq (N, n)``."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    controller: PDController


def simulate_closed_loop(robot: Any, friction: Any, p_ext: np.ndarray, vs: np.ndarray | None,
                         ref: Reference, q0: np.ndarray, dq0: np.ndarray) -> np.ndarray:
    """Positions ``(N, n)`` of the model ``p_ext`` (extended full) under the PD loop."""
    import pinocchio as pin

    from ident.model.params import N_PARAMS, contract_to_pin

    n = robot.n
    model = robot.model
    p = np.asarray(p_ext, dtype=float)
    p13 = p[: N_PARAMS * n].reshape(n, N_PARAMS)
    # the linear model's own forward dynamics: M(q) e_k = (Y(q, 0, e_k) - Y(q, 0, 0)) P,
    # so any full vector reproducing the base one gives the same loop (no physical
    # inertia is needed, unlike ABA's)
    p10 = np.concatenate([contract_to_pin(p13[j, :10]) for j in range(n)])
    data = model.createData()
    reg = pin.computeJointTorqueRegressor
    zero = np.zeros(n)
    eye = np.eye(n)
    im = np.diag(p13[:, 10])
    kp, kd = np.asarray(ref.controller.kp), np.asarray(ref.controller.kd)
    sub = ref.controller.substeps
    q, dq = np.array(q0, dtype=float), np.array(dq0, dtype=float)
    out = np.empty((ref.t.size, n))
    out[0] = q
    fc, fv = p13[:, 11], p13[:, 12]
    ex = p[N_PARAMS * n:].reshape(n, -1)
    with np.errstate(over="ignore", invalid="ignore"):
        _integrate(ref, out, q, dq, kp, kd, sub, friction, vs, fc, fv, ex, reg, model, data,
                   zero, eye, p10, im)
    return out


def _integrate(ref: Reference, out: np.ndarray, q: np.ndarray, dq: np.ndarray, kp: np.ndarray,
               kd: np.ndarray, sub: int, friction: Any, vs: Any, fc: np.ndarray,
               fv: np.ndarray, ex: np.ndarray, reg: Any, model: Any, data: Any,
               zero: np.ndarray, eye: np.ndarray, p10: np.ndarray, im: np.ndarray) -> None:
    """Semi-implicit Euler of the PD loop, ``out[i]`` the positions at ``ref.t[i]``."""
    n = q.size
    for i in range(1, ref.t.size):
        h = (ref.t[i] - ref.t[i - 1]) / sub
        for s in range(sub):
            a = (s + 0.5) / sub  # reference interpolated inside the sample
            qr = (1 - a) * ref.q[i - 1] + a * ref.q[i]
            dqr = (1 - a) * ref.dq[i - 1] + a * ref.dq[i]
            tau = kp * (qr - q) + kd * (dqr - dq)
            fcol, extra = friction.coulomb_columns(dq[None, :], vs)
            tau_f = fc * fcol[0] + fv * dq + np.einsum("jk,jk->j", extra[0], ex)
            g = reg(model, data, q, zero, zero) @ p10
            m = np.column_stack([reg(model, data, q, zero, eye[k]) @ p10 for k in range(n)])
            m = m - g[:, None] + im
            hq = reg(model, data, q, dq, zero) @ p10
            try:
                ddq = scipy.linalg.cho_solve(scipy.linalg.cho_factor(m), tau - tau_f - hq)
            except (np.linalg.LinAlgError, ValueError) as exc:
                raise IdentificationError("IDIM-IV: the estimate's mass matrix is not "
                                          "positive definite along the simulated loop.") from exc
            dq = dq + h * ddq
            q = q + h * dq
        if not np.all(np.isfinite(q)):
            raise IdentificationError("IDIM-IV: the closed loop simulated with the estimate "
                                      "diverged (check the controller gains).")
        out[i] = q


#: An iterate whose weighted training RSS exceeds the least of the iterates before it by
#: this factor has left the data: the iteration stops there (its loop is not simulated).
DIVERGED_RSS = 10.0


def idim_iv(design: Any, theta_map: np.ndarray, start: Estimate, sigma: np.ndarray,
            instruments: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
            *, lsq: JointLSQ, iterations: int = ITERATIONS) -> Estimate:
    """IDIM-IV from ``start`` (WLS, free parameters ``θ``) with joint weights ``1/sigma``.

    ``instruments(beta)`` -> ``(ZtPhi (n, p, p), Zty (n, p), ZtZ (n, p, p))``: the cross
    products of the instruments of the loop simulated with the design-column estimate
    ``beta`` and the measured regressor and torque, per joint. ``lsq``: the
    :class:`ident.estimators.lsq.JointLSQ` of ``θ`` (WLS's problem).

    On strongly disturbed data the iteration need not settle: it keeps moving along
    directions the data hardly see (40-50 % of the estimate's norm per iteration on the
    test's loop) and now and then leaves for estimates far from the data, so its last
    iterate hung on the data's rounding (a 1e-12 change of the torque moved the model
    error from 1.0 % to 3.2 %). So the estimate returned is the iterate with the least
    weighted training RSS (each is an IV estimate; the one the data contradict
    least); an iterate beyond :data:`DIVERGED_RSS` times the best before it, or one whose
    loop cannot be simulated, ends the iteration.
    """
    t0 = time.perf_counter()
    theta = np.asarray(start.base, dtype=float)
    w2 = 1.0 / np.asarray(sigma, dtype=float) ** 2

    def rss(x: np.ndarray) -> float:
        return float(np.sum(w2 * lsq.residual_ss(x)))

    rss_wls = rss(theta)
    changes: list[float] = []
    tried: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []  # rss, θ, Z'Φ, Z'Z
    good = None
    for _ in range(max(1, iterations)):
        try:
            theta, (zp, zy, zz) = _instruments_at(instruments, theta_map, theta, good)
        except IdentificationError:  # this iterate's loop cannot be simulated, however halved
            if tried:
                break  # the best iterate so far stands
            raise
        good = theta
        a = np.einsum("j,jab->ab", w2, zp)
        b = np.einsum("j,ja->a", w2, zy)
        try:
            new = scipy.linalg.solve(a, b)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise IdentificationError("IDIM-IV: the instruments do not determine the "
                                      "parameters (singular Z'Phi).") from exc
        change = float(np.max(np.abs(new - theta) / np.maximum(np.abs(theta), 1e-9)))
        changes.append(change)
        theta = new
        best_before = min((t[0] for t in tried), default=float("inf"))
        tried.append((rss(new), new, zp, zz))
        if change < TOL or tried[-1][0] > DIVERGED_RSS * best_before:
            break
    pick = min(range(len(tried)), key=lambda i: tried[i][0])
    _r, theta, zp, zz = tried[pick]
    # covariance of the IV estimate: s² A⁻¹ (Σ w⁴ Z'Z) A⁻ᵀ, s² from the WLS scale
    a = np.einsum("j,jab->ab", w2, zp)
    ainv = np.linalg.inv(a)
    cov = ainv @ np.einsum("j,jab->ab", w2, zz) @ ainv.T
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return Estimate(method="idim-iv", base=theta, base_std=std,
                    seconds=time.perf_counter() - t0,
                    extra={"iterations": len(changes), "max_rel_change": changes,
                           "chosen_iterate": pick + 1,
                           "rss_over_wls": [t[0] / rss_wls if rss_wls > 0 else 1.0
                                            for t in tried],
                           "instruments": "regressor of the closed loop simulated with the "
                                          "previous estimate (PD drive model); the "
                                          "iterate with the least weighted training RSS",
                           "sigma": np.asarray(sigma, dtype=float).tolist()})


def _instruments_at(instruments: Callable[[np.ndarray],
                                          tuple[np.ndarray, np.ndarray, np.ndarray]],
                    theta_map: np.ndarray, theta: np.ndarray, good: np.ndarray | None
                    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(θ, instruments)`` at ``θ``, or at ``θ`` halved back towards ``good`` (up to three
    times) while its loop cannot be simulated (the simulation's error when none can)."""
    step = 1.0
    while True:
        try:
            return theta, instruments(theta_map @ theta)
        except IdentificationError:
            if good is None or step < 1 / 8:
                raise
            step /= 2
            theta = good + step * (theta - good)
