"""The simulated robot as a physical plant: forward dynamics under each drive's CSP cascade.

:class:`Plant` integrates the TRUE robot (pinocchio ``aba`` with the true inertials,
the rotor inertias as the model's armature, friction computed here) with Heun's method
(explicit trapezoidal, second order; the motor torque held over each substep) at a
fixed internal rate (``rate_hz``, default 2 kHz: a SYNC period
``dt`` is cut into ``ceil(dt * rate_hz)`` equal substeps), under the joint torque each
motor delivers through its reducer, ``tau_m = gear_ratio * efficiency * kt * i``, where
``i`` is the actual current of that drive's cascade (:mod:`drivers.sim.cascade`).

Friction per joint (joint side): Coulomb ``fc·sign(dq)`` treated implicitly (a joint
whose velocity would cross zero within a substep and whose applied torque the static
level can hold sticks), viscous ``fv·dq``, and the switchable effects of
:mod:`drivers.sim.effects` (Stribeck, direction-dependent Coulomb, load-dependent
friction, reducer ripple, viscous drift). A joint whose drive is not powered is held by
its brake (``brake=True``) or swings freely (``brake=False``: energy tests).

What the drives report: the current reading ``i + offset + noise`` (white, or coloured,
through the ADC when those effects are on) as the joint torque ``tau_measured`` the
drive converts back to thousandths of its rated current, and the position (through the
encoder's noise with ``encoder``). :attr:`PhysicsState.tau` is the delivered torque.
Shapes: ``(n,)`` per call, the cell's joint order; units rad, rad/s, rad/s², N·m, A.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from drivers.sim.cascade import Cascade, DriveInputs
from drivers.sim.effects import Effects, cad_truth
from drivers.sim.errors import SimError
from drivers.sim.physics import PhysicsState
from drivers.sim.truth import TrueParameters, build_model
from drivers.spec import JointSpec

__all__ = ["DriveInputs", "Plant"]


class Plant:
    """The true robot under simulated CiA 402 CSP drives (see module docstring).

    :param urdf: robot description; joints not in ``joints`` are locked at 0.
    :param joints: the drives, in the cell's order (gear ratio, kt, rated values, gains).
    :param true: true inertials, rotor inertia and friction (default: the URDF's, none).
    :param effects: effects on top of the ideal model (:mod:`drivers.sim.effects`).
    :param current_noise_a: (n,) or scalar standard deviation of the current reading, A.
    :param rate_hz: internal integration rate (>= 2 kHz).
    :param brake: an unpowered joint is held by its brake (else it swings freely).
    :param preset: the preset's name, for :meth:`describe`.
    """

    MIN_RATE_HZ: float = 2000.0

    def __init__(
        self,
        urdf: Path | str,
        joints: Sequence[JointSpec],
        true: TrueParameters | None = None,
        *,
        effects: Effects | None = None,
        current_noise_a: float | np.ndarray = 0.0,
        rate_hz: float = 2000.0,
        brake: bool = True,
        seed: int = 0,
        preset: str = "custom",
    ) -> None:
        import pinocchio as pin

        if not rate_hz >= self.MIN_RATE_HZ or not math.isfinite(rate_hz):
            raise SimError(f"the plant integrates at {self.MIN_RATE_HZ:g} Hz or more, "
                           f"not {rate_hz:g} Hz")
        self._pin = pin
        self.joints = tuple(joints)
        self.joint_names = tuple(j.name for j in self.joints)
        self.n_joints = n = len(self.joints)
        self.model, self._order = build_model(urdf, self.joint_names)
        if self.model.nv != n:
            raise SimError(f"the plant's model has {self.model.nv} joints, the drives {n}")
        self.effects = effects if effects is not None else Effects()
        self.preset = preset
        base = true if true is not None else TrueParameters.from_model(self.model,
                                                                      self.joint_names)
        if base.joint_names != self.joint_names:
            raise SimError("true parameters are for other joints than the plant")
        self.true = cad_truth(base, self.effects)
        self.true.apply(self.model)
        o = self._order
        self._perm = np.argsort(o)  # pinocchio velocity index -> cell index
        arm = np.zeros(self.model.nv)
        arm[o] = self.true.im
        self.model.armature = arm
        self._data = self.model.createData()
        self.rate_hz = float(rate_hz)
        self.brake = bool(brake)
        self._rng = np.random.default_rng(seed)
        self.cascade = Cascade(self.joints, self.effects, self._rng)
        self._noise_a = np.broadcast_to(np.asarray(current_noise_a, float), (n,)).copy()
        e = self.effects
        self._fc = self.true.fc.copy()
        self._fv = self.true.fv.copy()
        self._fc_pos = self._fc * (1.0 + e.coulomb_asymmetry_frac) if e.coulomb_asymmetry \
            else self._fc
        self._fc_neg = self._fc * (1.0 - e.coulomb_asymmetry_frac) if e.coulomb_asymmetry \
            else self._fc
        rated_joint = np.array([(j.rated_torque_nm or 0.0) * j.gear_ratio * j.efficiency
                                for j in self.joints])
        self._ripple = [(k, a * rated_joint, ph) for k, a, ph in
                        zip(e.ripple_cycles, e.ripple_frac, e.ripple_phase, strict=True)]
        self._counts_per_rad = np.array([j.gear_ratio * j.counts_per_rev / (2.0 * math.pi)
                                         for j in self.joints])
        self._t = 0.0
        self._fv_now = self._fv
        self._ripple_now = np.zeros(n)
        self._enc_noise = np.zeros((1, n))
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self._minv = np.eye(n)
        self._minv_diag = np.ones(n)
        self._lower = np.tril_indices(self.model.nv, -1)
        self._identity = bool(np.array_equal(self._order, np.arange(n)))
        e = self.effects
        self._coulomb = bool(np.any(self._fc > 0.0)) or e.load_friction
        self._noise_state = np.zeros(n)

    # ------------------------------------------------------------------ Physics protocol
    @property
    def torque_noise_nm(self) -> np.ndarray:
        """(n,) standard deviation of the torque reading's noise, joint side (N·m)."""
        return self._noise_a * self.cascade.k_tau

    def true_parameters(self) -> dict[str, dict[str, float]]:
        return self.true.as_dict()

    def describe(self) -> dict[str, object]:
        """The preset, its effects with their sizes, the integration rate, the gains."""
        return {
            "preset": self.preset,
            "effects_on": list(self.effects.on()),
            "effects": self.effects.as_dict(),
            "plant_rate_hz": self.rate_hz,
            "integrator": "Heun (explicit trapezoidal), Coulomb implicit",
            "servo": self.cascade.describe(),
        }

    def reset(self, q0: np.ndarray) -> PhysicsState:
        """At rest at ``q0`` (n,) rad, the cascades idle and tuned to the inertia there."""
        n = self.n_joints
        self.q = np.array(q0, dtype=float).reshape(n)
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self._t = 0.0
        self._refresh_minv()
        diag_m = 1.0 / self._minv_diag  # what a drive's inertia estimate would find
        self.cascade.reset(self.q, np.maximum(diag_m, 1e-9))
        self._noise_state = np.zeros(n)
        self._period_friction()
        return self._state(np.zeros(n))

    def step(self, q_cmd: np.ndarray, dt: float) -> PhysicsState:
        """Advance ``dt`` s with every drive powered, no offsets (bus tests)."""
        return self.step_driven(q_cmd, dt, DriveInputs.idle(self.n_joints))

    def step_driven(self, q_cmd: np.ndarray, dt: float, inputs: DriveInputs) -> PhysicsState:
        """Advance ``dt`` s while each cascade's setpoint ramps to ``q_cmd`` (n,) rad."""
        q_cmd = np.asarray(q_cmd, dtype=float)
        cas = self.cascade
        if dt <= 0.0:
            cas.latch(q_cmd)
            return self._state(cas.tau_m)
        steps = max(1, math.ceil(dt * self.rate_hz - 1e-9))
        h = dt / steps
        cas.begin_period(q_cmd, h, steps, inputs)
        powered = inputs.powered
        held = ~powered if self.brake and not powered.all() else None
        self._refresh_minv()
        self._period_friction()
        if self.effects.encoder:
            self._enc_noise = self.effects.encoder_noise_counts * self._rng.standard_normal(
                (steps, self.n_joints))
        for s in range(1, steps + 1):
            q_fb = self._encoder(self.q, s)
            tau_m = cas.substep(q_fb, self.dq)
            self._advance(tau_m, h, held)
            self._t += h
        cas.latch(q_cmd)
        return self._state(cas.tau_m)

    # ------------------------------------------------------------------ dynamics
    def _refresh_minv(self) -> None:
        pin, o = self._pin, self._order
        qp = np.zeros(self.model.nq)
        qp[o] = self.q
        mi = np.array(pin.computeMinverse(self.model, self._data, qp))
        mi[self._lower] = mi.T[self._lower]  # pinocchio fills the upper triangle only
        self._minv = mi if self._identity else mi[np.ix_(o, o)]
        self._minv_diag = np.diag(self._minv).copy()

    def _period_friction(self) -> None:
        """Once per SYNC period: the viscous coefficient (its drift) and the ripple at the
        period's start position (both change slowly against a period)."""
        e = self.effects
        fv = self._fv
        if e.viscous_drift:
            fv = fv * (1.0 - e.viscous_drift_frac
                       * (1.0 - math.exp(-self._t / e.viscous_drift_tau_s)))
        self._fv_now = fv
        ripple = np.zeros(self.n_joints)
        if e.ripple:
            for k, amp, ph in self._ripple:
                ripple = ripple + amp * np.sin(k * self.q + ph)
        self._ripple_now = ripple

    def friction(self, dq: np.ndarray, tau_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(smooth, level)`` (n,) N·m: the friction that is a function of the state
        (viscous with its drift, ripple) and the Coulomb level by the direction of
        ``dq`` (Stribeck, asymmetry, load share included; >= 0), at the plant's time."""
        e = self.effects
        smooth = self._fv_now * dq
        if e.ripple:
            smooth = smooth + self._ripple_now
        level = np.where(dq >= 0.0, self._fc_pos, self._fc_neg) if e.coulomb_asymmetry \
            else self._fc
        if e.stribeck:
            level = level + (e.stribeck_ratio - 1.0) * level * np.exp(
                -(dq / e.stribeck_velocity) ** 2)
        if e.load_friction:
            level = level + e.load_friction_frac * np.abs(tau_m)
        return smooth, level

    def _aba(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        pin = self._pin
        if self._identity:
            return np.asarray(pin.aba(self.model, self._data, q, dq, tau))
        o = self._order
        qp, vp, tp = np.zeros(self.model.nq), np.zeros(self.model.nv), np.zeros(self.model.nv)
        qp[o], vp[o], tp[o] = q, dq, tau
        return np.asarray(pin.aba(self.model, self._data, qp, vp, tp))[o]

    def _advance(self, tau_m: np.ndarray, h: float, held: np.ndarray | None) -> None:
        """One substep of Heun's method (explicit trapezoidal, 2nd order) for the rigid
        body under ``tau_m`` held over it, then Coulomb friction implicitly."""
        q, dq = self.q, self.dq
        smooth, level = self.friction(dq, tau_m)
        tau = tau_m - smooth
        a1 = self._aba(q, dq, tau)
        q1, dq1 = q + h * dq, dq + h * a1
        a0 = 0.5 * (a1 + self._aba(q1, dq1, tau_m - self.friction(dq1, tau_m)[0]))
        if self._coulomb:
            # Coulomb, implicitly: the torque that would stop each joint within this
            # substep; a joint the static level can hold sticks
            v_pred = dq + h * a0
            f_stop = v_pred / (h * self._minv_diag)
            f = np.where(np.abs(f_stop) <= level, f_stop, level * np.sign(v_pred))
            a = a0 - self._minv @ f
        else:
            a = a0
        if held is not None:
            a = self._held(a, tau, held)
        self.ddq = a
        self.dq = dq_new = dq + h * a
        self.q = q + 0.5 * h * (dq + dq_new)
        if held is not None:
            self.dq = np.where(held, 0.0, self.dq)
            self.q = np.where(held, q, self.q)

    def _held(self, a: np.ndarray, tau: np.ndarray, held: np.ndarray) -> np.ndarray:
        """Accelerations with the ``held`` joints braked still (their rows dropped)."""
        free = ~held
        if not np.any(free):
            return np.zeros_like(a)
        pin, o = self._pin, self._order
        qp, vp = np.zeros(self.model.nq), np.zeros(self.model.nv)
        qp[o], vp[o] = self.q, np.where(held, 0.0, self.dq)
        m = pin.crba(self.model, self._data, qp)
        m = (np.triu(m) + np.triu(m, 1).T)[np.ix_(o, o)]
        b = np.asarray(pin.nle(self.model, self._data, qp, vp))[o]
        _, level = self.friction(self.dq, tau)
        rhs = tau - b - level * np.sign(self.dq)
        out = np.zeros_like(a)
        out[free] = np.linalg.solve(m[np.ix_(free, free)], rhs[free])
        return out

    # ------------------------------------------------------------------ measurement chain
    def _encoder(self, q: np.ndarray, s: int) -> np.ndarray:
        """The position the drive's loop sees in substep ``s``: quantised and noisy with
        ``encoder`` (the period's noise drawn at once by :meth:`step_driven`)."""
        if not self.effects.encoder:
            return q
        cr = self._counts_per_rad
        return np.round(q * cr + self._enc_noise[s - 1]) / cr

    def _reading(self, i_act: np.ndarray) -> np.ndarray:
        """The current the drive reports (A): actual + offset + noise, through the ADC."""
        e, cas = self.effects, self.cascade
        noise = self._noise_a * self._rng.standard_normal(self.n_joints) if np.any(
            self._noise_a) else np.zeros(self.n_joints)
        if e.coloured_noise and cas.period_s > 0.0:
            phi = math.exp(-2.0 * math.pi * e.noise_corner_hz * cas.period_s)
            self._noise_state = phi * self._noise_state + math.sqrt(1.0 - phi * phi) * noise
            noise = self._noise_state
        i = i_act + noise
        if e.current_offset:
            i = i + e.current_offset_frac * cas.rated_current
        if e.adc:
            lsb = 2.0 * e.adc_full_scale * cas.rated_current / 2.0**e.adc_bits
            i = np.where(lsb > 0.0, np.round(i / np.where(lsb > 0.0, lsb, 1.0)) * lsb, i)
        return i

    def _state(self, tau_m: np.ndarray) -> PhysicsState:
        cas = self.cascade
        reading = self._reading(cas.i_act)
        if cas.saturated.any():  # a drive at its limit reports its (clipped) current as is
            reading = np.where(cas.saturated, cas.i_act, reading)
        meas = reading * cas.k_tau
        q_meas = None
        if self.effects.encoder:
            noise = self.effects.encoder_noise_counts * self._rng.standard_normal(self.n_joints)
            q_meas = self.q + noise / self._counts_per_rad
        return PhysicsState(self.q.copy(), self.dq.copy(), self.ddq.copy(), tau_m.copy(), meas,
                            q_measured=q_meas)
