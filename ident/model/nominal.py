"""A robot's nominal model as a contract-valid result: the URDF's own inertials.

:func:`nominal_result` writes what a robot's description already claims (the URDF's link
inertials, plus rotor inertia and friction where given, else zero) in the shape of a
``dynid.result/1`` file, method ``nominal``. It is what a controller without
identification would use for feed-forward, so it is the baseline the identified models
are compared with (``bench/seam.py``); anything that reads a result (``ident.load_model``,
``daq record --feedforward``) takes it as it takes an identified one.

No session stands behind it: ``session`` names none (``samples`` 0), ``train_rms`` and
``base_std`` are zero, ``validation`` is empty; ``base`` is the base projection of the
full vector (:class:`ident.model.base.BaseParameters`), so ``Y·parameters == Y_base·base``
holds as for any method.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from ident import __version__

__all__ = ["NOMINAL_METHOD", "nominal_result"]

NOMINAL_METHOD = "nominal"


def nominal_result(robot: Any, im: Iterable[float] | None = None,
                   fc: Iterable[float] | None = None,
                   fv: Iterable[float] | None = None) -> dict[str, Any]:
    """The result of ``robot`` (a :class:`ident.model.robot.RobotModel`) with its URDF's
    parameters and ``im`` (kg·m²), ``fc`` (N·m), ``fv`` (N·m·s/rad), each ``(n,)`` or None
    (zero), as method :data:`NOMINAL_METHOD`."""
    from ident.model.base import compute_base
    from ident.model.consistency import check_full
    from ident.model.friction import FrictionModel
    from ident.model.params import model_parameters
    from ident.result import parameter_list

    p = model_parameters(robot, im=im, fc=fc, fv=fv)
    base = compute_base(robot)
    beta = base.from_full(p)
    n = robot.n
    problems = check_full(robot.joint_names, FrictionModel(), p)
    method = {
        "parameters": parameter_list(robot.joint_names, p),
        "base": [float(v) for v in beta],
        "base_std": [0.0] * base.rank,
        "train_rms": [0.0] * n,
        "seconds": 0.0,
        "physically_consistent": not problems,
    }
    if problems:
        method["inconsistent"] = problems
    return {
        "format": "dynid.result/1",
        "tool_version": __version__,
        "robot": {"name": robot.name, "urdf": str(robot.urdf_path),
                  "urdf_sha256": robot.urdf_sha256, "joints": list(robot.joint_names)},
        "session": {"path": "", "sha256": "", "samples": 0, "duration_s": 0.0},
        "preprocessing": {"filter": "none", "order": 0, "cutoff_hz": 0.0, "zero_phase": False,
                          "derivative": "none", "trim_s": 0.0, "decimate": 1},
        "base": {"rank": base.rank, "names": list(base.names), "condition_number": 0.0},
        "methods": {NOMINAL_METHOD: method},
        "validation": [],
        "note": "nominal model: the URDF's inertials, no identification (ident.model.nominal)",
    }
