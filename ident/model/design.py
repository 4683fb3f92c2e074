"""The identification's design matrix: base regressor columns plus the friction model's extras.

For a :class:`ident.model.friction.FrictionModel` with ``k`` linear extras per joint
(:attr:`~ident.model.friction.FrictionModel.extra_linear`), the *extended* parameter
vectors are

* full: ``(13n + n·k,)``: the contract's 13 per joint (``fc`` holds ``fc_pos`` for an
  asymmetric model), then the extras, joint-major;
* base: ``(r + n·k,)``: the ``r`` base parameters of :class:`ident.model.base.BaseParameters`,
  then the same extras (every friction extra lies on its own joint's row only and is
  identifiable by itself).

:meth:`Design.blocks` yields the extended base regressor ``(N, n, r + n·k)`` of
preprocessed blocks; ``Phi @ x`` is the joint torque. :func:`predict_full` evaluates
a full extended vector on states (the feed-forward model of :mod:`ident.model.dynamic`).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ident.errors import ConfigError, ResultError
from ident.model.friction import FrictionModel
from ident.model.params import I_FC, N_PARAMS, PARAM_NAMES

__all__ = ["Design", "extended_parameters", "parameter_record", "predict_full"]

#: Samples per regressor block.
CHUNK = 2000


@dataclass(frozen=True)
class Design:
    """Base regressor of ``robot`` under ``friction``, with Stribeck velocities ``vs`` (n,)."""

    robot: Any
    base: Any
    friction: FrictionModel
    vs: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.robot.n)

    @property
    def k(self) -> int:
        return len(self.friction.extra_linear)

    @property
    def width(self) -> int:
        """Columns of the extended base regressor (``r + n·k``)."""
        return int(self.base.rank) + self.n * self.k

    @property
    def names(self) -> list[str]:
        """Names of the extended base parameters."""
        names = list(self.base.names)
        if self.friction.asymmetric:
            names = [_rename_fc(nm) for nm in names]
        return names + [f"{j}.{e}" for j in self.robot.joint_names
                        for e in self.friction.extra_linear]

    def columns(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                coulomb: np.ndarray | None, chunk: int = CHUNK, *,
                coulomb_abs: np.ndarray | None = None, stribeck: np.ndarray | None = None,
                ) -> Iterator[tuple[slice, np.ndarray, np.ndarray]]:
        """Yield ``(rows, Y, E)``: the full ``(N, n, 13n)`` regressor with this model's
        Coulomb column and the extras ``(N, n, n·k)`` (each joint's on its own row).

        ``coulomb`` / ``coulomb_abs``: ``s(dq)`` and ``|s(dq)|`` as the preprocessing
        built them (``None``: from ``dq``, unfiltered)."""
        from ident.model.regressor import regressor_chunks

        n = self.n
        rows_j = np.arange(n)
        cols_fc = N_PARAMS * rows_j + I_FC
        for rows, y in regressor_chunks(self.robot, q, dq, ddq, chunk=chunk):
            sg = None if coulomb is None else coulomb[rows]
            ab = None if coulomb_abs is None else coulomb_abs[rows]
            st = None if stribeck is None else stribeck[rows]
            fc_col, extra = self.friction.coulomb_columns(dq[rows], self.vs, sign=sg,
                                                          abs_sign=ab, stribeck=st)
            y[:, rows_j, cols_fc] = fc_col
            e = np.zeros((y.shape[0], n, n * self.k))
            for j in range(n):
                e[:, j, j * self.k:(j + 1) * self.k] = extra[:, j, :]
            yield rows, y, e

    def blocks(self, prep: Any, chunk: int = CHUNK) -> Iterator[tuple[slice, np.ndarray]]:
        """Yield ``(rows, Phi)``: extended base regressor blocks ``(len(rows), n, width)``."""
        for rows, y, e in self.columns(prep.q, prep.dq, prep.ddq, prep.coulomb, chunk,
                                       coulomb_abs=getattr(prep, "coulomb_abs", None),
                                       stribeck=self._stribeck_of(prep)):
            yield rows, np.concatenate([self.base.reduce(y), e], axis=2)

    def _stribeck_of(self, prep: Any) -> np.ndarray | None:
        """The preprocessing's filtered Stribeck column, if built for this model's ``vs``."""
        col = getattr(prep, "stribeck", None)
        if col is None or not self.friction.stribeck or self.vs is None:
            return None
        built = getattr(prep.settings, "stribeck_vs", None)
        if built is None or not np.allclose(np.asarray(built), self.vs, rtol=1e-12, atol=0):
            return None
        return np.asarray(col)

    def to_full(self, x: np.ndarray) -> np.ndarray:
        """Extended base ``(width,)`` -> extended full ``(13n + n·k,)`` reproducing it."""
        x = np.asarray(x, dtype=float)
        r = int(self.base.rank)
        return np.concatenate([self.base.to_full(x[:r]), x[r:]])

    def from_full(self, p: np.ndarray) -> np.ndarray:
        """Extended full -> extended base."""
        p = np.asarray(p, dtype=float)
        m = N_PARAMS * self.n
        return np.concatenate([self.base.from_full(p[:m]), p[m:]])


def _rename_fc(name: str) -> str:
    return " ".join(t[:-3] + ".fc_pos" if t.endswith(".fc") else t for t in name.split(" "))


def parameter_record(joint_names: Sequence[str], friction: FrictionModel, p_ext: np.ndarray,
                     vs: np.ndarray | None) -> list[dict[str, Any]]:
    """``[{joint, name, value}]`` of an extended full vector, in contract names: the 13
    (``fc`` 0 and ``fc_pos`` listed for an asymmetric model), then the extras and ``vs``."""
    n, k = len(joint_names), len(friction.extra_linear)
    p = np.asarray(p_ext, dtype=float)
    p13 = p[: N_PARAMS * n].reshape(n, N_PARAMS)
    ex = p[N_PARAMS * n:].reshape(n, k)
    out: list[dict[str, Any]] = []
    for a, j in enumerate(joint_names):
        vals = dict(zip(PARAM_NAMES, p13[a], strict=True))
        vals.update(zip(friction.extra_linear, ex[a], strict=True))
        if friction.asymmetric:
            vals["fc_pos"], vals["fc"] = vals["fc"], 0.0
        if friction.stribeck:
            v = friction.stribeck_velocity(vs, n)
            vals["vs"] = float(v[a])
        for nm in (*PARAM_NAMES, *friction.extra):
            out.append({"joint": j, "name": nm, "value": float(vals[nm])})
    return out


def extended_parameters(result: Mapping[str, Any], method: str, path: Path | str = "result.json"
                        ) -> tuple[FrictionModel, np.ndarray, np.ndarray | None]:
    """``(friction, p_ext, vs)`` of one method of a result, matched by joint and name.

    A method without a ``model`` object is the default model plus ``fo`` when listed
    (the contract's optional offset).
    """
    methods = result.get("methods", {})
    if method not in methods:
        raise ResultError(
            f"{path}: method {method!r} is not in the result (it has {', '.join(methods)})."
        )
    rec = methods[method]
    joints = list(result["robot"]["joints"])
    names_seen = {e.get("name") for e in rec["parameters"]}
    model = rec.get("model")
    if model is not None and not isinstance(model, Mapping):
        raise ResultError(f"{path}: method {method!r} uses the model {model!r}, which this "
                          "version cannot predict.")
    try:
        friction = FrictionModel.from_record(model)
    except ConfigError as exc:
        raise ResultError(f"{path}: method {method!r} uses the model {model!r}, which this "
                          f"version cannot predict ({exc}).") from exc
    optional_fo = model is None and "fo" in names_seen  # the contract's optional offset
    if optional_fo:
        friction = FrictionModel(offset=True)
    n = len(joints)
    wanted = list(PARAM_NAMES) + list(friction.extra)
    table = np.full((n, len(wanted)), np.nan)
    for idx, e in enumerate(rec["parameters"]):
        j, nm = e.get("joint"), e.get("name")
        if j not in joints or nm not in wanted:
            raise ResultError(f"{path}: methods.{method}.parameters[{idx}] names an unknown "
                              f"joint or parameter ({j!r}, {nm!r}).")
        a, b = joints.index(j), wanted.index(nm)
        if not np.isnan(table[a, b]):
            raise ResultError(f"{path}: methods.{method}.parameters lists {j} {nm} twice.")
        table[a, b] = float(e["value"])
    if optional_fo:
        fo = table[:, wanted.index("fo")]
        fo[np.isnan(fo)] = 0.0
    if np.isnan(table).any():
        a, b = np.argwhere(np.isnan(table))[0]
        raise ResultError(f"{path}: methods.{method}.parameters lacks {joints[a]} {wanted[b]}.")
    col = {nm: table[:, i] for i, nm in enumerate(wanted)}
    p13 = table[:, : N_PARAMS].copy()
    if friction.asymmetric:
        p13[:, I_FC] = col["fc_pos"]
    ex = np.stack([col[nm] for nm in friction.extra_linear], axis=1) if friction.extra_linear \
        else np.zeros((n, 0))
    vs = col["vs"].copy() if friction.stribeck else None
    return friction, np.concatenate([p13.reshape(-1), ex.reshape(-1)]), vs


def predict_full(robot: Any, friction: FrictionModel, p_ext: np.ndarray, vs: np.ndarray | None,
                 q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, *,
                 coulomb: np.ndarray | None = None, coulomb_abs: np.ndarray | None = None,
                 stribeck: np.ndarray | None = None, chunk: int = CHUNK) -> np.ndarray:
    """Joint torque ``(N, n)`` N·m of an extended full vector on ``(N, n)`` states.

    ``coulomb``, ``coulomb_abs``: the preprocessing's ``s(dq)`` and ``|s(dq)|`` columns
    (``prep.coulomb``, ``prep.coulomb_abs``) and its Stribeck column (``prep.stribeck``);
    ``None`` takes the model's terms of the states given (unfiltered, e.g. feed-forward).
    """
    design = Design(robot, _NoBase(N_PARAMS * robot.n), friction,
                    None if vs is None else np.asarray(vs, dtype=float))
    p = np.asarray(p_ext, dtype=float)
    m = N_PARAMS * robot.n
    q, dq, ddq = (np.asarray(a, dtype=float) for a in (q, dq, ddq))
    out = np.empty(q.shape)
    for rows, y, e in design.columns(q, dq, ddq, coulomb, chunk, coulomb_abs=coulomb_abs,
                                     stribeck=stribeck):
        out[rows] = y @ p[:m] + e @ p[m:]
    return out


@dataclass(frozen=True)
class _NoBase:
    n_full: int
