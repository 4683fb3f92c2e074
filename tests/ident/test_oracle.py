"""Every estimator recovers known parameters from noise-free exact states (no filtering).

The torque comes from pinocchio's rnea plus this file's own friction terms (never the
ident regressor); the design matrix is ident's, so a wrong column, sign or scale of any
friction term shows up as a residual far above rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

from ident.estimators import GASettings, ols, wls, wls_ga
from ident.estimators.lsq import LSQBuilder
from ident.estimators.pcwls import pc_wls
from ident.model.base import compute_base, random_states
from ident.model.design import Design
from ident.model.friction import FrictionModel
from ident.model.params import model_parameters
from ident.model.robot import load_robot
from tests.ident import simdata

FO = np.array([0.5, -1.0, 0.3, 0.05, -0.02, 0.01])
FC_NEG = simdata.FC * 0.7  # direction dependent: negative-going level 70 % of fc_pos
FS = np.array([3.0, 2.5, 1.5, 0.5, 0.3, 0.2])
VS = np.array([0.05, 0.08, 0.1, 0.12, 0.15, 0.2])


def _torque(sim: simdata.SimRobot, q, dq, ddq) -> np.ndarray:
    import pinocchio as pin

    data = sim.model.createData()
    rnea = np.array([pin.rnea(sim.model, data, q[i], dq[i], ddq[i]) for i in range(len(q))])
    s = np.sign(dq)
    coulomb = np.where(dq > 0, simdata.FC, 0.0) * s + np.where(dq < 0, FC_NEG, 0.0) * s
    return (rnea + sim.im * ddq + coulomb + sim.fv * dq + FO
            + FS * s * np.exp(-((dq / VS) ** 2)))


def build_problem():
    """``(design, lsq, truth)``: exact states, the extended design and the true base."""
    robot, sim = load_robot(), simdata.sim_robot()
    fr = FrictionModel(offset=True, asymmetric=True, stribeck=True)
    design = Design(robot, compute_base(robot), fr, VS)
    rng = np.random.default_rng(11)
    q, dq, ddq = random_states(robot, rng, 3000)
    dq[::7] *= 0.02  # plenty of slow samples: the Stribeck term must be seen
    dq[3::11] = 0.0  # and standstill: only there do fo and fc_pos/fc_neg separate
    tau = _torque(sim, q, dq, ddq)
    builder = LSQBuilder(robot.n, design.width)
    for rows, y, e in design.columns(q, dq, ddq, None):
        builder.add(np.concatenate([design.base.reduce(y), e], axis=2), tau[rows])
    p13 = model_parameters(robot, im=sim.im, fc=simdata.FC, fv=sim.fv)
    extras = np.column_stack([FO, FC_NEG, FS]).reshape(-1)
    truth = design.from_full(np.concatenate([p13, extras]))
    return design, builder.build(), truth


@pytest.fixture(scope="module")
def problem():
    return build_problem()


@pytest.mark.parametrize("method", ["ols", "wls", "wls-ga"])
def test_lsq_estimators_recover_the_truth_to_rounding(problem, method) -> None:
    _, lsq, truth = problem
    est = {"ols": lambda: ols(lsq), "wls": lambda: wls(lsq),
           "wls-ga": lambda: wls_ga(lsq, wls(lsq), GASettings(population=10, generations=5))}
    got = np.asarray(est[method]().base)
    np.testing.assert_allclose(got, truth, rtol=0, atol=1e-12 * np.abs(truth).max())


def test_pc_wls_recovers_the_consistent_truth_to_solver_accuracy(problem) -> None:
    design, lsq, truth = problem
    est = pc_wls(lsq, design)
    # interior-point solver: ~5e-9 of the largest parameter here
    np.testing.assert_allclose(est.base, truth, rtol=0, atol=1e-7 * np.abs(truth).max())
    # named extras: fc_pos in the fc slot, then fo, fc_neg, fs per joint
    names = design.names
    assert "joint1.fc_pos" in names and "joint3.fc_neg" in names and "joint6.fs" in names
