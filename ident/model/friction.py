"""Joint friction models beyond the paper's ``fc·sign(dq) + fv·dq``, as extra regressor columns.

A :class:`FrictionModel` says how joint ``j``'s friction torque is built from its
velocity ``dq_j`` (rad/s), all terms linear in their parameters except the Stribeck
velocity ``vs``:

* the Coulomb *sign* ``s(dq)``: ``"sign"`` (``sign(dq)``, ``sign(0) = 0``; the
  paper's model), ``"threshold"`` (``sign(dq)``, exactly 0 at standstill: a joint whose
  filtered velocity only dithers around zero, ``|dq| < v0``, while its recorded position
  has held for :data:`HOLD_WINDOW_S`, carries no Coulomb torque) or ``"tanh"``
  (``tanh(dq / v0)``, a smooth sign);
* Coulomb ``fc·s(dq)``, or, direction dependent (``asymmetric``),
  ``fc_pos·max(s, 0) + fc_neg·min(s, 0)`` (both levels positive for a passive joint;
  the contract's ``fc`` is then 0);
* viscous ``fv·dq`` (always);
* an ``offset`` ``fo`` (N·m, constant);
* a ``stribeck`` term ``fs·s(dq)·exp(-(dq/vs)²)``: the static friction above the
  Coulomb level that vanishes at speeds well above ``vs`` (rad/s). ``fs`` is
  linear; ``vs`` is either given or found by the GA stage
  (:mod:`ident.estimators.stribeck`).

Standstill (threshold sign) is treated explicitly in training and prediction alike:
every Coulomb-family column is 0 there. Slow is not standstill: a joint creeping below
``v0`` (the ends of a quintic approach: ``dq ~ t²``) still moves, and its Coulomb torque
is the full ``fc`` (friction acts on the true velocity, whatever its size; the
simulator's ``fc·sign(dq)`` does so too). So standstill needs the position itself to
hold, and is told on the recorded (unfiltered) position, trailing: from
:data:`HOLD_WINDOW_S` after the last change until the next one. The feed-forward model
(:mod:`ident.model.dynamic`, no position history) takes ``|dq| < v0`` alone. (So ``offset`` together
with ``asymmetric`` is identifiable only from data with standstill: while a joint moves,
``fc_pos·max(s,0) + fc_neg·min(s,0)`` with ``|s| = 1`` spans the offset's constant.)

With the ``sign`` kind, ``s`` is the preprocessing's ``prep.coulomb`` (``sign(dq)``
filtered in parallel with the torque when ``filter_coulomb``); the threshold and tanh
kinds build ``s`` from the filtered ``dq`` itself, which the result's ``model`` object
records (``coulomb_regressor``).

Column layout of the extended regressor (see :mod:`ident.model.design`): the 13·n
contract columns, then per joint the linear extras of :attr:`FrictionModel.extra_linear`
(joint-major). ``vs`` is not a column; it is reported beside them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ident.errors import ConfigError

__all__ = ["SIGN_KINDS", "FrictionModel", "coulomb_sign", "parse_friction", "position_held"]

#: Coulomb sign functions.
SIGN_KINDS = ("sign", "threshold", "tanh")
#: Default velocity scale of the threshold and tanh signs (rad/s): above the dither of a
#: filtered velocity at standstill (well below 1e-4 rad/s on the simulated cell, more
#: with a dithering encoder). With the threshold sign, rows slower than this are at
#: standstill only where the position has also held (see :func:`position_held`).
DEFAULT_V0 = 0.001


#: A joint counts as standing still (threshold sign) only once its recorded position has
#: held, unchanged, for this long (s): slower than ``v0`` is not standstill while the
#: position still moves (the creeping end of a quintic approach spends ~0.6 s below
#: 1e-3 rad/s on the main job and carries its full Coulomb torque all the while; at its
#: slowest the encoder count there changes only every ~0.1 s, so 0.1 s called some of it
#: standstill; 0.2 s and 0.3 s did not, and 0.3 s also matched ``sign`` on the arc set).
HOLD_WINDOW_S = 0.3
#: Position changes up to this (rad) over :data:`HOLD_WINDOW_S` count as holding (spline
#: round-off of a constant position; far below any encoder's count).
HOLD_TOL_RAD = 1e-9


def position_held(t: np.ndarray, q: np.ndarray, window_s: float = HOLD_WINDOW_S,
                  tol: float = HOLD_TOL_RAD, *, held_before: bool = False) -> np.ndarray:
    """``(N,)`` bool: the position ``q (N,)`` (rad, at sorted times ``t (N,)`` s) has stayed
    within ``tol`` over the trailing ``window_s`` up to each sample (and the window is
    covered by samples). Trailing, so a joint is at standstill from ``window_s`` after its
    last move until its first new one, as a controller could tell on line.

    ``held_before``: the samples start at the beginning of a recording (or segment), where
    a joint whose position has not changed yet has been at rest: held from the first sample.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    n = t.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    # runs of (within tol) equal consecutive positions: held since the run's first sample
    moved = np.concatenate([[True], np.abs(np.diff(q)) > tol])
    start = np.maximum.accumulate(np.where(moved, np.arange(n), 0))
    # a run's drift may add up beyond tol: bound it by the run's own range
    held = t - t[start] >= window_s
    if held_before:
        held |= start == 0
    if tol > 0 and np.any(held):
        q0 = q[start]
        held &= np.abs(q - q0) <= tol
    return np.asarray(held)


