"""ident.model.base: base parameters reproduce the full model on fresh samples; rank is stable."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ident.model.base import compute_base, random_states
from ident.model.params import full_names
from ident.model.regressor import regressor
from ident.model.robot import load_robot

ARM4 = Path(__file__).resolve().parents[1] / "data" / "arm4_gripper.urdf"
ROBOTS = {
    "rh06": (None, None),
    "arm4": (ARM4, None),
    "arm4-locked": (ARM4, ["a1", "a2", "a3", "a4"]),
}


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def robot_base(request):
    urdf, joints = ROBOTS[request.param]
    robot = load_robot(urdf, joints=joints)
    return robot, compute_base(robot)


def _fresh(robot, seed=123, n=80):
    rng = np.random.default_rng(seed)
    return regressor(robot, *random_states(robot, rng, n))


def test_base_reproduces_full_on_fresh_samples(robot_base) -> None:
    robot, base = robot_base
    y = _fresh(robot)
    rng = np.random.default_rng(9)
    p = rng.normal(size=base.n_full)
    beta = rng.normal(size=base.rank)
    scale = np.abs(y @ p).max()
    np.testing.assert_allclose(base.reduce(y) @ base.from_full(p), y @ p, atol=1e-9 * scale)
    np.testing.assert_allclose(y @ base.to_full(beta), base.reduce(y) @ beta, atol=1e-12)
    np.testing.assert_allclose(base.from_full(base.to_full(beta)), beta, atol=1e-12)
    # the base regressor has full column rank
    yb = base.reduce(y).reshape(-1, base.rank)
    assert np.linalg.matrix_rank(yb) == base.rank


def test_structure(robot_base) -> None:
    robot, base = robot_base
    assert base.n_full == 13 * robot.n
    assert len(base.names) == base.rank == len(base.independent)
    assert np.all(np.diff(base.independent) > 0)
    np.testing.assert_array_equal(base.beta_map[:, base.independent], np.eye(base.rank))
    assert np.all(base.beta_map[:, base.dropped] == 0.0)
    # dropped columns are really zero (to rounding) on fresh data
    fresh = _fresh(robot, seed=5, n=20)
    assert np.abs(fresh[..., base.dropped]).max(initial=0.0) < 1e-12 * np.abs(fresh).max()
    names = full_names(robot.joint_names)
    for i, c in enumerate(base.independent):
        assert base.names[i].startswith(names[c])
    # friction is always identifiable on its own
    for j in robot.joint_names:
        assert f"{j}.fc" in base.names and f"{j}.fv" in base.names
    assert not base.beta_map.flags.writeable


@pytest.mark.parametrize(("seed", "n_samples"), [(1, 60), (2, 200), (7, 500)])
def test_rank_and_columns_stable(robot_base, seed, n_samples) -> None:
    robot, base = robot_base
    other = compute_base(robot, seed=seed, n_samples=n_samples)
    assert other.rank == base.rank
    np.testing.assert_array_equal(other.independent, base.independent)
    np.testing.assert_allclose(other.beta_map, base.beta_map, atol=1e-9)
    assert other.names == base.names


def test_rh06_known_regroupings() -> None:
    base = compute_base(load_robot())
    assert base.rank == 52
    # joint 1 turns about z: its rotor inertia is regrouped with its own Izz
    assert base.names[0].startswith("joint1.Izz + joint1.Im")
    # the upper arm (0.59 m) carries the masses beyond it in its first moment
    k = base.names.index(next(n for n in base.names if n.startswith("joint2.mx")))
    assert "0.59*joint3.m" in base.names[k]
    assert base.names.count("joint6.fc") == 1


def test_shapes_checked() -> None:
    base = compute_base(load_robot())
    with pytest.raises(ValueError):
        base.reduce(np.zeros((3, 77)))
    with pytest.raises(ValueError):
        base.to_full(np.zeros(base.rank + 1))
    with pytest.raises(ValueError):
        compute_base(load_robot(), n_samples=3)
