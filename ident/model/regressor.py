"""The joint torque regressor ``tau = Y(q, dq, ddq) · P`` in the contract's parameter order.

For a robot with ``n`` identified joints, ``Y`` has shape ``(N, n, 13n)``: sample,
joint (row), parameter (column, :func:`ident.model.params.full_names` order). The
first 10 columns of each joint come from ``pinocchio.computeJointTorqueRegressor``
(reordered once, by name, with a precomputed index array); the last three are on
joint ``j``'s own row only:

* ``Im``: ``ddq_j`` (rotor inertia reflected to the joint side),
* ``fc``: ``sign(dq_j)`` with ``sign(0) = 0`` (a joint at rest carries no Coulomb
  term: the static friction at exactly zero speed is not modelled),
* ``fv``: ``dq_j``.

So ``Y @ P == rnea(q, dq, ddq) + Im*ddq + fc*sign(dq) + fv*dq`` (N·m, or N for a
prismatic joint). One ``pinocchio.Data`` is created per call, never per sample.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator

import numpy as np
import pinocchio
from tqdm import tqdm

from ident.errors import ModelError
from ident.model.params import (
    I_FC,
    I_FV,
    I_IM,
    N_INERTIAL,
    N_PARAMS,
    PIN_OF_CONTRACT,
    split_parameters,
)
from ident.model.robot import RobotModel

#: Default number of samples per block in :func:`regressor_chunks`.
CHUNK = 4096
#: Samples per internal buffer of pinocchio output (kept small to stay in cache).
BLOCK = 256


def column_maps(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays ``(dest, src)`` with ``Y[..., dest] = Ypin[..., src]`` for ``n`` joints.

    ``Ypin`` is pinocchio's ``(n, 10n)`` regressor, ``Y`` the ``(n, 13n)`` contract one.
    (The regressor itself applies the same map as one ``np.take`` of
    :data:`ident.model.params.PIN_OF_CONTRACT` over a ``(..., n, 10)`` view, which is faster.)
    """
    j = np.repeat(np.arange(n), N_INERTIAL)
    k = np.tile(np.arange(N_INERTIAL), n)
    dest = N_PARAMS * j + k
    src = N_INERTIAL * j + PIN_OF_CONTRACT[k]
    return dest, src


def _check_states(
    robot: RobotModel, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    arrs = [np.ascontiguousarray(np.asarray(a, dtype=float)) for a in (q, dq, ddq)]
    for name, a in zip(("q", "dq", "ddq"), arrs, strict=True):
        if a.ndim != 2 or a.shape[1] != robot.n:
            raise ModelError(
                f"{robot.urdf_path}: {name} must have shape (N, {robot.n}) for joints "
                f"{list(robot.joint_names)}, got {a.shape}."
            )
    if not arrs[0].shape == arrs[1].shape == arrs[2].shape:
        raise ModelError(
            f"{robot.urdf_path}: q, dq, ddq differ in length "
            f"({arrs[0].shape[0]}, {arrs[1].shape[0]}, {arrs[2].shape[0]})."
        )
    return arrs[0], arrs[1], arrs[2]


def _fill(
    robot: RobotModel,
    data: pinocchio.Data,
    q: np.ndarray,
    dq: np.ndarray,
    ddq: np.ndarray,
    bar: tqdm | None,
) -> np.ndarray:
    """Regressor of one chunk; pinocchio's output goes through a small reused block buffer.

    The block buffer stays in cache and is allocated once per chunk, so the only
    fresh memory is the output itself (page faults on big fresh buffers cost as
    much as the reordering).
    """
    n_s, n = q.shape
    out = np.empty((n_s, n, n, N_PARAMS))  # sample, row, joint of the parameter, parameter
    buf = np.empty((min(BLOCK, n_s), n, N_INERTIAL * n))
    model = robot.model
    reg = pinocchio.computeJointTorqueRegressor
    for start in range(0, n_s, BLOCK):
        stop = min(start + BLOCK, n_s)
        for k, (qk, dqk, ddqk) in enumerate(
            zip(q[start:stop], dq[start:stop], ddq[start:stop], strict=True)
        ):
            buf[k] = reg(model, data, qk, dqk, ddqk)
        nb = stop - start
        out[start:stop, ..., :N_INERTIAL] = np.take(
            buf[:nb].reshape(nb, n, n, N_INERTIAL), PIN_OF_CONTRACT, axis=3
        )
        if bar is not None:
            bar.update(nb)
    out[..., N_INERTIAL:] = 0.0
    rows = np.arange(n)
    out[:, rows, rows, I_IM] = ddq
    out[:, rows, rows, I_FC] = np.sign(dq)
    out[:, rows, rows, I_FV] = dq
    return out.reshape(n_s, n, N_PARAMS * n)


def regressor_chunks(
    robot: RobotModel,
    q: np.ndarray,
    dq: np.ndarray,
    ddq: np.ndarray,
    *,
    chunk: int = CHUNK,
    progress: bool = False,
) -> Iterator[tuple[slice, np.ndarray]]:
    """Yield ``(rows, Y)`` blocks of at most ``chunk`` samples (bounded memory).

    ``q, dq, ddq``: ``(N, n)``; each ``Y`` is ``(len(rows), n, 13n)``. Use this to
    feed :class:`ident.estimators.lsq.LSQBuilder` without holding the whole regressor.
    """
    q, dq, ddq = _check_states(robot, q, dq, ddq)
    if chunk < 1:
        raise ValueError(f"chunk must be positive, got {chunk}")
    data = robot.model.createData()
    n_s = q.shape[0]
    bar = tqdm(total=n_s, desc="regressor", unit="sample", file=sys.stderr) if progress else None
    try:
        for start in range(0, n_s, chunk):
            rows = slice(start, min(start + chunk, n_s))
            yield rows, _fill(robot, data, q[rows], dq[rows], ddq[rows], bar)
    finally:
        if bar is not None:
            bar.close()


def regressor(
    robot: RobotModel,
    q: np.ndarray,
    dq: np.ndarray,
    ddq: np.ndarray,
    *,
    progress: bool = False,
) -> np.ndarray:
    """Stacked regressor ``(N, n, 13n)`` (float64, contract order) of ``(N, n)`` states.

    Units: q rad (m), dq rad/s, ddq rad/s²; ``Y @ P`` is joint torque in N·m.
    """
    q, dq, ddq = _check_states(robot, q, dq, ddq)
    if q.shape[0] == 0:
        return np.zeros((0, robot.n, N_PARAMS * robot.n))
    blocks = [y for _, y in regressor_chunks(robot, q, dq, ddq, chunk=max(1, q.shape[0]),
                                             progress=progress)]
    return blocks[0]


def predict(
    robot: RobotModel,
    parameters: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    ddq: np.ndarray,
    *,
    chunk: int = CHUNK,
) -> np.ndarray:
    """Joint torque ``(N, n)`` in N·m predicted by the full ``(13n,)`` parameter vector.

    Computed block by block, so memory does not grow with ``N``.
    """
    p = split_parameters(robot, parameters).reshape(-1)
    q, dq, ddq = _check_states(robot, q, dq, ddq)
    out = np.empty(q.shape)
    for rows, y in regressor_chunks(robot, q, dq, ddq, chunk=chunk):
        out[rows] = y @ p
    return out
