"""Motion and joint torque of the simulated robot.

A :class:`Physics` turns the drives' position setpoints into the joints' motion and
the torque the motors must deliver. The simulated cell's robot is
:class:`drivers.sim.plant.Plant` (forward dynamics under the drives' cascades); the two
kinematic models here stay for the tests that use them. :class:`RobotPhysics`: a servo lag
(:class:`drivers.sim.servo.ServoFilter`), pinocchio's ``rnea`` with the TRUE link
inertials (which may differ from the URDF's), plus rotor inertia and friction computed
here::

    tau = rnea(q, dq, ddq) + Im * ddq + fc * sign(dq) + fv * dq

:class:`ServoPhysics` has the lag only and no load (``tau = 0``), for bus tests.
Shapes: ``(n,)`` per call, joint order of the cell; units rad, rad/s, rad/s², N·m.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from drivers.sim.servo import ServoFilter
from drivers.sim.truth import TrueParameters, build_model

__all__ = ["Physics", "PhysicsState", "RobotPhysics", "ServoPhysics"]


@dataclass(frozen=True)
class PhysicsState:
    """The robot after a step: ``q, dq, ddq, tau`` (true), ``tau_measured`` (noisy), each (n,);
    ``q_measured`` (n,) the position the encoders read, None: ``q`` itself."""

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tau: np.ndarray
    tau_measured: np.ndarray
    q_measured: np.ndarray | None = None


@runtime_checkable
class Physics(Protocol):
    """What :class:`drivers.sim.cell.SimCell` needs from a physics model."""

    n_joints: int

    def reset(self, q0: np.ndarray) -> PhysicsState:
        """Start at rest at ``q0`` (n,) rad."""
        ...

    def step(self, q_cmd: np.ndarray, dt: float) -> PhysicsState:
        """Advance ``dt`` s towards the setpoints ``q_cmd`` (n,) rad."""
        ...

    def true_parameters(self) -> dict[str, dict[str, float]] | None:
        """The true parameters per joint in the result-contract order, or None."""
        ...


class ServoPhysics:
    """Servo lag only, no load: every torque is zero."""

    def __init__(self, n_joints: int, *, servo_bandwidth_hz: float | np.ndarray = 40.0) -> None:
        self.n_joints = n_joints
        self._servo = ServoFilter(n_joints, servo_bandwidth_hz)

    def reset(self, q0: np.ndarray) -> PhysicsState:
        self._servo.reset(q0)
        z = np.zeros(self.n_joints)
        return PhysicsState(self._servo.q.copy(), z, z.copy(), z.copy(), z.copy())

    def step(self, q_cmd: np.ndarray, dt: float) -> PhysicsState:
        q, dq, ddq = self._servo.step(q_cmd, dt)
        z = np.zeros(self.n_joints)
        return PhysicsState(q, dq, ddq, z, z.copy())

    def true_parameters(self) -> dict[str, dict[str, float]] | None:
        return None


class RobotPhysics:
    """A robot from a URDF with true parameters, tracking its setpoints through a servo lag.

    :param urdf: robot description; joints not in ``joint_names`` are locked at 0.
    :param joint_names: the simulated joints, in the cell's order (1-dof each).
    :param true: true inertials, rotor inertia and friction (default: the URDF's
        inertials, no rotor inertia, no friction).
    :param servo_bandwidth_hz: tracking filter bandwidth, scalar or (n,).
    :param torque_noise_nm: standard deviation of Gaussian noise on ``tau_measured``
        (joint side), scalar or (n,).
    :param friction_smoothing: ``sign(dq)`` is replaced by ``tanh(dq / s)`` when ``s > 0``
        (0: the exact sign, as the identification model has it).
    """

    def __init__(
        self,
        urdf: Path | str,
        joint_names: list[str] | tuple[str, ...],
        true: TrueParameters | None = None,
        *,
        servo_bandwidth_hz: float | np.ndarray = 40.0,
        torque_noise_nm: float | np.ndarray = 0.0,
        friction_smoothing: float = 0.0,
        seed: int = 0,
    ) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model, self._order = build_model(urdf, joint_names)
        self.joint_names = tuple(joint_names)
        self.n_joints = len(self.joint_names)
        self.true = (
            true if true is not None else TrueParameters.from_model(self.model, self.joint_names)
        )
        if self.true.joint_names != self.joint_names:
            raise ValueError("true parameters are for other joints than the physics")
        self.true.apply(self.model)
        self._data = self.model.createData()
        self._servo = ServoFilter(self.n_joints, servo_bandwidth_hz)
        self._noise = np.broadcast_to(np.asarray(torque_noise_nm, float), (self.n_joints,)).copy()
        self._smooth = float(friction_smoothing)
        self._rng = np.random.default_rng(seed)
        self._q_pin = np.zeros(self.model.nq)

    @property
    def torque_noise_nm(self) -> np.ndarray:
        """(n,) standard deviation of the Gaussian noise on ``tau_measured`` (N·m)."""
        return self._noise.copy()

    def torque(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """True joint torque (n,) N·m at one state (cell order)."""
        o = self._order
        qp, vp, ap = np.zeros(self.model.nq), np.zeros(self.model.nv), np.zeros(self.model.nv)
        qp[o], vp[o], ap[o] = q, dq, ddq
        tau_rb = self._pin.rnea(self.model, self._data, qp, vp, ap)[o]
        t = self.true
        sgn = np.tanh(dq / self._smooth) if self._smooth > 0.0 else np.sign(dq)
        return np.asarray(tau_rb + t.im * ddq + t.fc * sgn + t.fv * dq)

    def reset(self, q0: np.ndarray) -> PhysicsState:
        self._servo.reset(q0)
        return self._state(self._servo.q.copy(), np.zeros(self.n_joints), np.zeros(self.n_joints))

    def step(self, q_cmd: np.ndarray, dt: float) -> PhysicsState:
        q, dq, ddq = self._servo.step(q_cmd, dt)
        return self._state(q, dq, ddq)

    def true_parameters(self) -> dict[str, dict[str, float]]:
        return self.true.as_dict()

    def _state(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> PhysicsState:
        tau = self.torque(q, dq, ddq)
        meas = (
            tau + self._noise * self._rng.standard_normal(self.n_joints)
            if np.any(self._noise)
            else tau.copy()
        )
        return PhysicsState(q, dq, ddq, tau, meas)
