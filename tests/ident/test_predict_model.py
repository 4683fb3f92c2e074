"""``ident predict`` and ``ident.load_model(...).tau`` give the identified model itself.

The model column ``tau<i>_pred`` is the torque at the session's estimated states with
every friction term of the estimated velocity; the low-passed (like-with-like) version
is the separate column ``tau<i>_pred_filtered``. Checked against the simulator's own
torque function (pinocchio ``rnea`` + rotor + friction, never ``ident.model.regressor``) with
the simulator's true parameters written into a result.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

import ident
from ident.cli import main
from ident.model.params import model_parameters
from ident.result import parameter_list
from tests.ident import simdata

N = 6


@pytest.fixture(scope="module")
def truth_result(tmp_path_factory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("predict_model")
    sim = simdata.sim_robot()
    train, _ = simdata.write(d / "train.parquet", sim, 41, duration=20.0)
    val, traj = simdata.write(d / "val.parquet", sim, 42, duration=10.0)
    assert main(["run", str(train), "--out", str(d / "out"), "--methods", "ols",
                 "--friction", "sign", "--no-plots", "--quiet"]) == 0
    rpath = d / "out" / "result.json"
    result = json.loads(rpath.read_text())
    robot = ident.load_robot(joints=result["robot"]["joints"])
    truth = model_parameters(robot, sim.im, sim.fc, sim.fv)
    result["methods"]["ols"]["parameters"] = parameter_list(robot.joint_names, truth)
    true_path = d / "truth.json"
    true_path.write_text(json.dumps(result))
    out = d / "pred.parquet"
    assert main(["predict", str(true_path), str(val), "--method", "ols", "--out",
                 str(out)]) == 0
    return {"sim": sim, "traj": traj, "path": true_path, "frame": pd.read_parquet(out)}


def _cols(frame: pd.DataFrame, fmt: str) -> np.ndarray:
    return frame[[fmt.format(i) for i in range(1, N + 1)]].to_numpy()


def test_predict_is_the_model_at_its_estimated_states(truth_result) -> None:
    """At the states it writes, ``tau<i>_pred`` is the simulator's torque function with the
    true parameters (an independent oracle), and ``load_model(...).tau``, to 1e-9."""
    f = truth_result["frame"]
    q, dq, ddq = (_cols(f, k + "{}_est") for k in ("q", "dq", "ddq"))
    pred = _cols(f, "tau{}_pred")
    oracle = simdata.torque(truth_result["sim"], q, dq, ddq)
    scale = np.abs(oracle).max(axis=0)
    assert np.max(np.abs(pred - oracle) / scale) < 1e-9
    model = ident.load_model(truth_result["path"], "ols")
    assert np.max(np.abs(model.tau(q, dq, ddq) - pred) / scale) < 1e-9


def test_load_model_at_the_true_states_is_the_simulator(truth_result) -> None:
    f = truth_result["frame"]
    q, dq, ddq = truth_result["traj"].sample(f["t"].to_numpy())
    oracle = simdata.torque(truth_result["sim"], q, dq, ddq)
    model = ident.load_model(truth_result["path"], "ols")
    scale = np.abs(oracle).max(axis=0)
    assert np.max(np.abs(model.tau(q, dq, ddq) - oracle) / scale) < 1e-9


def test_the_model_column_is_nearer_the_truth_than_the_filtered_one(truth_result) -> None:
    """At the true states the model column is off only by the state estimate; the filtered
    column is off at every velocity reversal too (its Coulomb step is low-passed)."""
    f = truth_result["frame"]
    q, dq, ddq = truth_result["traj"].sample(f["t"].to_numpy())
    true_tau = simdata.torque(truth_result["sim"], q, dq, ddq)
    err_model = np.sqrt(np.mean((_cols(f, "tau{}_pred") - true_tau) ** 2, axis=0))
    err_filt = np.sqrt(np.mean((_cols(f, "tau{}_pred_filtered") - true_tau) ** 2, axis=0))
    assert np.all(err_model < 0.5 * err_filt), (err_model, err_filt)
    assert np.all(err_model < 0.01 * np.std(true_tau, axis=0)), err_model


def test_validation_says_which_prediction_its_rms_used(tmp_path: Path) -> None:
    sim = simdata.sim_robot()
    train, _ = simdata.write(tmp_path / "train.parquet", sim, 41, duration=20.0)
    val, _ = simdata.write(tmp_path / "val.parquet", sim, 42, duration=10.0)
    assert main(["run", str(train), "--out", str(tmp_path / "o"), "--methods", "ols",
                 "--friction", "sign", "--validate", f"v={val}", "--no-plots",
                 "--quiet"]) == 0
    rec = json.loads((tmp_path / "o" / "result.json").read_text())["validation"][0]
    assert "filtered" in rec["rms_prediction"]
    assert "estimated states" in rec["rms_model_prediction"]
    assert len(rec["rms_model"]["ols"]) == N
