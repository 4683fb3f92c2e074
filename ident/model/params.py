"""The 13 dynamic parameters per joint and their conversion to and from pinocchio.

Contract order (``dynid.result/1``, the paper's Equation 4), per joint ``j``::

    m, mx, my, mz, Ixx, Iyy, Izz, Ixy, Ixz, Iyz, Im, fc, fv

``mx, my, mz`` are first moments m·c and ``Ixx .. Iyz`` the inertia about the
origin of joint ``j``'s frame (the frame pinocchio expresses ``model.inertias[j]``
in). Pinocchio's ``Inertia.toDynamicParameters()`` uses the order
``m, mx, my, mz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz``; the conversion below is built
from the names, never from positions.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ident.errors import ModelError


class RobotLike(Protocol):
    """What the functions here need of an :class:`ident.model.robot.RobotModel` (a protocol,
    so this low-level module does not import the model module, which imports it)."""

    @property
    def n(self) -> int: ...
    @property
    def urdf_path(self) -> Path: ...
    @property
    def model(self) -> Any: ...

PARAM_NAMES: tuple[str, ...] = (
    "m", "mx", "my", "mz", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz", "Im", "fc", "fv",
)  # fmt: skip
N_PARAMS = 13
#: Order of pinocchio's ``Inertia.toDynamicParameters()``.
PIN_NAMES: tuple[str, ...] = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
#: Number of inertial parameters (the first 10 of the contract order).
N_INERTIAL = 10

#: ``contract[k] = pin[PIN_OF_CONTRACT[k]]`` for the 10 inertial parameters.
PIN_OF_CONTRACT: np.ndarray = np.array([PIN_NAMES.index(nm) for nm in PARAM_NAMES[:N_INERTIAL]])
#: ``pin[k] = contract[CONTRACT_OF_PIN[k]]``.
CONTRACT_OF_PIN: np.ndarray = np.array([PARAM_NAMES.index(nm) for nm in PIN_NAMES])

#: Index of the rotor inertia, Coulomb and viscous friction inside one joint's 13.
I_IM, I_FC, I_FV = PARAM_NAMES.index("Im"), PARAM_NAMES.index("fc"), PARAM_NAMES.index("fv")


def pin_to_contract(dyn: np.ndarray) -> np.ndarray:
    """``(..., 10)`` pinocchio dynamic parameters -> ``(..., 10)`` contract order."""
    dyn = np.asarray(dyn, dtype=float)
    if dyn.shape[-1:] != (N_INERTIAL,):
        raise ValueError(f"expected a last axis of 10 parameters, got shape {dyn.shape}")
    return dyn[..., PIN_OF_CONTRACT]


def contract_to_pin(p10: np.ndarray) -> np.ndarray:
    """``(..., 10)`` contract order (first 10 names) -> ``(..., 10)`` pinocchio order."""
    p10 = np.asarray(p10, dtype=float)
    if p10.shape[-1:] != (N_INERTIAL,):
        raise ValueError(f"expected a last axis of 10 parameters, got shape {p10.shape}")
    return p10[..., CONTRACT_OF_PIN]


def full_names(joint_names: Iterable[str]) -> list[str]:
    """``"joint1.m", "joint1.mx", ...``: the 13·n parameter names in full-vector order."""
    return [f"{j}.{p}" for j in joint_names for p in PARAM_NAMES]


def _per_joint(
    robot: RobotLike, value: np.ndarray | Iterable[float] | None, what: str
) -> np.ndarray:
    if value is None:
        return np.zeros(robot.n)
    arr = np.asarray(value, dtype=float)
    if arr.shape != (robot.n,):
        raise ModelError(
            f"{robot.urdf_path}: {what} needs {robot.n} values (one per joint), got shape "
            f"{arr.shape}."
        )
    return arr


def model_parameters(
    robot: RobotLike,
    im: np.ndarray | Iterable[float] | None = None,
    fc: np.ndarray | Iterable[float] | None = None,
    fv: np.ndarray | Iterable[float] | None = None,
) -> np.ndarray:
    """The full ``(13n,)`` parameter vector of the URDF, in contract order.

    Inertial parameters come from the (reduced) model's link inertias, about each
    joint frame; ``im`` (kg·m²), ``fc`` (N·m) and ``fv`` (N·m·s/rad), each ``(n,)``,
    default to zero.
    """
    im_, fc_, fv_ = (_per_joint(robot, v, w) for v, w in ((im, "Im"), (fc, "fc"), (fv, "fv")))
    out = np.zeros((robot.n, N_PARAMS))
    for j in range(robot.n):
        out[j, :N_INERTIAL] = pin_to_contract(robot.model.inertias[j + 1].toDynamicParameters())
    out[:, I_IM], out[:, I_FC], out[:, I_FV] = im_, fc_, fv_
    return out.reshape(-1)


def split_parameters(robot: RobotLike, parameters: np.ndarray) -> np.ndarray:
    """``(13n,)`` -> ``(n, 13)`` view, checking the length against the robot."""
    p = np.asarray(parameters, dtype=float)
    if p.shape != (N_PARAMS * robot.n,):
        raise ModelError(
            f"{robot.urdf_path}: expected {N_PARAMS * robot.n} parameters for {robot.n} joints, "
            f"got shape {p.shape}."
        )
    return p.reshape(robot.n, N_PARAMS)
