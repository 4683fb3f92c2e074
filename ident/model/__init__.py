"""The robot's dynamic model: from the URDF to the identified model a controller uses.

- :mod:`~ident.model.robot`: :class:`RobotModel`, :func:`load_robot` (a URDF reduced to
  the identified joints);
- :mod:`~ident.model.params`: the 13 parameters per joint and pinocchio's order;
- :mod:`~ident.model.regressor`: ``tau = Y(q, dq, ddq) · P``;
- :mod:`~ident.model.base`: the base (identifiable) parameters;
- :mod:`~ident.model.friction`: friction models beyond ``fc·sign(dq) + fv·dq``;
- :mod:`~ident.model.design`: base regressor plus friction columns;
- :mod:`~ident.model.consistency`: physical consistency (pseudo-inertia);
- :mod:`~ident.model.dynamic`: :class:`DynamicModel`, ``tau(q, dq, ddq)`` of a result;
- :mod:`~ident.model.export`: identified inertials written into a URDF.

The public names are handed on lazily: ``ident.model.load("result.json")``.
"""

from __future__ import annotations

from ident.kit.lazy import lazy_exports

__all__ = ["DynamicModel", "RobotModel", "load", "load_robot"]

__getattr__, __dir__ = lazy_exports(__name__, {
    "RobotModel": "ident.model.robot",
    "load_robot": "ident.model.robot",
    "DynamicModel": "ident.model.dynamic",
    "load": "ident.model.dynamic",
})
