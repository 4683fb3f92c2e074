"""ident.model.robot: loading, reduction (locked joints), limits, errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ident.errors import InputError, ModelError
from ident.model.robot import DEFAULT_URDF, load_robot

DATA = Path(__file__).resolve().parents[1] / "data"
ARM4 = DATA / "arm4_gripper.urdf"


def test_default_is_rh06_fixture() -> None:
    assert DEFAULT_URDF.is_file()
    robot = load_robot()
    assert robot.urdf_path == DEFAULT_URDF.resolve()
    assert robot.name == "rh06"
    assert robot.joint_names == tuple(f"joint{i}" for i in range(1, 7))
    assert robot.n == 6 and robot.model.nq == 6 and robot.model.nv == 6
    assert robot.urdf_sha256 == hashlib.sha256(DEFAULT_URDF.read_bytes()).hexdigest()
    assert robot.tcp_frame == "tcp"
    # paper Table 1 via the URDF: joint 2 in [-170, -10] deg, joint 6 velocity 650 deg/s
    assert robot.q_min[1] == pytest.approx(np.deg2rad(-170.0), abs=1e-6)
    assert robot.q_max[1] == pytest.approx(np.deg2rad(-10.0), abs=1e-6)
    assert robot.dq_max[5] == pytest.approx(np.deg2rad(650.0), abs=1e-5)
    assert not robot.q_min.flags.writeable


def test_locking_merges_the_locked_links() -> None:
    full = load_robot(ARM4)
    assert full.joint_names == ("a1", "a2", "a3", "a4", "finger")
    assert full.tcp_frame == "tool0"
    robot = load_robot(ARM4, joints=["a1", "a2", "a3", "a4"], locked_q={"finger": 0.03})
    assert robot.n == 4 and robot.locked == (("finger", 0.03),)
    # the last link carries the finger: total mass kept
    assert robot.model.inertias[4].mass == pytest.approx(0.8 + 0.3)
    # static torques of the reduced model equal those of the full model at the locked value
    rng = np.random.default_rng(3)
    q4 = rng.uniform(robot.q_min, robot.q_max)
    tau_red = pin.rnea(robot.model, robot.model.createData(), q4, np.zeros(4), np.zeros(4))
    qf = np.append(q4, 0.03)
    tau_full = pin.rnea(full.model, full.model.createData(), qf, np.zeros(5), np.zeros(5))
    np.testing.assert_allclose(tau_red, tau_full[:4], atol=1e-10)


def test_default_lock_is_zero_clipped_into_limits() -> None:
    robot = load_robot(DEFAULT_URDF, joints=["joint1"])
    locked = dict(robot.locked)
    assert locked["joint3"] == 0.0
    assert locked["joint2"] == pytest.approx(-0.174533)  # 0 is outside [-170, -10] deg


def _write(tmp_path: Path, text: str, name: str = "r.urdf") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="not found"):
        load_robot(tmp_path / "nope.urdf")


def test_bad_xml_is_model_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match=r"bad\.urdf"):
        load_robot(_write(tmp_path, "<robot name='x'><link", "bad.urdf"))
    assert issubclass(ModelError, InputError)


def test_unknown_joint() -> None:
    with pytest.raises(ModelError, match="unknown joint"):
        load_robot(joints=["joint1", "elbow"])


def test_joint_order_and_duplicates() -> None:
    with pytest.raises(ModelError, match="kinematic order"):
        load_robot(joints=["joint2", "joint1"])
    with pytest.raises(ModelError, match="twice"):
        load_robot(joints=["joint1", "joint1"])


def test_locked_q_must_name_a_locked_joint() -> None:
    with pytest.raises(ModelError, match="locked_q"):
        load_robot(joints=["joint1", "joint2"], locked_q={"joint1": 0.1})


CONT = """<?xml version="1.0"?>
<robot name="cont">
  <link name="b"/>
  <joint name="j1" type="revolute"><parent link="b"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
  <link name="l1"><inertial><mass value="1"/><origin xyz="0.1 0 0"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.3 0 0"/><axis xyz="1 0 0"/></joint>
  <link name="l2"><inertial><mass value="1"/><origin xyz="0 0.1 0"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
</robot>
"""


def test_continuous_joint_rejected_but_lockable(tmp_path: Path) -> None:
    path = _write(tmp_path, CONT)
    with pytest.raises(ModelError, match="continuous"):
        load_robot(path)
    robot = load_robot(path, joints=["j1"], locked_q={"j2": np.pi / 2})
    assert robot.n == 1 and robot.locked == (("j2", np.pi / 2),)
    # locked at 90 deg about x: the l2 CoM offset (0, 0.1, 0) turns to (0, 0, 0.1)
    c = robot.model.inertias[1].lever
    m = robot.model.inertias[1].mass
    np.testing.assert_allclose(c * m, [0.1 + 0.3, 0.0, 0.1], atol=1e-12)


def test_missing_limits_rejected(tmp_path: Path) -> None:
    text = CONT.replace('velocity="1"', 'velocity="0"')
    with pytest.raises(ModelError, match="velocity limit"):
        load_robot(_write(tmp_path, text), joints=["j1"])
