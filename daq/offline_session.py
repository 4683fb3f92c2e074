"""Offline sessions: a trajectory's joint torque from the simulator's truth, without the bus.

:class:`OfflinePlant` holds a pinocchio model of the robot (only the session's joints
free) and evaluates, over stacked ``(N, n)`` states, the same physics the simulated
drives use (``drivers.sim.physics``): pinocchio's ``rnea`` with the TRUE link
inertials (:class:`drivers.sim.truth.TrueParameters`) plus rotor inertia and friction::

    tau = rnea(q, dq, ddq) + Im * ddq + fc * sign(dq) + fv * dq

plus white Gaussian noise on the measured torque (the servo's current-reading noise seen
through the torque model). :func:`session_frame` samples a trajectory at the nominal
rate and returns the columns of a ``dynid.session/1`` file.

What this leaves out, on purpose (it is for fleets of sessions, generated faster than
real time): no CAN bus, no CiA 402 drive or its position cascade (the joints follow the
trajectory exactly, no servo lag, no following error), no timing effects (every sample
on the nominal grid, none lost, no jitter, no stale rows), no current quantisation or
torque clipping, no approach or rest phase. Sessions recorded through ``daq record
--sim`` have all of these.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from drivers.sim.truth import TrueParameters, build_model

__all__ = ["OfflinePlant", "session_frame"]


class OfflinePlant:
    """The robot of ``urdf`` (joints ``joint_names`` free, 1-dof each) for torque evaluation.

    The pinocchio model is this object's own work space: :meth:`torque` writes the given
    true inertials into it before each evaluation.
    """

    def __init__(self, urdf: Path | str, joint_names: tuple[str, ...] | list[str]) -> None:
        import pinocchio as pin

        self._pin = pin
        self.joint_names = tuple(joint_names)
        self.n = len(self.joint_names)
        self.model, self._order = build_model(urdf, self.joint_names)
        self._data = self.model.createData()

    def nominal(self) -> TrueParameters:
        """The URDF's own inertials, no rotor inertia, no friction."""
        return TrueParameters.from_model(self.model, self.joint_names)

    def torque(self, true: TrueParameters, q: np.ndarray, dq: np.ndarray,
               ddq: np.ndarray) -> np.ndarray:
        """True joint torque ``(N, n)`` N·m at the states ``q, dq, ddq`` ``(N, n)``."""
        true.apply(self.model)
        pin, model, data, o = self._pin, self.model, self._data, self._order
        qp, vp, ap = np.zeros(model.nq), np.zeros(model.nv), np.zeros(model.nv)
        rb = np.empty_like(q)
        for k in range(q.shape[0]):
            qp[o], vp[o], ap[o] = q[k], dq[k], ddq[k]
            rb[k] = pin.rnea(model, data, qp, vp, ap)[o]
        return rb + true.im * ddq + true.fc * np.sign(dq) + true.fv * dq


def session_frame(plant: OfflinePlant, true: TrueParameters, traj: Any, *, rate_hz: float,
                  noise_nm: np.ndarray, rng: np.random.Generator) -> pd.DataFrame:
    """The columns of a session along ``traj`` (a :class:`daq.traj.base.Trajectory`).

    One row per period ``1/rate_hz`` over the trajectory's duration: ``t`` (s, 0 first),
    ``q{i}``, ``dq{i}`` (exact), ``tau{i}`` (true torque plus ``noise_nm`` ``(n,)`` N·m
    standard deviation of white noise), ``cycle``, ``valid`` and ``phase``
    (``trajectory``).
    """
    n_rows = int(np.floor(traj.duration * rate_hz)) + 1
    t = np.arange(n_rows) / rate_hz
    q, dq, ddq = traj.sample(t)
    tau = plant.torque(true, q, dq, ddq)
    tau = tau + rng.standard_normal(tau.shape) * np.asarray(noise_nm, dtype=float)
    cols: dict[str, Any] = {"t": t}
    for i in range(plant.n):
        cols[f"q{i + 1}"] = q[:, i]
    for i in range(plant.n):
        cols[f"dq{i + 1}"] = dq[:, i]
    for i in range(plant.n):
        cols[f"tau{i + 1}"] = tau[:, i]
    cols["cycle"] = np.arange(n_rows, dtype=np.int64)
    cols["valid"] = np.ones(n_rows, dtype=bool)
    cols["phase"] = np.full(n_rows, "trajectory")
    return pd.DataFrame(cols)
