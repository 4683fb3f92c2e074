"""The simulated drives' CiA 402 CSP control cascades, vectorised over the joints.

Per joint, joint side (a drive's motor-side loops scaled by the gear ratio), each
substep ``h`` of the plant (:mod:`drivers.sim.plant`):

1. interpolated setpoint: ``r`` ramps linearly from the previous target to the new
   one over the SYNC period (CSP, CiA 402 interpolation, first-order hold);
2. position loop: ``v_ref = Kp (r - q_fb) + v_off`` (``Kp`` = Kv, 1/s; ``v_off`` the
   velocity offset 0x60B1, added where a drive adds it: to the velocity command);
3. velocity loop PI on the filtered feedback (first-order filter ``vel_filter_hz``):
   ``tau_cmd = Kvp (e + (1/Ti) ∫e) + tau_off`` with ``Kvp = 2 pi vel_bw_hz * J`` (``J`` the
   tuned load inertia) and ``tau_off`` the torque offset 0x60B2, added to the torque
   command; conditional integration while the current limit clips (anti-windup);
4. current loop: ``i`` follows ``i_cmd = tau_cmd / (N eta kt)``, clipped to the current
   limit (and 0x6072), as a first-order lag of bandwidth ``current_bw_hz``, integrated
   exactly over ``h``.

The delivered joint torque is ``tau_m = N eta kt i``. While a drive clips its
current command, it reports its actual current without the reading's noise (a drive
at its limit reports the limit it regulates to).
Without power the current is 0 and the integrator is cleared. At constant speed ``v``
the position error settles at ``v (1/Kp - h)`` (a Kv loop, sampled: the feedback is a
substep older than the setpoint; no velocity feed-forward unless the master sends 0x60B1).
Shapes: (n,); units rad, rad/s, N·m, A, s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.sim.effects import Effects
from drivers.spec import JointSpec

__all__ = ["Cascade", "DriveInputs"]

#: current limit, in rated currents, when a joint names none (a servo drive's peak)
PEAK_CURRENT_RATIO = 3.0


@dataclass(frozen=True)
class DriveInputs:
    """What the drives add on one SYNC, each (n,): velocity offset ``v_off`` (rad/s) and
    torque offset ``tau_off`` (N·m), joint side; ``powered`` (bool); the joint torque
    limit ``tau_limit`` (N·m, ``inf``: none)."""

    v_off: np.ndarray
    tau_off: np.ndarray
    powered: np.ndarray
    tau_limit: np.ndarray

    @classmethod
    def idle(cls, n: int, powered: bool = True) -> DriveInputs:
        """No offsets, every drive ``powered``, no torque limit."""
        z = np.zeros(n)
        return cls(z, z.copy(), np.full(n, powered), np.full(n, np.inf))


class Cascade:
    """State and gains of ``n`` CSP cascades (see module docstring)."""

    def __init__(self, joints: Sequence[JointSpec], effects: Effects,
                 rng: np.random.Generator) -> None:
        n = len(joints)
        self.n = n
        self.effects = effects
        self._rng = rng
        sv = [j.servo for j in joints]
        self.k_tau = np.array([j.gear_ratio * j.efficiency * j.kt_nm_per_a for j in joints])
        self.rated_current = np.array([j.rated_current_a or 0.0 for j in joints])
        self.i_limit = np.array([
            s.current_limit_a if s.current_limit_a is not None
            else (PEAK_CURRENT_RATIO * j.rated_current_a if j.rated_current_a else np.inf)
            for s, j in zip(sv, joints, strict=True)])
        self.kp = np.array([s.kp_per_s for s in sv])
        self.w_vel = np.array([2.0 * math.pi * s.vel_bw_hz for s in sv])
        self.ti = np.array([s.vel_ti_ms / 1000.0 for s in sv])
        self.w_filter = np.array([2.0 * math.pi * s.vel_filter_hz for s in sv])
        self.w_current = np.array([2.0 * math.pi * s.current_bw_hz for s in sv])
        self._inertia_cfg = np.array([np.nan if s.inertia_kgm2 is None else s.inertia_kgm2
                                      for s in sv])
        self.inertia = np.ones(n)
        self.kvp = self.inertia * self.w_vel
        self._h = -1.0
        self._a_f = self._a_c = self._h_ti = np.zeros(n)
        self._dr = np.zeros(n)
        self._g = np.zeros(n)
        self._i_off = np.zeros(n)
        self.period_s = 0.0
        self._steps = 1
        self._r0 = np.zeros(n)
        self._v_off = np.zeros(n)
        self._off: np.ndarray | None = None  #: drives without power this period
        self._i_lim = self.i_limit.copy()
        self.integ = np.zeros(n)
        self.v_f = np.zeros(n)
        self.i_cmd = np.zeros(n)
        self.i_act = np.zeros(n)
        #: (n,) bool: the current command was clipped at the limit in the last substep
        self.saturated = np.zeros(n, bool)
        self.tau_m = np.zeros(n)
        self.r = np.zeros(n)
        self._q_fb_prev = np.zeros(n)

    def describe(self) -> dict[str, list[float]]:
        """The gains in use per joint (JSON-ready)."""
        return {
            "kp_per_s": self.kp.tolist(),
            "vel_kp_nms_per_rad": self.kvp.tolist(),
            "vel_ti_s": self.ti.tolist(),
            "inertia_kgm2": self.inertia.tolist(),
            "vel_filter_hz": (self.w_filter / (2 * math.pi)).tolist(),
            "current_bw_hz": (self.w_current / (2 * math.pi)).tolist(),
            "current_limit_a": [float(x) if math.isfinite(x) else None for x in self.i_limit],
        }

    def reset(self, q: np.ndarray, inertia_estimate: np.ndarray) -> None:
        """Idle at ``q`` with the velocity loops tuned for ``inertia_estimate`` (n,) kg·m²
        where the config gives no ``inertia_kgm2``."""
        self.inertia = np.where(np.isnan(self._inertia_cfg), inertia_estimate, self._inertia_cfg)
        self.kvp = self.inertia * self.w_vel
        self._r0 = q.copy()
        self.r = q.copy()
        self._q_fb_prev = q.copy()
        for a in (self.integ, self.v_f, self.i_cmd, self.i_act, self.tau_m):
            a[:] = 0.0

    def latch(self, q_cmd: np.ndarray) -> None:
        """The period ended at ``q_cmd``: the next one's interpolation starts there."""
        self._r0 = np.array(q_cmd, dtype=float)

    def begin_period(self, q_cmd: np.ndarray, h: float, steps: int, inputs: DriveInputs) -> None:
        """A SYNC period of ``steps`` substeps of ``h`` s towards ``q_cmd`` under ``inputs``."""
        if h != self._h:
            self._h = h
            self._a_f = 1.0 - np.exp(-self.w_filter * h)
            self._a_c = 1.0 - np.exp(-self.w_current * h)
            self._h_ti = h / self.ti
        self._steps = steps
        self.period_s = h * steps
        self.r = self._r0
        self._dr = (np.asarray(q_cmd, float) - self._r0) / steps
        self._g = self.kvp / self.k_tau
        self._v_off = inputs.v_off
        self._i_off = inputs.tau_off / self.k_tau
        self._off = None if inputs.powered.all() else ~inputs.powered
        self._i_lim = np.minimum(self.i_limit, inputs.tau_limit / self.k_tau)

    def substep(self, q_fb: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """One substep with position feedback ``q_fb`` and true velocity ``dq``; returns
        the delivered joint torque (n,) N·m over it."""
        self.r = r = self.r + self._dr
        if self.effects.encoder:
            v_raw = (q_fb - self._q_fb_prev) / self._h
            self._q_fb_prev = q_fb
        else:
            v_raw = dq
        self.v_f = v_f = self.v_f + (v_raw - self.v_f) * self._a_f
        e = self.kp * (r - q_fb) + self._v_off - v_f
        integ = self.integ + e * self._h_ti
        i_cmd = self._g * (e + integ) + self._i_off
        lim = self._i_lim
        self.saturated = sat = np.abs(i_cmd) > lim
        if sat.any():
            i_cmd = np.clip(i_cmd, -lim, lim)
            integ = np.where(sat, self.integ, integ)
        off = self._off
        if off is not None:
            i_cmd = np.where(off, 0.0, i_cmd)
            integ = np.where(off, 0.0, integ)
        self.integ = integ
        self.i_cmd = i_cmd
        i_act = self.i_act + (i_cmd - self.i_act) * self._a_c
        if off is not None:
            i_act = np.where(off, 0.0, i_act)
        self.i_act = i_act
        self.tau_m = tau = self.k_tau * i_act
        return tau
