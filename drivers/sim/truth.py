"""The simulated robot's TRUE dynamic parameters, and the pinocchio model they act on.

``true_params.toml`` (one ``[joints.NAME]`` table per joint) gives, per joint body
(the inertia pinocchio attaches to that joint, fixed child links merged)::

    Im = 0.3            # rotor inertia reflected to the joint side, kg·m²
    fc = 8.0            # Coulomb friction, N·m
    fv = 6.0            # viscous friction, N·m·s/rad
    mass_scale = 1.04   # optional: scales mass and the inertia about the centre of mass
    com_shift = [0.0, 0.0, 0.005]          # optional: m, added to the URDF's COM (joint frame)
    mass = 40.0                            # optional: absolute values replace the URDF's
    com = [0.04, 0.0, 0.09]
    inertia = [Ixx, Iyy, Izz, Ixy, Ixz, Iyz]   # about the COM, joint-frame axes, kg·m²
    current_noise_a = 0.05                 # optional: std of the servo's current reading, A

The current noise is a property of the measurement, not of the robot: it is read by
:func:`current_noise` and is not part of :class:`TrueParameters`.

Parameters are reported in the result-contract order per joint
``m, mx, my, mz, Ixx, Iyy, Izz, Ixy, Ixz, Iyz, Im, fc, fv`` with the inertia about the
joint frame origin; pinocchio's ``toDynamicParameters()`` order
``m, mx, my, mz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz`` is converted BY NAME here.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.sim.errors import TrueParametersError
from ident.errors import ModelError

__all__ = [
    "CONTRACT_NAMES",
    "PIN_NAMES",
    "TrueParameters",
    "build_model",
    "contract_from_pin",
]

CONTRACT_NAMES: tuple[str, ...] = (
    "m", "mx", "my", "mz", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz", "Im", "fc", "fv",
)  # fmt: skip
PIN_NAMES: tuple[str, ...] = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
_KEYS = {"Im", "fc", "fv", "mass_scale", "com_shift", "mass", "com", "inertia",
         "current_noise_a"}


def current_noise(path: Path | str, joint_names: Sequence[str]) -> np.ndarray:
    """``(n,)`` standard deviation (A, motor side) of each servo's current reading from
    ``true_params.toml`` (``current_noise_a``; 0 where absent)."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise TrueParametersError(f"true-parameter file {path} cannot be read: {exc}.") from exc
    tables = doc.get("joints", {})
    out = np.zeros(len(joint_names))
    for i, j in enumerate(joint_names):
        out[i] = _num(tables.get(j, {}), "current_noise_a", 0.0, path, j)
        if out[i] < 0.0:
            raise TrueParametersError(
                f"true-parameter file {path}: [joints.{j}] current_noise_a must not be negative."
            )
    return out


def contract_from_pin(dyn: np.ndarray) -> dict[str, float]:
    """Pinocchio dynamic parameters (10,) -> dict of the 10 inertial contract names."""
    by_name = dict(zip(PIN_NAMES, np.asarray(dyn, float).tolist(), strict=True))
    return {name: by_name[name] for name in CONTRACT_NAMES[:10]}


def build_model(urdf: Path | str, joint_names: Sequence[str]) -> tuple[Any, np.ndarray]:
    """Pinocchio model of ``urdf`` with only ``joint_names`` free (others locked at 0).

    Returns ``(model, order)`` with ``order[k]`` the velocity index of ``joint_names[k]``.
    Raises :class:`ModelError` for an unreadable URDF, an unknown or multi-dof joint.
    """
    import pinocchio as pin

    try:
        full = pin.buildModelFromUrdf(str(urdf))
    except Exception as exc:
        raise ModelError(f"URDF {urdf} cannot be loaded: {exc}.") from exc
    names = list(full.names)
    missing = [j for j in joint_names if j not in names]
    if missing:
        raise ModelError(f"URDF {urdf} has no joint {missing[0]!r}.")
    lock = [i for i in range(1, full.njoints) if names[i] not in joint_names]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    order = []
    for j in joint_names:
        jid = model.getJointId(j)
        if model.joints[jid].nv != 1 or model.joints[jid].nq != 1:
            raise ModelError(f"URDF {urdf}: joint {j!r} is not a 1-dof revolute/prismatic joint.")
        order.append(model.joints[jid].idx_v)
    return model, np.array(order, dtype=int)


