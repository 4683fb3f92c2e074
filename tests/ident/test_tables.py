"""ident.kit.tables.format_table: the one table formatter (ident show, the report, daq's
limit table)."""

from __future__ import annotations

import numpy as np

from ident.kit.tables import format_table


def test_plain_pads_to_the_widest_cell_numbers_right_text_left() -> None:
    out = format_table(["joint", "rms"], [["j1", 0.5], ["joint_two", 12.25], ["j3", None]])
    assert out.splitlines() == [
        "joint        rms",
        "---------  -----",
        "j1           0.5",
        "joint_two  12.25",
        "j3             -",
    ]


def test_plain_floats_four_digits_then_exponent_from_1e5() -> None:
    out = format_table(["a", "b"], [[1.23456, 123456.0], [99999.0, -2.5e-7]])
    assert out.splitlines()[2:] == ["1.235  1.235e+05", "1e+05   -2.5e-07"]


def test_mixed_column_is_text_and_trailing_blanks_are_cut() -> None:
    out = format_table(["x", "note"], [[1, ""], ["two", ""]])
    assert out.splitlines() == ["x    note", "---  ----", "1", "two"]


def test_no_rows_gives_header_and_rule() -> None:
    assert format_table(["a", "bb"], []) == "a  bb\n-  --"


def test_markdown_escapes_pipes_and_keeps_four_digits() -> None:
    out = format_table(["name", "value"], [["a|b", 123456.0], ["c", None]], markdown=True)
    assert out.splitlines() == [
        "| name | value |",
        "|---|---|",
        "| a\\|b | 1.235e+05 |",
        "| c | - |",
    ]


def test_float_format_for_every_float() -> None:
    out = format_table(["j", "deg"], [["j1", float(np.float64(12.345))], ["j2", float("nan")]],
                       float_format="{:.1f}")
    assert out.splitlines()[2:] == ["j1  12.3", "j2   nan"]


def test_daq_limit_table_goes_through_it() -> None:
    from daq.limits import JointLimits, check_trajectory
    from daq.traj.quintic import PointToPoint

    lim = JointLimits(("j1", "joint_two"), q_min=np.radians([-90.0, -10.0]),
                      q_max=np.radians([90.0, 170.0]), dq_max=np.radians([100.0, 100.0]),
                      ddq_max=np.radians([200.0, 200.0]))
    move = PointToPoint(np.radians([0.0, 80.0]), np.radians([45.0, 80.0]), 2.0)
    lines = check_trajectory(move, lim).table().splitlines()
    assert lines[0].split() == ["joint", "q", "min°", "q", "max°", "pos", "%", "|dq|°/s",
                                "vel", "%", "|ddq|°/s²", "acc", "%"]
    assert set(lines[1]) == {"-", " "}
    assert lines[2].split() == ["j1", "0.0", "45.0", "50.0", "42.2", "57.8", "65.0", "67.5"]
    assert lines[3].startswith("joint_two") and lines[3].endswith("100.0")
    assert len({len(x) for x in lines[:4]}) == 1  # right-aligned to one width
    assert lines[4] == "worst: j1 position 50.0% left (required 0.0%): OK"
