"""ident.pipeline end to end on simulated sessions (pinocchio rnea + own friction oracle)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ident.errors import ModelError
from ident.estimators import GASettings
from ident.model.regressor import predict
from ident.model.robot import load_robot
from ident.pipeline import run
from ident.result import parameter_vector, read_result
from tests.ident import simdata

SMALL_GA = GASettings(population=12, generations=6, seed=1)


def _rel_rms(err: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(err**2, axis=0)) / np.sqrt(np.mean(ref**2, axis=0))


def _truth_error(result: dict[str, Any], method: str, sim: simdata.SimRobot,
                 traj: simdata.Fourier, urdf: Path | None = None) -> np.ndarray:
    """Relative RMS error of the identified model vs the exact torque on ``traj``."""
    robot = load_robot(urdf, joints=result["robot"]["joints"])
    t = np.linspace(1.0, 19.0, 1500)
    q, dq, ddq = traj.sample(t)
    tau = simdata.torque(sim, q, dq, ddq)
    pred = predict(robot, parameter_vector(result, method), q, dq, ddq)
    return _rel_rms(pred - tau, tau)


@pytest.fixture(scope="module")
def sim() -> simdata.SimRobot:
    return simdata.sim_robot()


@pytest.fixture(scope="module")
def clean(tmp_path_factory, sim) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("clean")
    train, _ = simdata.write(d / "train.parquet", sim, 1, duration=30.0)
    val, vtraj = simdata.write(d / "val.parquet", sim, 7, duration=20.0)
    result = run(train, out_dir=d / "out", validations=[("fourier2", val)], ga=SMALL_GA,
                 progress=False, plots=False)
    return {"dir": d, "train": train, "val": val, "vtraj": vtraj, "result": result}


def test_clean_session_predicts_held_out_trajectory_within_1pct(clean, sim) -> None:
    res = clean["result"]
    val = res["validation"][0]
    torque_rms = np.asarray(val["torque_rms"])
    for m in ("ols", "wls", "wls-ga"):
        rel = np.asarray(val["rms"][m]) / torque_rms
        assert np.all(rel < 0.01), (m, rel)
        # and against the exact, unfiltered torque of the held-out trajectory
        truth = _truth_error(res, m, sim, clean["vtraj"])
        assert np.all(truth < 0.01), (m, truth)


def test_result_file_is_what_run_returned(clean) -> None:
    on_disk = read_result(clean["dir"] / "out" / "result.json")
    assert on_disk["methods"]["wls"]["base"] == clean["result"]["methods"]["wls"]["base"]
    assert (clean["dir"] / "out" / "report.md").is_file()
    prep = on_disk["preprocessing"]
    assert prep["filter"] == "butterworth" and prep["zero_phase"] is True
    assert prep["cutoff_hz"] == pytest.approx(5.0)  # 10 x order 5 x 0.1 Hz (metadata)
    assert prep["samples_used"] < on_disk["session"]["samples"]  # edges trimmed


def test_improvement_vs_wls_is_the_papers_formula(clean) -> None:
    val = clean["result"]["validation"][0]
    wls, ols = np.asarray(val["rms"]["wls"]), np.asarray(val["rms"]["ols"])
    np.testing.assert_allclose(val["improvement_vs_wls_pct"]["ols"], (wls - ols) / wls * 100)
    assert set(val["improvement_vs_wls_pct"]) == {"ols", "wls-ga"}


def test_jitter_and_missing_samples_give_the_same_parameters(tmp_path: Path, sim) -> None:
    """±20 % period jitter and 1 % lost samples move no base parameter beyond its noise.

    Both sessions carry the same torque noise (0.5 % of each joint's torque std) on the
    same nominal samples, so what differs is only the time base and the lost samples.
    """
    traj = simdata.fourier(sim, 11)
    common: dict[str, Any] = {"traj": traj, "duration": 30.0, "noise": 0.005, "noise_seed": 5}
    uni, _ = simdata.write(tmp_path / "uni.parquet", sim, 11, **common)
    jit, _ = simdata.write(tmp_path / "jit.parquet", sim, 12, jitter=0.2, drop=0.01, **common)
    kw: dict[str, Any] = {"methods": ("wls",), "progress": False, "plots": False}
    r_uni = run(uni, out_dir=tmp_path / "o1", **kw)
    r_jit = run(jit, out_dir=tmp_path / "o2", **kw)
    assert r_jit["preprocessing"]["resample"].startswith("cubic")
    assert r_uni["preprocessing"]["resample"].startswith("none")
    assert r_jit["session"]["samples"] < 0.995 * r_uni["session"]["samples"]
    b_u = np.asarray(r_uni["methods"]["wls"]["base"])
    b_j = np.asarray(r_jit["methods"]["wls"]["base"])
    sigma = np.asarray(r_uni["methods"]["wls"]["base_std"])
    # WLS's sigma assumes white residuals; after the low-pass they are correlated over
    # about rate / (2 cutoff) samples, so one effective sigma is sqrt of that times more.
    # The noise is interpolated differently on the two time bases, so the estimates
    # differ by noise: allow one effective sigma. (Before parallel resampling of the
    # Coulomb column the noise-free jittered estimate was biased by ~4 effective sigma.)
    prep = r_uni["preprocessing"]
    factor = np.sqrt(prep["rate_hz"] / (2 * prep["cutoff_hz"]))
    z = np.abs(b_u - b_j) / (factor * sigma)
    assert np.all(z < 1.0), (z.max(), r_uni["base"]["names"][int(np.argmax(z))])
    vtraj = simdata.fourier(sim, 13)
    for r in (r_uni, r_jit):
        assert np.all(_truth_error(r, "wls", sim, vtraj) < 0.01)


def test_extra_urdf_joint_not_in_metadata_is_locked(tmp_path: Path) -> None:
    urdf = simdata.with_gripper(tmp_path)
    arm = [f"joint{i}" for i in range(1, 7)]
    sim = simdata.sim_robot(urdf, joints=arm)  # gripper locked at 0, its mass on link6
    train, _ = simdata.write(tmp_path / "train.parquet", sim, 21, duration=30.0)
    val, vtraj = simdata.write(tmp_path / "val.parquet", sim, 22, duration=20.0)
    with pytest.raises(ModelError, match=r"gripper not recorded: lock it explicitly with "
                                         r"--lock gripper=<rad>"):
        run(train, robot_urdf=urdf, out_dir=tmp_path / "out", methods=("ols",),
            progress=False, plots=False)
    res = run(train, robot_urdf=urdf, out_dir=tmp_path / "out", validations=[("v", val)],
              methods=("ols",), progress=False, plots=False, locked={"gripper": 0.0})
    assert res["robot"]["joints"] == arm
    assert ["gripper", 0.0] in res["robot"]["locked"]
    rel = np.asarray(res["validation"][0]["rms"]["ols"]) / res["validation"][0]["torque_rms"]
    assert np.all(rel < 0.01), rel
    assert np.all(_truth_error(res, "ols", sim, vtraj, urdf) < 0.01)
    # the gripper's mass matters: the arm-only model does not fit these torques
    plain = simdata.sim_robot()
    q, dq, ddq = vtraj.sample(np.linspace(1, 19, 300))
    diff = _rel_rms(simdata.torque(plain, q, dq, ddq) - simdata.torque(sim, q, dq, ddq),
                    simdata.torque(sim, q, dq, ddq))
    assert diff.max() > 0.01


def test_any_urdf_with_a_prismatic_joint_and_a_locked_finger(tmp_path: Path) -> None:
    urdf = Path(__file__).resolve().parents[1] / "data" / "arm4_gripper.urdf"
    arm = ["a1", "a2", "a3", "a4"]
    sim = simdata.sim_robot(urdf, joints=arm)
    train, _ = simdata.write(tmp_path / "train.parquet", sim, 51, duration=30.0)
    val, vtraj = simdata.write(tmp_path / "val.parquet", sim, 52, duration=20.0)
    res = run(train, robot_urdf=urdf, out_dir=tmp_path / "out", validations=[("v", val)],
              methods=("ols", "wls"), progress=False, plots=False, locked={"finger": 0.0})
    assert res["robot"]["joints"] == arm and res["robot"]["locked"] == [["finger", 0.0]]
    rel = np.asarray(res["validation"][0]["rms"]["wls"]) / res["validation"][0]["torque_rms"]
    assert np.all(rel < 0.01), rel
    assert np.all(_truth_error(res, "wls", sim, vtraj, urdf) < 0.01)


def test_streaming_in_small_blocks_gives_the_same_result(clean, tmp_path: Path,
                                                          monkeypatch) -> None:
    import ident.prep.preprocess

    monkeypatch.setattr(ident.prep.preprocess, "CHUNK", 700)  # ~9 blocks instead of one
    res = run(clean["train"], out_dir=tmp_path / "out", validations=[("fourier2", clean["val"])],
              methods=("ols", "wls"), progress=False, plots=False)
    for m in ("ols", "wls"):
        np.testing.assert_allclose(res["methods"][m]["base"], clean["result"]["methods"][m]["base"],
                                   rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(res["validation"][0]["rms"][m],
                                   clean["result"]["validation"][0]["rms"][m], rtol=1e-6)


def test_streamed_file_gives_the_parameters_of_the_whole_array_path(tmp_path: Path, sim,
                                                                     monkeypatch) -> None:
    """``run`` streams the file (many row groups, small blocks); the reference holds the
    whole session in memory and filters every segment in one piece."""
    import ident.session.files
    from ident.estimators import ols, wls
    from ident.estimators.lsq import LSQBuilder
    from ident.model.base import compute_base
    from ident.pipeline import base_blocks
    from ident.prep.preprocess import preprocess
    from ident.session.files import read_session

    monkeypatch.setattr(ident.session.files, "ROW_GROUP_ROWS", 1500)
    path, _ = simdata.write(tmp_path / "groups.parquet", sim, 31, duration=30.0, jitter=0.1,
                            drop=0.005, noise=0.01)
    import pyarrow.parquet as pq

    assert pq.ParquetFile(path).metadata.num_row_groups >= 4
    res = run(path, out_dir=tmp_path / "out", methods=("ols", "wls"), progress=False,
              plots=False)
    robot = load_robot()
    whole = preprocess(read_session(path, robot), chunk=10**9)
    base = compute_base(robot, seed=0)
    builder = LSQBuilder(robot.n, base.rank)
    for rows, yb in base_blocks(robot, base, whole):
        builder.add(yb, whole.tau[rows])
    lsq = builder.build()
    assert res["preprocessing"]["samples_used"] == whole.samples
    for m, est in (("ols", ols(lsq)), ("wls", wls(lsq))):
        ref = np.asarray(est.base, dtype=float)
        got = np.asarray(res["methods"][m]["base"])
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
