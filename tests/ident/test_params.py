"""ident.model.params: the contract order against pinocchio's, by name, both ways."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from ident.errors import ModelError
from ident.model.params import (
    N_PARAMS,
    PARAM_NAMES,
    contract_to_pin,
    full_names,
    model_parameters,
    pin_to_contract,
)
from ident.model.robot import load_robot


def _random_inertia(rng: np.random.Generator) -> pin.Inertia:
    a = rng.normal(size=(3, 3))
    rot = np.linalg.qr(a)[0]
    diag = rng.uniform(0.01, 0.1, size=3)
    return pin.Inertia(rng.uniform(0.5, 5.0), rng.normal(size=3) * 0.2, rot @ np.diag(diag) @ rot.T)


def test_names_and_size() -> None:
    assert len(PARAM_NAMES) == N_PARAMS == 13
    assert PARAM_NAMES[:10] == ("m", "mx", "my", "mz", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")
    assert full_names(["a", "b"])[:2] == ["a.m", "a.mx"]
    assert full_names(["a", "b"])[13 + 12] == "b.fv"
    assert len(full_names(["a", "b", "c"])) == 39


def test_conversion_matches_pinocchio_by_name() -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        inertia = _random_inertia(rng)
        dyn = inertia.toDynamicParameters()
        p = pin_to_contract(dyn)
        m = inertia.mass
        mc = m * inertia.lever
        # inertia about the frame origin (not the CoM): parallel axis theorem by hand
        c = inertia.lever
        i_o = inertia.inertia + m * (c @ c * np.eye(3) - np.outer(c, c))
        expect = {
            "m": m, "mx": mc[0], "my": mc[1], "mz": mc[2],
            "Ixx": i_o[0, 0], "Iyy": i_o[1, 1], "Izz": i_o[2, 2],
            "Ixy": i_o[0, 1], "Ixz": i_o[0, 2], "Iyz": i_o[1, 2],
        }  # fmt: skip
        for k, name in enumerate(PARAM_NAMES[:10]):
            assert p[k] == pytest.approx(expect[name], abs=1e-12), name
        np.testing.assert_array_equal(contract_to_pin(p), dyn)


def test_round_trip_stacked() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(4, 3, 10))
    np.testing.assert_array_equal(contract_to_pin(pin_to_contract(x)), x)
    np.testing.assert_array_equal(pin_to_contract(contract_to_pin(x)), x)
    assert not np.array_equal(pin_to_contract(x), x)  # really a permutation
    with pytest.raises(ValueError):
        pin_to_contract(np.zeros(13))


def test_model_parameters() -> None:
    robot = load_robot()
    im = np.arange(6) * 0.1
    p = model_parameters(robot, im=im, fc=np.ones(6), fv=2 * np.ones(6)).reshape(6, 13)
    assert p[0, 0] == 38.0 and p[5, 0] == 3.0
    np.testing.assert_array_equal(p[:, 10], im)
    np.testing.assert_array_equal(p[:, 11], 1.0)
    np.testing.assert_array_equal(p[:, 12], 2.0)
    link2 = robot.model.inertias[2]
    assert p[1, 1] == pytest.approx(link2.mass * link2.lever[0])
    np.testing.assert_array_equal(model_parameters(robot).reshape(6, 13)[:, 10:], 0.0)
    with pytest.raises(ModelError, match="fc needs 6"):
        model_parameters(robot, fc=np.ones(5))