@dataclass(frozen=True)
class TrueParameters:
    """True parameters of ``joint_names``: ``dynamic`` (n, 10) in pinocchio order about
    each joint frame origin, ``im, fc, fv`` (n,)."""

    joint_names: tuple[str, ...]
    dynamic: np.ndarray
    im: np.ndarray
    fc: np.ndarray
    fv: np.ndarray

    @classmethod
    def from_model(
        cls,
        model: Any,
        joint_names: Sequence[str],
        im: Sequence[float] | None = None,
        fc: Sequence[float] | None = None,
        fv: Sequence[float] | None = None,
    ) -> TrueParameters:
        """The model's own inertials plus the given rotor inertia / friction (default 0)."""
        n = len(joint_names)
        dyn = np.array(
            [model.inertias[model.getJointId(j)].toDynamicParameters() for j in joint_names]
        )
        z = np.zeros(n)
        return cls(
            tuple(joint_names),
            dyn,
            z.copy() if im is None else np.asarray(im, float),
            z.copy() if fc is None else np.asarray(fc, float),
            z.copy() if fv is None else np.asarray(fv, float),
        )

    @classmethod
    def from_toml(cls, path: Path | str, model: Any, joint_names: Sequence[str]) -> TrueParameters:
        """Read ``path`` (module docstring) on top of ``model``'s inertials."""
        import pinocchio as pin

        path = Path(path)
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise TrueParametersError(f"true-parameter file {path} cannot be read: {exc}.") from exc
        tables = doc.get("joints")
        if not isinstance(tables, dict):
            raise TrueParametersError(f"true-parameter file {path} has no [joints.NAME] tables.")
        unknown = sorted(set(tables) - set(joint_names))
        if unknown:
            raise TrueParametersError(
                f"true-parameter file {path}: no joint {unknown[0]!r} in the robot."
            )
        dyn, im, fc, fv = [], [], [], []
        for j in joint_names:
            t = tables.get(j, {})
            bad = sorted(set(t) - _KEYS)
            if bad:
                raise TrueParametersError(
                    f"true-parameter file {path}: [joints.{j}] has unknown key {bad[0]!r}."
                )
            base = model.inertias[model.getJointId(j)]
            mass = _num(t, "mass", base.mass, path, j)
            com = _vec(t, "com", np.array(base.lever), 3, path, j) + _vec(
                t, "com_shift", np.zeros(3), 3, path, j
            )
            if "inertia" in t:
                ixx, iyy, izz, ixy, ixz, iyz = _vec(t, "inertia", np.zeros(6), 6, path, j)
                ic = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            else:
                ic = np.array(base.inertia)
            scale = _num(t, "mass_scale", 1.0, path, j)
            if mass * scale <= 0.0:
                raise TrueParametersError(
                    f"true-parameter file {path}: [joints.{j}] mass must be positive."
                )
            dyn.append(pin.Inertia(mass * scale, com, ic * scale).toDynamicParameters())
            im.append(_num(t, "Im", 0.0, path, j))
            fc.append(_num(t, "fc", 0.0, path, j))
            fv.append(_num(t, "fv", 0.0, path, j))
        return cls(tuple(joint_names), np.array(dyn), np.array(im), np.array(fc), np.array(fv))

    @classmethod
    def from_urdf(cls, model: Any, joint_names: Sequence[str]) -> TrueParameters:
        """The URDF's own inertials (``model``'s), no rotor inertia, no friction: the robot a
        cell without ``true_params.toml`` simulates."""
        dyn = [np.asarray(model.inertias[model.getJointId(j)].toDynamicParameters(), float)
               for j in joint_names]
        zero = np.zeros(len(joint_names))
        return cls(tuple(joint_names), np.array(dyn), zero, zero.copy(), zero.copy())

    def apply(self, model: Any) -> None:
        """Write the true inertials into ``model.inertias`` (a model this object owns)."""
        import pinocchio as pin

        for j, dyn in zip(self.joint_names, self.dynamic, strict=True):
            model.inertias[model.getJointId(j)] = pin.Inertia.FromDynamicParameters(dyn)

    def as_dict(self) -> dict[str, dict[str, float]]:
        """``{joint: {name: value}}`` with the 13 names in the result-contract order."""
        out: dict[str, dict[str, float]] = {}
        for k, j in enumerate(self.joint_names):
            row = contract_from_pin(self.dynamic[k])
            row.update(Im=float(self.im[k]), fc=float(self.fc[k]), fv=float(self.fv[k]))
            out[j] = row
        return out

    def vector(self) -> np.ndarray:
        """(13n,) in the result-contract order, joint by joint."""
        d = self.as_dict()
        return np.array([d[j][name] for j in self.joint_names for name in CONTRACT_NAMES])

    def write_json(self, path: Path | str) -> None:
        """Write :meth:`as_dict` (with the parameter order) as JSON."""
        doc = {"parameter_order": list(CONTRACT_NAMES), "joints": self.as_dict()}
        Path(path).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def _num(t: dict, key: str, default: float, path: Path, joint: str) -> float:
    v = t.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise TrueParametersError(
            f"true-parameter file {path}: [joints.{joint}] {key} must be a number."
        )
    return float(v)


def _vec(t: dict, key: str, default: np.ndarray, n: int, path: Path, joint: str) -> np.ndarray:
    if key not in t:
        return default
    v = t[key]
    if (
        not isinstance(v, list)
        or len(v) != n
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    ):
        raise TrueParametersError(
            f"true-parameter file {path}: [joints.{joint}] {key} must be a list of {n} numbers."
        )
    return np.array(v, dtype=float)
