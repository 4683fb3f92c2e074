"""The simulated cell's presets end to end: ``ideal`` data identify to the true base
parameters; ``realistic`` is chosen by ``--sim-preset`` and the session says so, with
the truth it ran on."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from daq.cli import main
from daq.config import load_config
from daq.recorder import Recording, RecordRequest, prepare, truth_path
from drivers.sim.effects import EFFECT_NAMES

pytest.importorskip("drivers.sim.cell")

RATE = 200.0


def _meta(path: Path) -> dict:
    return json.loads(pq.read_schema(path).metadata[b"dynid"])


def test_ideal_preset_identifies_to_the_true_base_parameters(cell_dir: Path,
                                                            tmp_path: Path) -> None:
    """WLS on 8 s of a 5-harmonic excitation from the ideal plant predicts the TRUE
    model's torque (truth file parameters, same regressor) on the excitation within 2 %
    RMS on joints 2, 3 and 5: their base parameters are recovered. Coulomb friction in a
    plant under a PI velocity loop sticks for a few samples at each velocity reversal (the
    model's ``fc·sign(dq)`` cannot say what it is at ``dq = 0``), which the ideal preset
    keeps because it is the integration of the model's own friction, not an added effect:
    joint 1 (large Coulomb level, reversing under the whole arm's inertia) measured
    3.1 %, so 5 % there; the wrist roll joints 4 and 6 carry little inertial torque beside
    their friction: 15 % and 40 % (the kinematic simulator it replaced reached 2 % and
    10 % on them)."""
    from daq.traj.io import save_trajectory
    from ident.model.regressor import predict
    from ident.model.robot import load_robot
    from ident.pipeline import run
    from ident.result import parameter_vector
    from tests.daq.test_time_truth import _excitation

    save_trajectory(_excitation(), cell_dir / "excite.traj.json")
    cfg = load_config(cell_dir / "cell.toml", env={}, overrides={"cell.rate_hz": RATE})
    assert cfg.sim.preset == "ideal"  # the fixture's default
    out = tmp_path / "ideal.parquet"
    res = Recording(prepare(RecordRequest(config=cfg, traj="excite", out=out, sim=True,
                                          periods=2, rest_s=0.2))).run()
    assert res.stop_reason == "completed", res.stop_detail
    meta = _meta(out)
    assert meta["sim"]["preset"] == "ideal" and meta["sim"]["effects_on"] == []
    result = run(out, robot_urdf=cell_dir / "rh06.urdf", out_dir=tmp_path / "r",
                 methods=("wls",), progress=False, plots=False, phase="trajectory")
    truth = json.loads(truth_path(out).read_text())
    order = truth["parameter_order"]
    names = list(cfg.joint_names)
    p_true = np.array([truth["joints"][j][k] for j in names for k in order])
    p_wls = parameter_vector(result, "wls")
    robot = load_robot(cell_dir / "rh06.urdf", joints=names)
    t = np.linspace(0.3, 3.7, 600)
    q, dq, ddq = (np.asarray(x) for x in _excitation().sample(t))
    ref = predict(robot, p_true, q, dq, ddq)
    err = predict(robot, p_wls, q, dq, ddq) - ref
    rel = np.sqrt(np.mean(err**2, axis=0)) / np.sqrt(np.mean(ref**2, axis=0))
    assert np.all(rel[[1, 2, 4]] < 0.02), rel
    assert rel[0] < 0.05 and rel[3] < 0.15 and rel[5] < 0.4, rel


def test_sim_preset_flag_chooses_realistic_and_the_session_records_it(cell_dir: Path,
                                                                     tmp_path: Path,
                                                                     capsys) -> None:
    out = tmp_path / "r.parquet"
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"), "--sim",
                 "--sim-preset", "realistic", "--rate", "100", "--rest", "0.2", "--out",
                 str(out), "--no-progress"])
    assert code == 0, capsys.readouterr().err
    sim = _meta(out)["sim"]
    assert sim["preset"] == "realistic" and sim["effects_on"] == list(EFFECT_NAMES)
    assert sim["plant_rate_hz"] >= 2000.0 and sim["integrator"].startswith("Heun")
    assert set(sim["servo"]) >= {"kp_per_s", "vel_kp_nms_per_rad", "current_limit_a"}
    assert sim["effects"]["stribeck_ratio"] == 1.4
    truth = json.loads(truth_path(out).read_text())
    assert sim["truth"]["joints"] == truth["joints"]  # the session carries the truth it ran on
    # CAD error: the truth is 10-30 % away from the ideal preset's (true_params.toml)
    from drivers.sim.truth import TrueParameters, build_model

    cfg = load_config(cell_dir / "cell.toml", env={})
    model, _ = build_model(cfg.robot_urdf, list(cfg.joint_names))
    ideal = TrueParameters.from_toml(cell_dir / "true_params.toml", model,
                                     list(cfg.joint_names)).as_dict()
    ratio = np.array([truth["joints"][j]["m"] / ideal[j]["m"] for j in cfg.joint_names])
    assert np.all((np.abs(ratio - 1) > 0.099) & (np.abs(ratio - 1) < 0.301)), ratio


def test_an_unknown_preset_in_the_config_is_one_sentence_and_exit_2(cell_dir: Path,
                                                                   tmp_path: Path,
                                                                   capsys) -> None:
    toml = cell_dir / "cell.toml"
    text = toml.read_text()
    assert 'preset = "ideal"' in text
    toml.write_text(text.replace('preset = "ideal"', 'preset = "perfect"'))
    code = main(["record", "--traj", "short", "--config", str(toml), "--sim", "--out",
                 str(tmp_path / "x.parquet"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "sim.preset" in err and "Traceback" not in err
    assert not (tmp_path / "x.parquet").exists()
    # and the flag refuses a preset it does not know
    assert main(["record", "--traj", "short", "--sim", "--sim-preset", "perfect", "--out",
                 str(tmp_path / "y.parquet")]) == 2
    assert "perfect" in capsys.readouterr().err
