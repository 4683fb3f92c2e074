import numpy as np
import pytest

from drivers.cycle.guard import SetpointGuard
from drivers.errors import ConfigurationError, UnsafeSetpoint

DT = 0.005


def guard():
    g = SetpointGuard(q_min=[-1.0, -2.0], q_max=[1.0, 2.0], dq_max=[1.0, 2.0],
                      ddq_max=[10.0, 20.0], dt=DT)
    g.reset(np.zeros(2))
    return g


def test_smooth_trajectory_passes():
    g = guard()
    t = np.arange(400) * DT
    # amplitude 0.3, w = 2 -> |dq| <= 0.6, |ddq| <= 1.2; starts at rest (cos ramp)
    for tk in t:
        g.check(np.array([0.3 * (1 - np.cos(2 * tk)), -0.2 * (1 - np.cos(3 * tk))]))
    assert g.last is not None and g.last.shape == (2,)


@pytest.mark.parametrize(
    "q, what",
    [
        ([1.5, 0.0], "outside"),
        ([0.0, np.nan], "not a number"),
        ([1.2 * DT, 0.0], "rad/s"),
    ],
)
def test_refusals(q, what):
    g = guard()
    with pytest.raises(UnsafeSetpoint, match=what):
        g.check(np.array(q))
    # state unchanged: the last accepted setpoint is still the reset point
    np.testing.assert_array_equal(g.last, [0.0, 0.0])


def test_acceleration_limit():
    g = guard()
    # velocity 0.1 rad/s reached in one cycle: ddq = 0.1 / 0.005 = 20 > 10
    with pytest.raises(UnsafeSetpoint, match="accelerates") as e:
        g.check(np.array([0.1 * DT, 0.0]))
    assert e.value.joint == 0
    g.check(np.array([0.04 * DT, 0.0]))  # ddq = 8 < 10


def test_must_be_reset_and_shape_checked():
    g = SetpointGuard([-1], [1], [1], [1], DT)
    with pytest.raises(UnsafeSetpoint, match="reset"):
        g.check(np.array([0.0]))
    g.reset(np.array([0.0]))
    with pytest.raises(UnsafeSetpoint, match="shape"):
        g.check(np.zeros(3))


def test_bad_limits_refused():
    with pytest.raises(ConfigurationError):
        SetpointGuard([1.0], [-1.0], [1.0], [1.0], DT)
    with pytest.raises(ConfigurationError):
        SetpointGuard([-1.0], [1.0], [np.inf], [1.0], DT)
    with pytest.raises(ConfigurationError):
        SetpointGuard([-1.0], [1.0], [1.0], [1.0], 0.0)
