"""ident.model.regressor against pinocchio's rnea with armature and friction added by hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import ident.model.regressor
from ident.errors import ModelError
from ident.model.params import model_parameters
from ident.model.regressor import column_maps, predict, regressor, regressor_chunks
from ident.model.robot import RobotModel, load_robot

ARM4 = Path(__file__).resolve().parents[1] / "data" / "arm4_gripper.urdf"


def _states(robot: RobotModel, rng: np.random.Generator, n: int):
    q = rng.uniform(robot.q_min, robot.q_max, size=(n, robot.n))
    dq = rng.uniform(-1, 1, size=(n, robot.n)) * robot.dq_max
    ddq = rng.uniform(-3, 3, size=(n, robot.n)) * robot.dq_max
    return q, dq, ddq


def _oracle(robot: RobotModel, im, fc, fv, q, dq, ddq) -> np.ndarray:
    model = robot.model.copy()
    model.armature = np.asarray(im, dtype=float)  # rnea adds armature * ddq
    data = model.createData()
    tau = np.array([pin.rnea(model, data, q[k], dq[k], ddq[k]) for k in range(len(q))])
    return tau + fc * np.sign(dq) + fv * dq


CASES = [
    ("rh06", None, None),
    ("arm4-full", ARM4, None),
    ("arm4-gripper-locked", ARM4, ["a1", "a2", "a3", "a4"]),
    ("rh06-first3", None, ["joint1", "joint2", "joint3"]),
]


@pytest.mark.parametrize(("label", "urdf", "joints"), CASES, ids=[c[0] for c in CASES])
def test_regressor_times_parameters_is_rnea_plus_friction(label, urdf, joints) -> None:
    robot = load_robot(urdf, joints=joints, locked_q={"finger": 0.02} if joints and urdf else None)
    rng = np.random.default_rng(42)
    im = rng.uniform(0.01, 0.5, robot.n)
    fc = rng.uniform(0.1, 5.0, robot.n)
    fv = rng.uniform(0.1, 3.0, robot.n)
    q, dq, ddq = _states(robot, rng, 50)
    dq[3, 0] = 0.0  # sign(0) = 0
    y = regressor(robot, q, dq, ddq)
    assert y.shape == (50, robot.n, 13 * robot.n) and y.dtype == np.float64
    p = model_parameters(robot, im, fc, fv)
    np.testing.assert_allclose(y @ p, _oracle(robot, im, fc, fv, q, dq, ddq), rtol=0, atol=1e-9)
    assert y[3, 0, 11] == 0.0
    # friction/rotor columns sit on the joint's own row only
    for j in range(robot.n):
        other = np.delete(np.arange(robot.n), j)
        assert np.all(y[:, other, 13 * j + 10 :13 * j + 13] == 0.0)
        np.testing.assert_array_equal(y[:, j, 13 * j + 12], dq[:, j])


def test_parameter_columns_follow_names() -> None:
    """Each contract column equals pinocchio's column of the same name."""
    robot = load_robot(ARM4)
    rng = np.random.default_rng(7)
    q, dq, ddq = _states(robot, rng, 3)
    y = regressor(robot, q, dq, ddq)
    pin_names = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
    contract = ("m", "mx", "my", "mz", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")
    data = robot.model.createData()
    for k in range(3):
        ypin = pin.computeJointTorqueRegressor(robot.model, data, q[k], dq[k], ddq[k])
        for j in range(robot.n):
            for c, name in enumerate(contract):
                np.testing.assert_array_equal(y[k, :, 13 * j + c],
                                              ypin[:, 10 * j + pin_names.index(name)])
        dest, src = column_maps(robot.n)
        np.testing.assert_array_equal(y[k][:, dest], ypin[:, src])
        assert sorted(src.tolist()) == list(range(10 * robot.n))


def test_chunks_and_predict_agree(monkeypatch) -> None:
    robot = load_robot()
    rng = np.random.default_rng(5)
    q, dq, ddq = _states(robot, rng, 23)
    y = regressor(robot, q, dq, ddq)
    monkeypatch.setattr(ident.model.regressor, "BLOCK", 4)  # internal blocks not dividing N
    np.testing.assert_array_equal(regressor(robot, q, dq, ddq), y)
    monkeypatch.undo()
    parts = list(regressor_chunks(robot, q, dq, ddq, chunk=5))
    assert [r.start for r, _ in parts] == [0, 5, 10, 15, 20]
    np.testing.assert_array_equal(np.concatenate([b for _, b in parts]), y)
    p = rng.normal(size=78)
    np.testing.assert_allclose(predict(robot, p, q, dq, ddq, chunk=4), y @ p, atol=1e-12)
    assert regressor(robot, q[:0], dq[:0], ddq[:0]).shape == (0, 6, 78)


def test_shape_errors() -> None:
    robot = load_robot()
    z = np.zeros((4, 6))
    with pytest.raises(ModelError, match=r"shape \(N, 6\)"):
        regressor(robot, np.zeros((4, 5)), z, z)
    with pytest.raises(ModelError, match="differ in length"):
        regressor(robot, z, z, np.zeros((3, 6)))
    with pytest.raises(ModelError, match="78 parameters"):
        predict(robot, np.zeros(77), z, z, z)


def test_progress_bar_on_stderr_only_when_asked(capsys) -> None:
    robot = load_robot()
    q, dq, ddq = _states(robot, np.random.default_rng(1), 10)
    regressor(robot, q, dq, ddq)
    assert capsys.readouterr().err == ""
    regressor(robot, q, dq, ddq, progress=True)
    captured = capsys.readouterr()
    assert captured.out == "" and "regressor" in captured.err
