"""drivers.cycle.checks.following_error and drivers.drive.torque.clip_limit on their own (the cell
tests reach them only through a running loop)."""

from __future__ import annotations

from drivers.cycle.checks import following_error
from drivers.drive.torque import clip_limit
from drivers.spec import JointSpec

JOINT = JointSpec(name="j2", node_id=2, gear_ratio=12.0, kt_nm_per_a=2.0, counts_per_rev=131072,
                  rated_torque_nm=10.0, rated_current_a=5.0, following_error_rad=0.05)


def test_following_error_takes_the_nearer_of_this_and_the_last_command() -> None:
    assert following_error(JOINT, 1.0, 1.06, None, 0x1237) is not None  # 0.06 rad > 0.05
    assert following_error(JOINT, 1.0, 1.06, 1.02, 0x1237) is None  # 0.02 from the last one
    err = following_error(JOINT, 1.0, 1.2, 1.1, 0x1237)
    assert err is not None and err.node_id == 2 and abs(err.error_rad - 0.1) < 1e-12


def test_following_error_reports_statusword_bit_13_within_the_window() -> None:
    err = following_error(JOINT, 1.0, 1.0, None, 0x1237 | 1 << 13)
    assert err is not None and "bit 13" in str(err)


def test_clip_limit_from_the_drive_maxima_else_integer16() -> None:
    assert clip_limit(JOINT, "torque", max_torque=3000) == 3000
    assert clip_limit(JOINT, "torque") == 32767
    assert clip_limit(JOINT, "current", max_torque=3000, max_current=2500) == 2500
    # no 0x6073: 0x6072 through Kt and the rated values (3000 ‰ of 10 N·m = 30 N·m = 15 A)
    assert clip_limit(JOINT, "current", max_torque=3000) == 3000 * 10.0 // (2.0 * 5.0)
    assert clip_limit(JOINT, "current", max_torque=40000) == 32767
