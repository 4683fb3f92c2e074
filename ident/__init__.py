"""Dynamic parameter identification (``ident``).

Kept import-light on purpose: ``ident.errors`` is the root of the project's
exception tree and is imported by ``drivers`` and ``daq`` too, so importing
this package must not pull in pinocchio, pandas or matplotlib. The public API is
re-exported lazily (module ``__getattr__``): ``ident.identify`` imports the
numerics on first use only.

    import ident
    robot = ident.load_robot("robot.urdf")
    res = ident.identify(robot, t, q, tau, methods=("wls", "pc-wls"))
    model = res.model("pc-wls")            # or ident.load_model("result.json")
    tau_ff = model.tau(q, dq, ddq)         # (N, n) N·m
"""

from __future__ import annotations

from ident.kit.lazy import lazy_exports

#: The one version of the dynid distribution (pyproject.toml reads it from here).
__version__ = "0.1.0"

#: public name -> module that defines it ("module:attr" where the name differs)
_LAZY = {
    "identify": "ident.api",
    "Identification": "ident.api",
    "DynamicModel": "ident.model.dynamic",
    "load_model": "ident.model.dynamic:load",
    "FrictionModel": "ident.model.friction",
    "RobotModel": "ident.model.robot",
    "load_robot": "ident.model.robot",
    "PreprocessSettings": "ident.config",
    "GASettings": "ident.estimators",
    "model": "ident.model",
    "session": "ident.session",
}

__all__ = ["__version__", *_LAZY]

__getattr__, __dir__ = lazy_exports(__name__, _LAZY)
