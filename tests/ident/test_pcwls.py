"""Physical consistency (pseudo-inertia LMI) and the PC-WLS estimator."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from ident.model.base import compute_base
from ident.model.consistency import check_base, check_full, pseudo_inertia
from ident.model.design import Design
from ident.model.friction import FrictionModel
from ident.model.params import model_parameters
from ident.model.robot import load_robot
from ident.pipeline import run
from tests.ident import simdata


def _box(m: float, c: np.ndarray, a: float, b: float, h: float) -> np.ndarray:
    """Contract-order inertial parameters of a solid box (sides a, b, h) at centre c."""
    ic = m / 12 * np.diag([b * b + h * h, a * a + h * h, a * a + b * b])
    i0 = ic + m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))  # parallel axis to the origin
    return np.array([m, *(m * c), i0[0, 0], i0[1, 1], i0[2, 2], i0[0, 1], i0[0, 2], i0[1, 2]])


def test_pseudo_inertia_of_real_bodies_is_psd_and_of_impossible_ones_not() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = _box(rng.uniform(0.1, 5), rng.normal(size=3) * 0.2, *rng.uniform(0.01, 0.5, 3))
        assert np.linalg.eigvalsh(pseudo_inertia(p))[0] > -1e-12
    p = _box(2.0, np.array([0.1, 0, 0]), 0.1, 0.2, 0.3)
    neg = p.copy()
    neg[0] = -2.0
    assert np.linalg.eigvalsh(pseudo_inertia(neg))[0] < 0
    thin = p.copy()
    thin[4] = thin[5] + thin[6] + 0.1  # violates the triangle inequality Ixx <= Iyy + Izz
    assert np.linalg.eigvalsh(pseudo_inertia(thin))[0] < 0
    # a point mass at c: J = m [c; 1][c; 1]^T exactly
    c = np.array([0.3, -0.1, 0.2])
    pm = np.array([1.5, *(1.5 * c), *(1.5 * (np.dot(c, c) - c**2)), *(-1.5 * c[[0, 0, 1]]
                                                                      * c[[1, 2, 2]])])
    v = np.append(c, 1.0)
    np.testing.assert_allclose(pseudo_inertia(pm), 1.5 * np.outer(v, v), atol=1e-15)


def test_check_names_the_link_and_term() -> None:
    robot = load_robot()
    p = model_parameters(robot, im=np.full(6, 0.1), fc=np.ones(6), fv=np.ones(6))
    assert check_full(robot.joint_names, FrictionModel(), p) == []
    bad = p.copy()
    bad[13 * 4 + 10] = -0.01  # joint5 Im
    bad[13 * 2] = -1.0  # joint3 mass
    found = {(e["joint"], e["what"]) for e in check_full(robot.joint_names, FrictionModel(), bad)}
    assert found == {("joint5", "negative Im"), ("joint3", "pseudo-inertia not PSD")}
    base = compute_base(robot)
    design = Design(robot, base, FrictionModel())
    ok, issues, phys = check_base(design, base.from_full(p))
    assert ok and issues == [] and phys is not None
    np.testing.assert_allclose(base.from_full(phys), base.from_full(p), rtol=1e-7, atol=1e-8)
    fv_bad = p.copy()
    fv_bad[13 * 2 + 12] = -0.5  # joint3 fv: a base parameter by itself
    ok, issues, _ = check_base(design, base.from_full(fv_bad))
    assert not ok and {(e["joint"], e["what"]) for e in issues} == {("joint3", "negative fv")}


@pytest.fixture(scope="module")
def sessions(tmp_path_factory) -> dict[str, Path]:
    sim = simdata.sim_robot()
    d = tmp_path_factory.mktemp("pc")
    out = {"dir": d}
    out["clean"], _ = simdata.write(d / "clean.parquet", sim, 1, duration=30.0)
    out["train"], _ = simdata.write(d / "train.parquet", sim, 2, duration=30.0, noise=0.03)
    out["val"], _ = simdata.write(d / "val.parquet", sim, 7, duration=20.0, noise=0.03)
    short = simdata.fourier(sim, 1, fill=0.08)  # 10 s, small amplitude: poorly exciting
    out["short"], _ = simdata.write(d / "short.parquet", sim, 1, duration=10.0, noise=0.05,
                                    traj=short)
    return out


def test_pc_wls_recovers_noise_free_parameters(sessions) -> None:
    res = run(sessions["clean"], out_dir=sessions["dir"] / "clean_out",
              methods=("wls", "pc-wls"), progress=False, plots=False)
    wls_b = np.asarray(res["methods"]["wls"]["base"])
    pc_b = np.asarray(res["methods"]["pc-wls"]["base"])
    # conic solver accuracy, not machine precision (the LSQ methods reach 1e-9 here)
    np.testing.assert_allclose(pc_b, wls_b, rtol=1e-4, atol=1e-5 * np.abs(wls_b).max())
    assert res["methods"]["pc-wls"]["physically_consistent"]
    assert res["methods"]["wls"]["physically_consistent"]  # the truth is consistent


def test_pc_wls_on_consistent_truth_is_consistent_and_within_2pct_of_wls(sessions) -> None:
    res = run(sessions["train"], out_dir=sessions["dir"] / "o1",
              validations=[("val", sessions["val"])], methods=("wls", "pc-wls"),
              progress=False, plots=False)
    pc = res["methods"]["pc-wls"]
    assert pc["physically_consistent"] and pc["inconsistent"] == []
    rms = res["validation"][0]["rms"]
    assert np.all(np.asarray(rms["pc-wls"]) <= 1.02 * np.asarray(rms["wls"])), rms
    # its full parameters reproduce its base exactly and are physical themselves
    robot = load_robot()
    p = np.array([e["value"] for e in pc["parameters"]])
    base = compute_base(robot)
    np.testing.assert_allclose(base.from_full(p), pc["base"], rtol=1e-12, atol=1e-12)
    assert check_full(robot.joint_names, FrictionModel(), p) == []


def test_pc_wls_stays_physical_where_wls_is_not_and_predicts_better(sessions) -> None:
    res = run(sessions["short"], out_dir=sessions["dir"] / "o2",
              validations=[("val", sessions["val"])], methods=("wls", "pc-wls"),
              progress=False, plots=False)
    assert not res["methods"]["wls"]["physically_consistent"]
    assert res["methods"]["wls"]["inconsistent"]
    assert res["methods"]["pc-wls"]["physically_consistent"]
    rms = res["validation"][0]["rms"]
    assert np.mean(rms["pc-wls"]) < 0.8 * np.mean(rms["wls"]), rms
    from ident.report.markdown import tables

    text = tables(res)
    assert "physically consistent" in text and "pseudo-inertia not PSD" in text


def _eq7_norm(rec: dict) -> float:
    return float(np.sqrt(np.sum(np.asarray(rec["train_rms"]) ** 2)))


def test_pc_wls_ga_stays_consistent_and_no_worse_than_its_seed(sessions) -> None:
    from ident.estimators import GASettings

    ga = GASettings(population=24, generations=40, seed=3)
    res = run(sessions["short"], out_dir=sessions["dir"] / "ga", methods=("pc-wls", "pc-wls-ga"),
              ga=ga, progress=False, plots=False)
    rec, seed = res["methods"]["pc-wls-ga"], res["methods"]["pc-wls"]
    fit = rec["ga"]["best_fitness"]
    assert all(b >= a for a, b in itertools.pairwise(fit))
    assert rec["physically_consistent"], rec["inconsistent"]
    assert _eq7_norm(rec) <= _eq7_norm(seed) * (1 + 1e-9)


def test_penalised_fitness_ranks_an_infeasible_better_fit_below_a_feasible_one() -> None:
    """Oracle: the truth (consistent) against the unconstrained LSQ fit of noisy data that
    only an infeasible vector reaches: without the penalty the infeasible one would win."""
    from ident.estimators import ols
    from ident.estimators.lsq import LSQBuilder
    from ident.estimators.pcga import penalised_fitness, violation

    sim = simdata.sim_robot()
    robot = load_robot()
    base = compute_base(robot)
    design = Design(robot, base, FrictionModel())
    traj = simdata.fourier(sim, 1, fill=0.08)
    t = np.arange(0, 6, 0.01)
    q, dq, ddq = traj.sample(t)
    tau = simdata.torque(sim, q, dq, ddq)
    tau += np.random.default_rng(0).normal(size=tau.shape) * 0.05 * tau.std(axis=0)
    from ident.model.regressor import regressor

    builder = LSQBuilder(6, base.rank)
    builder.add(base.reduce(regressor(robot, q, dq, ddq)), tau)
    lsq = builder.build()
    truth = model_parameters(robot, im=sim.im, fc=sim.fc, fv=sim.fv)
    fit_ols = base.to_full(ols(lsq).base)  # zero where dependent: masses 0, not PSD
    assert violation(truth, 6, FrictionModel())[0] == 0.0
    assert violation(fit_ols, 6, FrictionModel())[0] > 0.0
    bad = truth.copy()
    bad[13 * 4 + 10] = -0.25  # joint5 Im: violation exactly 0.25
    assert violation(bad, 6, FrictionModel())[0] == pytest.approx(0.25)
    fitness, _ = penalised_fitness(lsq, design, base.from_full(truth))
    cand = np.stack([truth, fit_ols])
    res_ss = lsq.residual_ss(np.stack([base.from_full(truth), base.from_full(fit_ols)]))
    assert res_ss[1].sum() < res_ss[0].sum()  # the infeasible one fits better...
    f = fitness(cand)
    assert f[0] > f[1]  # ...and still loses


def test_pc_bound_keeps_inertials_near_the_urdf(sessions) -> None:
    res = run(sessions["short"], out_dir=sessions["dir"] / "bound", methods=("pc-wls",),
              progress=False, plots=False, pc_bound=0.1)
    robot = load_robot()
    prior = model_parameters(robot).reshape(6, 13)[:, :10]
    p = np.array([e["value"] for e in res["methods"]["pc-wls"]["parameters"]]).reshape(6, 13)
    half = 0.1 * np.maximum(np.abs(prior), 1e-3)
    assert np.all(np.abs(p[:, :10] - prior) <= half * (1 + 1e-6) + 1e-9)
    free = run(sessions["short"], out_dir=sessions["dir"] / "free", methods=("pc-wls",),
               progress=False, plots=False)
    pf = np.array([e["value"] for e in free["methods"]["pc-wls"]["parameters"]]).reshape(6, 13)
    assert np.any(np.abs(pf[:, :10] - prior) > half)  # without it, some move further