def coulomb_sign(dq: np.ndarray, kind: str = "sign", v0: float = 0.0,
                 held: np.ndarray | None = None) -> np.ndarray:
    """The Coulomb sign ``s(dq)`` elementwise: ``sign`` (``sign(0) = 0``), ``threshold``
    (``sign(dq)``, 0 at standstill: where ``|dq| < v0`` and, when ``held`` is given, the
    position has held (:func:`position_held`, same shape as ``dq``)) or ``tanh``
    (``tanh(dq / v0)``); dq in rad/s."""
    dq = np.asarray(dq, dtype=float)
    if kind == "tanh":
        return np.tanh(dq / v0)
    s = np.sign(dq)
    if kind != "threshold":
        return s
    still = np.abs(dq) < v0
    if held is not None:
        still &= np.asarray(held, dtype=bool)
    return np.where(still, 0.0, s)


@dataclass(frozen=True)
class FrictionModel:
    """One joint friction model, the same for every joint (see the module docstring).

    Attributes:
        sign: ``"sign"``, ``"threshold"`` or ``"tanh"``.
        v0: velocity scale of the threshold / tanh sign (rad/s); unused by ``"sign"``.
        offset: add a constant torque ``fo`` per joint.
        asymmetric: direction-dependent Coulomb levels ``fc_pos``, ``fc_neg``.
        stribeck: add ``fs·s(dq)·exp(-(dq/vs)²)`` per joint.
        vs: the Stribeck velocity (rad/s) when fixed; ``None``: searched by the GA.
        vs_min, vs_max: the range the GA searches ``vs`` in (rad/s, log-spaced grid).
    """

    sign: str = "sign"
    v0: float = 0.0
    offset: bool = False
    asymmetric: bool = False
    stribeck: bool = False
    vs: float | None = None
    vs_min: float = 0.005
    vs_max: float = 2.0

    def __post_init__(self) -> None:
        if self.sign not in SIGN_KINDS:
            raise ConfigError(f"friction sign must be one of {', '.join(SIGN_KINDS)}, "
                              f"got {self.sign!r}.")
        if self.sign != "sign" and not (math.isfinite(self.v0) and self.v0 > 0):
            raise ConfigError(f"the {self.sign} Coulomb sign needs a positive velocity scale "
                              f"v0 in rad/s, got {self.v0!r}.")
        if self.vs is not None and not (math.isfinite(self.vs) and self.vs > 0):
            raise ConfigError(f"the Stribeck velocity must be positive (rad/s), got {self.vs!r}.")
        if not 0 < self.vs_min < self.vs_max or not math.isfinite(self.vs_max):
            raise ConfigError(f"the Stribeck search range must satisfy 0 < vs_min < vs_max, "
                              f"got {self.vs_min!r}, {self.vs_max!r}.")

    @property
    def is_default(self) -> bool:
        """The paper's model (``fc·sign(dq) + fv·dq``, nothing else)."""
        return self.sign == "sign" and not (self.offset or self.asymmetric or self.stribeck)

    @property
    def extra_linear(self) -> tuple[str, ...]:
        """Linear per-joint parameters beyond the 13, in column order."""
        out: list[str] = []
        if self.offset:
            out.append("fo")
        if self.asymmetric:
            out.append("fc_neg")  # fc_pos takes the contract's fc column
        if self.stribeck:
            out.append("fs")
        return tuple(out)

    @property
    def extra(self) -> tuple[str, ...]:
        """Every per-joint parameter beyond the 13 the result lists (contract names)."""
        out: list[str] = []
        if self.offset:
            out.append("fo")
        if self.asymmetric:
            out += ["fc_pos", "fc_neg"]
        if self.stribeck:
            out += ["fs", "vs"]
        return tuple(out)

    @property
    def name(self) -> str:
        parts = ["coulomb_viscous"]
        if self.asymmetric:
            parts[0] = "asymmetric_coulomb_viscous"
        if self.offset:
            parts.append("offset")
        if self.stribeck:
            parts.append("stribeck")
        return "_".join(parts)

    def coulomb_sign(self, dq: np.ndarray) -> np.ndarray:
        """``s(dq)`` elementwise, same shape as ``dq`` (rad/s)."""
        return coulomb_sign(dq, self.sign, self.v0)

    def standstill(self, dq: np.ndarray) -> np.ndarray:
        """Boolean mask of samples at standstill (``|dq| < v0``; ``dq == 0`` for ``sign``)."""
        dq = np.asarray(dq, dtype=float)
        return np.abs(dq) < self.v0 if self.sign != "sign" else dq == 0.0

    def coulomb_columns(
        self, dq: np.ndarray, vs: np.ndarray | None = None, *, sign: np.ndarray | None = None,
        abs_sign: np.ndarray | None = None, stribeck: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(fc_col, extra)`` for ``dq (N, n)``: the contract ``fc`` column ``(N, n)`` and the
        linear extras ``(N, n, k)`` (:attr:`extra_linear` order) of each joint's own row.

        ``vs``: ``(n,)`` Stribeck velocities (needed when :attr:`stribeck`); ``sign`` and
        ``abs_sign``: precomputed ``s(dq)`` and ``|s(dq)|`` (the preprocessing's
        parallel-filtered ``prep.coulomb`` and ``prep.coulomb_abs``); default from ``dq``.
        ``stribeck``: the preprocessing's (filtered) Stribeck column ``prep.stribeck``;
        default ``s(dq)·exp(-(dq/vs)²)`` of ``dq`` itself.
        """
        dq = np.asarray(dq, dtype=float)
        raw = self.coulomb_sign(dq)
        s = raw if sign is None else np.asarray(sign, dtype=float)
        a = (np.abs(s) if sign is None else np.abs(raw)) if abs_sign is None else abs_sign
        fc_col = 0.5 * (s + a) if self.asymmetric else s
        cols: list[np.ndarray] = []
        if self.offset:
            cols.append(np.ones_like(dq))
        if self.asymmetric:
            cols.append(0.5 * (s - a))
        if self.stribeck:
            if stribeck is not None:
                cols.append(np.asarray(stribeck, dtype=float))
            else:
                v = self.stribeck_velocity(vs, dq.shape[1])
                cols.append(raw * np.exp(-((dq / v) ** 2)))
        extra = np.stack(cols, axis=-1) if cols else np.zeros((*dq.shape, 0))
        return fc_col, extra

    def stribeck_velocity(self, vs: np.ndarray | None, n: int) -> np.ndarray:
        """``(n,)`` Stribeck velocities: ``vs`` if given, else the model's fixed one."""
        if vs is not None:
            v = np.broadcast_to(np.asarray(vs, dtype=float), (n,))
        elif self.vs is not None:
            v = np.full(n, self.vs)
        else:
            raise ConfigError("the Stribeck velocity is not known yet (it is searched by the GA).")
        if not np.all(np.isfinite(v) & (v > 0)):
            raise ConfigError(f"Stribeck velocities must be positive, got {v.tolist()}.")
        return v

    def vs_grid(self, size: int) -> np.ndarray:
        """``(size,)`` log-spaced candidate Stribeck velocities in ``[vs_min, vs_max]``."""
        return np.geomspace(self.vs_min, self.vs_max, size)

    def to_record(self) -> dict[str, Any]:
        """The result's ``model`` object (contract: friction name, coulomb_sign, extra)."""
        rec: dict[str, Any] = {
            "friction": self.name,
            "coulomb_sign": {"kind": self.sign, "v0": self.v0},
            "extra": list(self.extra),
            "standstill": (f"|dq| < {self.v0:g} rad/s where the recorded position has "
                           f"held for {HOLD_WINDOW_S:g} s: every Coulomb-family term is 0"
                           if self.sign == "threshold" else
                           "none (smooth sign)" if self.sign == "tanh" else "dq == 0"),
            "coulomb_regressor": ("s = the preprocessing's sign(dq) (filtered like tau when "
                                  "filter_coulomb)" if self.sign == "sign"
                                  else f"s = {self.sign} of the filtered dq"),
            "settings": {"sign": self.sign, "v0": self.v0, "offset": self.offset,
                         "asymmetric": self.asymmetric, "stribeck": self.stribeck,
                         "vs": self.vs, "vs_min": self.vs_min, "vs_max": self.vs_max},
        }
        if self.stribeck:
            rec["stribeck"] = "fs*s(dq)*exp(-(dq/vs)^2)"
        return rec

    @classmethod
    def from_record(cls, rec: Mapping[str, Any] | None) -> FrictionModel:
        """The model of a result's ``model`` object (``None``: the default model)."""
        if not rec:
            return cls()
        settings = rec.get("settings")
        if isinstance(settings, Mapping):
            known = cls.__dataclass_fields__
            try:
                return cls(**{k: v for k, v in settings.items() if k in known})
            except TypeError as exc:
                raise ConfigError(f"friction model settings are invalid ({exc}).") from exc
        sign = rec.get("coulomb_sign") or {}
        extra = list(rec.get("extra") or [])
        unknown = [e for e in extra if e not in ("fo", "fc_pos", "fc_neg", "fs", "vs")]
        if unknown or not isinstance(sign, Mapping):
            raise ConfigError(f"unknown friction terms {unknown or sign!r}")
        return cls(sign=str(sign.get("kind", "sign")), v0=float(sign.get("v0", 0.0) or 0.0),
                   offset="fo" in extra, asymmetric="fc_pos" in extra, stribeck="fs" in extra)


def parse_friction(text: str) -> FrictionModel:
    """``--friction`` text -> model: comma-separated ``sign`` | ``threshold[=v0]`` |
    ``tanh[=v0]``, and any of ``offset``, ``asymmetric``, ``stribeck[=vs]``.

    Example: ``threshold=0.02,offset,stribeck`` (v0 0.02 rad/s, vs searched).
    """
    kw: dict[str, Any] = {}
    for raw in text.split(","):
        item = raw.strip().lower()
        if not item:
            continue
        key, _, val = item.partition("=")
        try:
            num = float(val) if val else None
        except ValueError as exc:
            raise ConfigError(f"--friction: {item!r} needs a number after '='.") from exc
        if key in SIGN_KINDS:
            kw["sign"] = key
            if key != "sign":
                kw["v0"] = num if num is not None else DEFAULT_V0
        elif key in ("offset", "asymmetric") and num is None:
            kw[key] = True
        elif key == "stribeck":
            kw["stribeck"] = True
            kw["vs"] = num
        else:
            raise ConfigError(
                f"--friction: unknown term {item!r}; use sign, threshold[=v0], tanh[=v0], "
                "offset, asymmetric, stribeck[=vs]."
            )
    return FrictionModel(**kw)
