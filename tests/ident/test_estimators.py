"""ident.estimators.lsq and the OLS/WLS estimators against independent oracles (seeded)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ident.errors import IdentificationError
from ident.estimators import ols, wls
from ident.estimators.lsq import LSQBuilder
from ident.model.base import compute_base, random_states
from ident.model.params import model_parameters
from ident.model.regressor import predict, regressor
from ident.model.robot import RobotModel, load_robot

ARM4 = Path(__file__).resolve().parents[1] / "data" / "arm4_gripper.urdf"


def _oracle_torque(robot: RobotModel, im, fc, fv, q, dq, ddq) -> np.ndarray:
    """rnea (with armature = Im) + friction by hand: independent of ident.model.regressor."""
    model = robot.model.copy()
    model.armature = np.asarray(im, dtype=float)
    data = model.createData()
    tau = np.array([pin.rnea(model, data, q[k], dq[k], ddq[k]) for k in range(len(q))])
    return tau + fc * np.sign(dq) + fv * dq


def _truth(robot: RobotModel, rng: np.random.Generator):
    im = rng.uniform(0.02, 0.4, robot.n)
    fc = rng.uniform(0.5, 6.0, robot.n)
    fv = rng.uniform(0.3, 5.0, robot.n)
    return im, fc, fv, model_parameters(robot, im, fc, fv)


# ---------------------------------------------------------------- LSQBuilder


def test_builder_chunks_equal_one_big_lstsq() -> None:
    rng = np.random.default_rng(0)
    n, r, N = 3, 7, 240
    yb = rng.normal(size=(N, n, r))
    yb[:, 2, :3] = 0.0  # a joint that sees only part of the parameters
    tau = rng.normal(size=(N, n))
    builder = LSQBuilder(n, r)
    for a, b in [(0, 2), (2, 5), (5, 100), (100, 101), (101, 240)]:  # chunks smaller than r too
        builder.add(yb[a:b], tau[a:b])
    lsq = builder.build()
    assert lsq.rows.tolist() == [N] * n
    A = yb.transpose(1, 0, 2).reshape(-1, r)
    y = tau.T.reshape(-1)
    ref = np.linalg.lstsq(A, y, rcond=None)[0]
    np.testing.assert_allclose(ols(lsq).base, ref, rtol=1e-10, atol=1e-12)
    # the per-joint quadratic form is exact, for one beta and for a batch
    betas = rng.normal(size=(5, r))
    direct = np.stack([[np.sum((tau[:, j] - yb[:, j] @ b) ** 2) for j in range(n)] for b in betas])
    np.testing.assert_allclose(lsq.residual_ss(betas), direct, rtol=1e-10)
    np.testing.assert_allclose(lsq.residual_ss(betas[1]), direct[1], rtol=1e-10)
    assert np.all(np.triu(lsq.R) == lsq.R)
    with pytest.raises(ValueError):
        lsq.residual_ss(np.zeros(r + 1))


def test_builder_skips_non_finite_rows_per_joint() -> None:
    rng = np.random.default_rng(1)
    yb = rng.normal(size=(50, 2, 4))
    tau = rng.normal(size=(50, 2))
    tau[3, 0] = np.nan
    yb[7, 1, 2] = np.inf
    b1 = LSQBuilder(2, 4)
    b1.add(yb, tau)
    lsq = b1.build()
    assert lsq.rows.tolist() == [49, 49]
    keep0 = np.arange(50) != 3
    ref = np.sum((tau[keep0, 0] - yb[keep0, 0] @ np.ones(4)) ** 2)
    assert lsq.residual_ss(np.ones(4))[0] == pytest.approx(ref, rel=1e-12)
    with pytest.raises(ValueError):
        b1.add(yb[:, :1], tau[:, :1])


# ---------------------------------------------------------------- exact data


@pytest.mark.parametrize("urdf", [None, ARM4], ids=["rh06", "arm4"])
def test_ols_wls_recover_exact_parameters(urdf) -> None:
    robot = load_robot(urdf)
    base = compute_base(robot)
    rng = np.random.default_rng(11)
    im, fc, fv, p_true = _truth(robot, rng)
    q, dq, ddq = random_states(robot, rng, 600)
    tau = _oracle_torque(robot, im, fc, fv, q, dq, ddq)
    builder = LSQBuilder(robot.n, base.rank)
    for a in range(0, 600, 128):
        y = regressor(robot, q[a : a + 128], dq[a : a + 128], ddq[a : a + 128])
        builder.add(base.reduce(y), tau[a : a + 128])
    lsq = builder.build()
    beta_true = base.from_full(p_true)
    for est in (ols(lsq), wls(lsq)):
        scale = np.maximum(np.abs(beta_true), 1e-3 * np.abs(beta_true).max())
        assert np.max(np.abs(est.base - beta_true) / scale) < 1e-6, est.method
        # fresh states: the full vector rebuilt from the base predicts the oracle torque
        q2, dq2, ddq2 = random_states(robot, rng, 40)
        pred = predict(robot, base.to_full(est.base), q2, dq2, ddq2)
        np.testing.assert_allclose(pred, _oracle_torque(robot, im, fc, fv, q2, dq2, ddq2),
                                   rtol=0, atol=1e-8)
        assert est.base_std is not None and est.base_std.shape == (base.rank,)
        assert est.seconds >= 0


# ---------------------------------------------------------------- noisy data


def _noisy_lsq(robot, base, beta_true, noise, seed, n_samples=2000):
    rng = np.random.default_rng(seed)
    q, dq, ddq = random_states(robot, rng, n_samples)
    yb = base.reduce(regressor(robot, q, dq, ddq))
    tau = yb @ beta_true + rng.normal(size=(n_samples, robot.n)) * noise
    builder = LSQBuilder(robot.n, base.rank)
    builder.add(yb, tau)
    return builder.build()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_wls_beats_ols_when_noise_differs_tenfold(seed) -> None:
    robot = load_robot()
    base = compute_base(robot)
    beta_true = base.from_full(model_parameters(robot, np.full(6, 0.1), np.ones(6), np.ones(6)))
    noise = np.array([1.0, 0.1, 1.0, 0.1, 1.0, 0.1])  # N·m, ten times apart
    lsq = _noisy_lsq(robot, base, beta_true, noise, seed)
    e_ols, e_wls = ols(lsq), wls(lsq)
    # WLS finds the noise levels ...
    np.testing.assert_allclose(e_wls.extra["sigma"], noise, rtol=0.25)
    # ... and has the lower error, each parameter measured in its own OLS standard deviation
    assert e_ols.base_std is not None
    z_ols = (e_ols.base - beta_true) / e_ols.base_std
    z_wls = (e_wls.base - beta_true) / e_ols.base_std
    assert np.sum(z_wls**2) < 0.7 * np.sum(z_ols**2)
    # OLS standard deviations are honest: normalised errors are O(1)
    assert 0.3 < np.sqrt(np.mean(z_ols**2)) < 3.0
    assert e_wls.base_std is not None
    assert np.sqrt(np.mean(((e_wls.base - beta_true) / e_wls.base_std) ** 2)) < 3.0


def test_unexcited_data_raise_identification_error() -> None:
    robot = load_robot()
    base = compute_base(robot)
    q = np.tile(np.mean([robot.q_min, robot.q_max], axis=0), (300, 1))
    z = np.zeros_like(q)
    builder = LSQBuilder(robot.n, base.rank)
    builder.add(base.reduce(regressor(robot, q, z + 0.1, z)), np.ones((300, 6)))
    with pytest.raises(IdentificationError, match="excite"):
        ols(builder.build())
    with pytest.raises(IdentificationError):
        wls(builder.build())
