"""Dynamic parameter identification (``ident``).

Kept import-light on purpose: ``ident.errors`` is the root of the project's
exception tree and is imported by ``drivers`` and ``daq`` too, so importing
this package must not pull in pinocchio, pandas or matplotlib. The public API is
re-exported lazily (module ``__getattr__``, PEP 562): ``ident.identify`` imports the
numerics on first use only, and so does a submodule named as an attribute
(``ident.model.load(...)`` after a bare ``import ident``).

    import ident
    robot = ident.load_robot("robot.urdf")
    res = ident.identify(robot, t, q, tau, methods=("wls", "pc-wls"))
    model = res.model("pc-wls")            # or ident.load_model("result.json")
    tau_ff = model.tau(q, dq, ddq)         # (N, n) N·m
"""

from __future__ import annotations

from importlib import import_module
from importlib.util import find_spec
from typing import Any

#: The one version of the dynid distribution (pyproject.toml reads it from here).
__version__ = "0.1.0"

#: public name -> module that defines it
_LAZY = {
    "identify": "ident.api",
    "Identification": "ident.api",
    "DynamicModel": "ident.dynmodel",
    "load_model": "ident.dynmodel",
    "FrictionModel": "ident.friction",
    "RobotModel": "ident.model",
    "load_robot": "ident.model",
    "PreprocessSettings": "ident.config",
    "GASettings": "ident.estimators",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        if not name.startswith("_") and find_spec(f"{__name__}.{name}") is not None:
            return import_module(f"{__name__}.{name}")  # a submodule, bound here on import
        raise AttributeError(f"module 'ident' has no attribute {name!r}")
    attr = "load" if name == "load_model" else name
    value = getattr(import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
