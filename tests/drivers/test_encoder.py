import math

import numpy as np
import pytest

from drivers.drive.encoder import EncoderUnwrapper, to_int32


def test_unwrap_across_positive_wrap():
    enc = EncoderUnwrapper(counts_per_rev=131072, gear_ratio=12.0)
    assert enc.update(2**31 - 100) == 2**31 - 100
    # next reading wrapped to the negative end: +200 counts of real motion
    assert enc.update(-(2**31) + 100) == 2**31 + 100
    assert enc.update(-(2**31) + 5000) == 2**31 + 5000


def test_unwrap_across_negative_wrap():
    enc = EncoderUnwrapper(counts_per_rev=4096, gear_ratio=1.0)
    enc.update(-(2**31) + 10)
    assert enc.update(2**31 - 10) == -(2**31) - 10
    # accepts the unsigned view of the same 32-bit pattern
    assert enc.update((2**32) - (2**31) - 30) == -(2**31) - 30


def test_unwrap_many_turns_matches_true_count():
    rng = np.random.default_rng(3)
    enc = EncoderUnwrapper(counts_per_rev=131072, gear_ratio=50.0)
    true = 0
    enc.update(0)
    for step in rng.integers(-(2**30), 2**30, size=200):
        true += int(step)
        assert enc.update(to_int32(true)) == true
    assert abs(true) > 0


@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("offset", [0, 123456, -98765])
def test_counts_rad_round_trip(direction, offset):
    enc = EncoderUnwrapper(131072, 12.0, direction=direction, offset_counts=offset)
    rng = np.random.default_rng(7)
    q = rng.uniform(-3.0, 3.0, size=50)
    counts = enc.from_joint(q)
    assert counts.dtype == np.int64
    # rounding to one count: error below half a count in radians
    assert np.max(np.abs(enc.to_joint(counts) - q)) <= 0.5 / enc.counts_per_rad + 1e-15
    # one joint revolution is counts_per_rev * gear_ratio counts in the motor sense
    assert enc.from_joint(2 * math.pi) - enc.from_joint(0.0) == direction * 131072 * 12
    assert enc.to_joint(offset) == 0.0


def test_direction_flips_sign():
    a = EncoderUnwrapper(1000, 10.0, direction=1)
    b = EncoderUnwrapper(1000, 10.0, direction=-1)
    assert a.to_joint(500) == pytest.approx(-b.to_joint(500))
    assert a.to_joint(10000) == pytest.approx(2 * math.pi)


def test_target_raw_wraps_into_int32():
    enc = EncoderUnwrapper(131072, 12.0)
    big = (2**31 + 1000) / enc.counts_per_rad
    assert enc.target_raw(big) == to_int32(2**31 + 1000) < 0


def test_rejects_bad_parameters():
    with pytest.raises(ValueError):
        EncoderUnwrapper(0, 1.0)
    with pytest.raises(ValueError):
        EncoderUnwrapper(100, 1.0, direction=2)
