"""Least-squares problems of chosen column combinations, and the columns the data cannot determine.

A :class:`ident.estimators.lsq.JointLSQ` of joint columns ``Phi_j`` (``W`` wide) also holds the
problem of any linear combination ``Phi_j M_j`` (``M_j``: ``W × p``): since
``Phi_j = Q_j R_j``, ``||y_j - Phi_j M_j θ||² == ||z_j - R_j M_j θ||² + rss0_j``, and a
QR of the small ``[R_j M_j, z_j]`` gives that problem's own factors (:func:`project`).
So one streaming pass over the data with a superset of columns serves every candidate
model (:mod:`ident.friction_auto`), and dropping a column is a projection, not a pass.

:func:`undetermined` names the columns the data do not determine: after unit scaling,
a column (in the given order of preference) whose part outside the span of the ones
kept before it is below :data:`UNDETERMINED_TOL` is dropped. :func:`keep_map` makes the
selection matrix that holds the dropped ones at a fixed value.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ident.estimators.lsq import JointLSQ, _r_factor

__all__ = ["UNDETERMINED_TOL", "keep_map", "project", "undetermined"]

#: A unit-scaled column whose part outside the span of the columns kept before it is
#: smaller than this is not determined by the data (its standard deviation would be
#: 1e8 times that of a well-excited one).
UNDETERMINED_TOL = 1e-8


def project(lsq: JointLSQ, maps: Sequence[np.ndarray],
            offsets: Sequence[np.ndarray] | None = None) -> JointLSQ:
    """The problem in ``θ`` (``p``) where joint ``j``'s columns are ``Phi_j @ maps[j]``
    (``maps[j]``: ``(W, p)``) and its torque is ``y_j - Phi_j @ offsets[j]`` (``(W,)``,
    parameters held at a fixed value); exact (same residual for every ``θ``)."""
    n, w = lsq.n, lsq.r
    p = int(maps[0].shape[1])
    R = np.zeros((n, p, p))
    z = np.zeros((n, p))
    rss0 = np.array(lsq.rss0, dtype=float)
    for j in range(n):
        m = np.asarray(maps[j], dtype=float)
        if m.shape != (w, p):
            raise ValueError(f"map {j} must be ({w}, {p}), got {m.shape}")
        a = np.empty((w, p + 1))
        a[:, :p] = lsq.R[j] @ m
        a[:, p] = lsq.z[j] if offsets is None else lsq.z[j] - lsq.R[j] @ offsets[j]
        t = _r_factor(a)
        k = min(t.shape[0], p)
        R[j, :k], z[j, :k] = t[:k, :p], t[:k, p]
        if t.shape[0] > p:
            rss0[j] += float(t[p, p]) ** 2
    return JointLSQ(R=R, z=z, rss0=rss0, rows=np.array(lsq.rows))


def undetermined(lsq: JointLSQ, order: Sequence[int] | None = None,
                 tol: float = UNDETERMINED_TOL) -> list[int]:
    """Columns (indices, ascending) the stacked problem does not determine.

    ``order``: preference, most wanted first (default: column order); a column is kept
    when its unit-scaled part outside the span of the columns kept before it exceeds
    ``tol``.
    """
    a, _ = lsq.stacked()
    norms = np.linalg.norm(a, axis=0)
    cols = list(range(lsq.r)) if order is None else list(order)
    basis = np.zeros((a.shape[0], 0))
    dropped: list[int] = []
    for c in cols:
        if norms[c] == 0.0 or not np.isfinite(norms[c]):
            dropped.append(c)
            continue
        v = a[:, c] / norms[c]
        for _ in range(2):  # re-orthogonalise once
            v = v - basis @ (basis.T @ v)
        nv = float(np.linalg.norm(v))
        if nv <= tol:
            dropped.append(c)
        else:
            basis = np.column_stack([basis, v / nv])
    return sorted(dropped)


def keep_map(width: int, dropped: Sequence[int]) -> np.ndarray:
    """``(width, width - len(dropped))``: ``β = T @ θ`` with the dropped entries 0."""
    keep = [c for c in range(width) if c not in set(dropped)]
    t = np.zeros((width, len(keep)))
    t[keep, np.arange(len(keep))] = 1.0
    return t
