import numpy as np
import pytest

from drivers.drive.torque import (
    current_raw_to_amps,
    current_to_torque,
    reconcile_rated,
    torque_raw_to_torque,
)
from drivers.errors import ConfigurationError
from drivers.spec import JointSpec
from ident.errors import InputError


def spec(**kw):
    base = dict(name="j2", node_id=2, gear_ratio=12.0, kt_nm_per_a=1.33, counts_per_rev=131072,
                efficiency=0.9, direction=-1, rated_torque_nm=10.0, rated_current_a=7.5)
    base.update(kw)
    return JointSpec(**base)


def test_current_path():
    s = spec()
    i = current_raw_to_amps(np.array([1000, -500, 0]), 7.5)
    np.testing.assert_allclose(i, [7.5, -3.75, 0.0])
    np.testing.assert_allclose(current_to_torque(i, s), -12 * 0.9 * 1.33 * i)
    assert current_to_torque(1.0, s) == pytest.approx(-12 * 0.9 * 1.33)


def test_torque_path():
    s = spec()
    raw = np.array([1000, 250, -40])
    np.testing.assert_allclose(torque_raw_to_torque(raw, s), -12 * 0.9 * 10.0 * raw / 1000)
    # rated torque at rated current: both paths agree when Kt * I_rated == T_rated
    s2 = spec(kt_nm_per_a=10.0 / 7.5, direction=1, efficiency=1.0)
    assert torque_raw_to_torque(1000, s2) == pytest.approx(
        current_to_torque(current_raw_to_amps(1000, 7.5), s2))


def test_torque_path_needs_rated_torque():
    with pytest.raises(ConfigurationError):
        torque_raw_to_torque(10, spec(rated_torque_nm=None))


def test_rated_values_checked_against_config():
    s = spec()
    ok = reconcile_rated(s, 7700, 9600)  # within 5 %
    assert ok.rated_current_a == 7.5 and ok.rated_torque_nm == 10.0
    with pytest.raises(ConfigurationError, match="rated current") as e:
        reconcile_rated(s, 3000, 10000)
    assert isinstance(e.value, InputError) and e.value.node_id == 2
    with pytest.raises(ConfigurationError, match="rated torque"):
        reconcile_rated(s, 7500, 310)


def test_rated_values_filled_from_drive():
    s = spec(rated_current_a=None, rated_torque_nm=None)
    r = reconcile_rated(s, 3000, 310)
    assert r.rated_current_a == pytest.approx(3.0) and r.rated_torque_nm == pytest.approx(0.31)
    assert reconcile_rated(s, None, None).rated_current_a is None
