"""Write identified inertials into the robot's URDF (``ident export result.json --urdf out``).

Only a physically consistent full parameter vector can be a URDF: for each identified
joint the child link gets ``mass = m``, centre of mass ``c = (mx, my, mz)/m`` (the
inertial origin, in the link = joint frame, ``rpy 0``) and the inertia about the
centre of mass ``I_c = I_o - m (|c|² 1 - c cᵀ)``; values are written with 17
significant digits so pinocchio's model of the new file reproduces the identified
rigid-body torques to rounding. Links that pinocchio merged into an identified link
(children over fixed or locked joints) lose their own ``<inertial>``, since the
identified one already holds them. Joints get ``<dynamics damping="fv" friction="fc"/>``
(informative: URDF has no rotor inertia, offset or Stribeck term; evaluate those from
``result.json`` with :class:`ident.model.dynamic.DynamicModel`).

The parameters written are the method's ``parameters`` when its full vector is itself
consistent (pc-wls), else its ``physical_parameters`` (a consistent full vector with
the same base, found by the consistency check); a method that has neither is refused
with :class:`ident.errors.ResultError` (exit status 2).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ident.errors import ModelError, ResultError
from ident.kit.atomic import write_atomic
from ident.model.params import I_FC, I_FV, N_PARAMS

__all__ = ["export_urdf", "inertial_of"]


def inertial_of(p10: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Contract-order ``(10,)`` about the frame origin -> ``(m, c (3,), I_c (3, 3))``."""
    m = float(p10[0])
    h = np.asarray(p10[1:4], dtype=float)
    ixx, iyy, izz, ixy, ixz, iyz = (float(x) for x in p10[4:10])
    i_o = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    c = h / m
    i_c = i_o - m * (float(c @ c) * np.eye(3) - np.outer(c, c))
    return m, c, i_c


def _physical_vector(result: Mapping[str, Any], method: str, path: Path) -> np.ndarray:
    from ident.model.consistency import check_full
    from ident.model.design import extended_parameters

    rec = result["methods"][method]
    if rec.get("physically_consistent") is False:
        what = "; ".join(f"{e.get('joint')}: {e.get('what')}" for e in rec.get("inconsistent", []))
        raise ResultError(f"{path}: method {method!r} is not physically consistent ({what}); "
                          "export refused (try --methods pc-wls).")
    friction, p_ext, _ = extended_parameters(result, method, path)
    joints = result["robot"]["joints"]
    if check_full(joints, friction, p_ext):
        phys = rec.get("physical_parameters")
        if not phys:
            raise ResultError(f"{path}: method {method!r} has no physically consistent full "
                              "parameter vector; export refused (try --methods pc-wls).")
        alt = {"robot": result["robot"], "methods": {method: {**rec, "parameters": phys}}}
        friction, p_ext, _ = extended_parameters(alt, method, path)
        bad = check_full(joints, friction, p_ext)
        if bad:
            raise ResultError(f"{path}: method {method!r}'s physical parameters are not "
                              f"consistent ({bad[0]['joint']}: {bad[0]['what']}); export refused.")
    if not all(p_ext[N_PARAMS * j] > 0 for j in range(len(joints))):
        raise ResultError(f"{path}: method {method!r} gives a link zero mass; export refused.")
    return p_ext


def _fmt(x: float) -> str:
    return repr(float(x))


def export_urdf(result_path: str | os.PathLike[str], out: str | os.PathLike[str], *,
                method: str | None = None, urdf: str | os.PathLike[str] | None = None) -> Path:
    """Write ``out``: the robot's URDF with ``method``'s identified inertials (see module doc).

    ``method``: default the first of :data:`ident.model.dynamic.PREFERRED` present;
    ``urdf``: the source URDF (default the one the result names).
    """
    from ident.model.dynamic import PREFERRED
    from ident.result import read_result

    rpath = Path(result_path)
    result = read_result(rpath)
    methods = result["methods"]
    if method is None:
        method = next((m for m in PREFERRED if m in methods), next(iter(methods)))
    if method not in methods:
        raise ResultError(f"{rpath}: method {method!r} is not in the result (it has "
                          f"{', '.join(methods)}).")
    src = Path(urdf if urdf is not None else result["robot"].get("urdf", ""))
    out_p = Path(out)
    if out_p.resolve() in {src.resolve(), rpath.resolve()}:
        raise ResultError(f"{out_p}: the output would overwrite an input file.")
    if out_p.suffix.lower() != ".urdf":
        raise ResultError(f"{out_p}: the output must end in .urdf.")
    p_ext = _physical_vector(result, method, rpath)
    try:
        tree = ET.parse(src)
    except (OSError, ET.ParseError) as exc:
        raise ModelError(f"{src}: cannot read the URDF ({exc}).") from exc
    root = tree.getroot()
    joints = list(result["robot"]["joints"])
    by_name = {j.get("name"): j for j in root.findall("joint")}
    missing = [j for j in joints if j not in by_name]
    if missing:
        raise ModelError(f"{src}: has no joint {missing[0]!r} of the result.")
    parent_of: dict[str, Any] = {}
    for el in root.findall("joint"):
        child = el.find("child")
        if child is not None:
            parent_of[str(child.get("link"))] = el
    links = {str(lk.get("name")): lk for lk in root.findall("link")}
    identified_child: dict[str, int] = {}
    for k, j in enumerate(joints):
        child = by_name[j].find("child")
        if child is None:
            raise ModelError(f"{src}: joint {j!r} has no child link.")
        identified_child[str(child.get("link"))] = k
    for name, link in links.items():
        body = _body_of(name, parent_of, identified_child)
        if body is None:
            continue  # on the fixed base side: not identified
        old = link.find("inertial")
        if old is not None:
            link.remove(old)
        if name != body:
            continue  # merged into its identified ancestor by pinocchio
        k = identified_child[name]
        m, c, ic = inertial_of(p_ext[N_PARAMS * k: N_PARAMS * k + 10])
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "origin", xyz=" ".join(_fmt(x) for x in c), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=_fmt(m))
        ET.SubElement(inertial, "inertia", ixx=_fmt(ic[0, 0]), iyy=_fmt(ic[1, 1]),
                      izz=_fmt(ic[2, 2]), ixy=_fmt(ic[0, 1]), ixz=_fmt(ic[0, 2]),
                      iyz=_fmt(ic[1, 2]))
    for k, j in enumerate(joints):
        el = by_name[j]
        dyn = el.find("dynamics")
        if dyn is None:
            dyn = ET.SubElement(el, "dynamics")
        dyn.set("damping", _fmt(p_ext[N_PARAMS * k + I_FV]))
        dyn.set("friction", _fmt(p_ext[N_PARAMS * k + I_FC]))
    root.insert(0, ET.Comment(f" inertials identified by dynid ({method}, {rpath.name}) "))
    out_p.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(out_p, lambda tmp: tree.write(tmp, encoding="utf-8",
                                                      xml_declaration=True))


def _body_of(link: str, parent_of: Mapping[str, Any], identified: Mapping[str, int]
             ) -> str | None:
    """The identified link that ``link`` belongs to (itself or the nearest identified
    ancestor over non-identified joints), or None on the base side."""
    cur: str | None = link
    seen = set()
    while cur is not None and cur not in seen:
        seen.add(cur)
        if cur in identified:
            return cur
        joint = parent_of.get(cur)
        if joint is None:
            return None
        par = joint.find("parent")
        cur = par.get("link") if par is not None else None
    return None
