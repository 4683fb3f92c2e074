"""An identified robot model for feed-forward use: ``tau(q, dq, ddq)`` on stacked arrays.

:class:`DynamicModel` holds one method's extended full parameter vector (the 13 per
joint in the contract order, then the friction extras of its
:class:`ident.model.friction.FrictionModel`) and evaluates

    tau = rnea(q, dq, ddq) + Im·ddq + friction(dq)

through :func:`ident.model.design.predict_full`, *unfiltered*: the Coulomb sign is the
model's own ``s(dq)`` of the velocities given (no parallel filtering, which only
matters when comparing with low-pass filtered measurements). The same model is what
``ident predict`` evaluates. Load one with :func:`load` (``ident.model.load``,
``ident.load_model``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ident.errors import ResultError
from ident.model.friction import FrictionModel

__all__ = ["PREFERRED", "DynamicModel", "load"]

#: Method chosen by :func:`load` when none is named: the first present.
PREFERRED = ("pc-wls", "wls-ga", "wls", "ols")


@dataclass(frozen=True)
class DynamicModel:
    """One method's identified dynamics (immutable; a work space is made per call).

    Attributes:
        robot: the :class:`ident.model.robot.RobotModel` (URDF reduced to the joints).
        friction: the friction model the method was identified with.
        parameters: ``(13n + n·k,)`` extended full vector (contract order, then extras).
        vs: ``(n,)`` Stribeck velocities (rad/s), or ``None``.
        method: the method key.
        physically_consistent: as the result says (``None`` when it does not say).
    """

    robot: Any
    friction: FrictionModel
    parameters: np.ndarray
    vs: np.ndarray | None
    method: str
    physically_consistent: bool | None = None

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.robot.joint_names)

    def tau(self, q: Any, dq: Any, ddq: Any) -> np.ndarray:
        """Joint torque (N·m) ``(N, n)`` of stacked ``(N, n)`` states (rad, rad/s, rad/s²);
        a single ``(n,)`` state gives ``(n,)``."""
        from ident.model.design import predict_full

        q, dq, ddq = (np.asarray(a, dtype=float) for a in (q, dq, ddq))
        single = q.ndim == 1
        if single:
            q, dq, ddq = q[None, :], dq[None, :], ddq[None, :]
        out = predict_full(self.robot, self.friction, self.parameters, self.vs, q, dq, ddq)
        return out[0] if single else out

    @classmethod
    def from_result(cls, result: Mapping[str, Any], method: str | None = None, *,
                    robot: Any = None, path: Path | str = "result.json") -> DynamicModel:
        """The model of ``method`` (default: the first of :data:`PREFERRED` present)."""
        from ident.model.design import extended_parameters

        methods = result.get("methods", {})
        if method is None:
            method = next((m for m in PREFERRED if m in methods), None)
            if method is None:
                raise ResultError(f"{path}: no method to load (it has {', '.join(methods)}).")
        friction, p_ext, vs = extended_parameters(result, method, path)
        if robot is None:
            from ident.model.robot import load_robot

            robot = load_robot(result["robot"].get("urdf"), joints=result["robot"]["joints"])
        if tuple(robot.joint_names) != tuple(result["robot"]["joints"]):
            raise ResultError(f"{path}: the robot's joints {list(robot.joint_names)} are not "
                              f"the result's {result['robot']['joints']}.")
        consistent = methods[method].get("physically_consistent")
        return cls(robot=robot, friction=friction, parameters=p_ext, vs=vs, method=method,
                   physically_consistent=consistent if isinstance(consistent, bool) else None)


def load(path: str | os.PathLike[str], method: str | None = None, *,
         urdf: str | os.PathLike[str] | None = None) -> DynamicModel:
    """Read ``result.json`` and return a method's :class:`DynamicModel`.

    ``urdf``: the robot description (default: the one the result names).
    """
    from ident.result import read_result

    result = read_result(path)
    robot = None
    if urdf is not None:
        from ident.model.robot import load_robot

        robot = load_robot(Path(urdf), joints=result["robot"]["joints"])
    return DynamicModel.from_result(result, method, robot=robot, path=Path(path))
