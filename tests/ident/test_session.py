"""ident.session.files: the dynid.session/1 rules, each bad input through ``ident run`` (exit 2)."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ident.cli import main
from ident.errors import SessionError
from ident.model.robot import load_robot
from ident.session.files import SESSION_FORMAT, read_session, write_session
from tests.ident import simdata


@pytest.fixture(scope="module")
def sim() -> simdata.SimRobot:
    return simdata.sim_robot()


@pytest.fixture(scope="module")
def good(sim: simdata.SimRobot) -> tuple[pd.DataFrame, dict]:
    traj = simdata.fourier(sim, seed=3)
    t = simdata.sample_times(6.0, 100.0)
    frame, _ = simdata.make_frame(sim, traj, t, with_dq=True)
    return frame, simdata.meta_for(sim, traj, 100.0)


def _meta_bytes(meta: dict) -> dict[bytes, bytes]:
    return {b"dynid": json.dumps(meta).encode()}


def test_round_trip_keeps_data_and_metadata(tmp_path: Path, good, sim) -> None:
    frame, meta = good
    frame = frame.assign(cycle=np.arange(len(frame), dtype=np.int64), extra_col=1.5)
    path = tmp_path / "s.parquet"
    write_session(path, frame, meta)
    s = read_session(path, load_robot())
    assert s.joint_names == sim.joint_names
    np.testing.assert_array_equal(s.t, frame["t"].to_numpy())
    np.testing.assert_array_equal(s.q[:, 2], frame["q3"].to_numpy())
    np.testing.assert_array_equal(s.tau[:, 5], frame["tau6"].to_numpy())
    assert s.dq is not None and np.array_equal(s.dq[:, 0], frame["dq1"].to_numpy())
    assert s.meta["format"] == SESSION_FORMAT and s.meta["rate_hz"] == 100.0
    assert len(s.sha256) == 64 and s.notes == []
    assert not list(tmp_path.glob(".*.tmp"))  # the temporary file was renamed away


def test_invalid_rows_may_hold_nan(tmp_path: Path, good) -> None:
    frame, meta = good
    frame = frame.copy()
    frame.loc[10:12, "q2"] = np.nan
    frame.loc[10:12, "tau4"] = np.nan
    frame.loc[10:12, "valid"] = False
    path = tmp_path / "s.parquet"
    write_session(path, frame, meta)
    s = read_session(path, load_robot())
    assert s.valid.sum() == len(frame) - 3
    assert any("not valid" in n for n in s.notes)


def test_missing_metadata_maps_model_order_and_says_so(tmp_path: Path, good) -> None:
    frame, _ = good
    path = simdata.write_raw(tmp_path / "nometa.parquet", frame, None)
    s = read_session(path, load_robot())
    assert s.joint_names == load_robot().joint_names
    assert any("no 'dynid' metadata" in n and "model order" in n for n in s.notes)


def test_metadata_joint_order_is_mapped_by_name(tmp_path: Path, good) -> None:
    frame, meta = good
    # columns 1 and 2 hold joint2 and joint1: the reader must swap them back
    swapped = frame.rename(columns={"q1": "q2", "q2": "q1", "tau1": "tau2", "tau2": "tau1",
                                    "dq1": "dq2", "dq2": "dq1"})
    meta2 = dict(meta, joints=[meta["joints"][1], meta["joints"][0], *meta["joints"][2:]])
    path = simdata.write_raw(tmp_path / "sw.parquet", swapped, _meta_bytes(meta2))
    s = read_session(path, load_robot())
    np.testing.assert_array_equal(s.q[:, 0], frame["q1"].to_numpy())
    np.testing.assert_array_equal(s.tau[:, 1], frame["tau2"].to_numpy())


def test_write_session_refuses_bad_data_and_leaves_nothing(tmp_path: Path, good) -> None:
    frame, meta = good
    path = tmp_path / "s.parquet"
    with pytest.raises(SessionError, match="tau2"):
        write_session(path, frame.drop(columns=["tau2"]), meta)
    bad = frame.copy()
    bad.loc[5, "t"] = bad.loc[4, "t"]
    with pytest.raises(SessionError, match="strictly increasing"):
        write_session(path, bad, meta)
    assert list(tmp_path.iterdir()) == []


# --- every contract rule, through the CLI -------------------------------------------------


def _not_parquet(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    p = tmp / "bad.parquet"
    p.write_text("t,q1\n0,0\n")
    return p


def _bad_json(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    return simdata.write_raw(tmp / "bad.parquet", frame, {b"dynid": b"{not json"})


def _bad_format(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    return simdata.write_raw(tmp / "bad.parquet", frame,
                             _meta_bytes(dict(meta, format="dynid.session/0")))


def _missing_column(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    return simdata.write_raw(tmp / "bad.parquet", frame.drop(columns=["tau3"]), _meta_bytes(meta))


def _not_numeric(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    f = frame.assign(q2=frame["q2"].map(lambda x: f"{x:.4f}"))
    return simdata.write_raw(tmp / "bad.parquet", f, _meta_bytes(meta))


def _nan_in_valid_row(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    f = frame.copy()
    f.loc[17, "tau5"] = np.inf
    return simdata.write_raw(tmp / "bad.parquet", f, _meta_bytes(meta))


def _t_not_increasing(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    f = frame.copy()
    f.loc[40, "t"] = f.loc[38, "t"]
    return simdata.write_raw(tmp / "bad.parquet", f, _meta_bytes(meta))


def _joint_count(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    f = frame.assign(q7=0.0, tau7=0.0)
    joints = [*meta["joints"], {"name": "joint7"}]
    return simdata.write_raw(tmp / "bad.parquet", f, _meta_bytes(dict(meta, joints=joints)))


def _joint_count_no_meta(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    f = frame.drop(columns=["q6", "tau6", "dq6"])
    return simdata.write_raw(tmp / "bad.parquet", f, None)


def _degrees(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    f = frame.copy()
    f["q2"] = np.degrees(f["q2"])
    return simdata.write_raw(tmp / "bad.parquet", f, _meta_bytes(meta))


def _too_few(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    return simdata.write_raw(tmp / "bad.parquet", frame.iloc[:40], _meta_bytes(meta))


def _unknown_joint(tmp: Path, frame: pd.DataFrame, meta: dict) -> Path:
    joints = [*meta["joints"][:5], {"name": "elbow_roll"}]
    return simdata.write_raw(tmp / "bad.parquet", frame, _meta_bytes(dict(meta, joints=joints)))


CASES: dict[str, tuple[Callable[[Path, pd.DataFrame, dict], Path], str]] = {
    "not-parquet": (_not_parquet, "not a Parquet file"),
    "metadata-not-json": (_bad_json, "not valid JSON"),
    "wrong-format": (_bad_format, "dynid.session/0"),
    "missing-column": (_missing_column, "tau3"),
    "not-numeric": (_not_numeric, "q2"),
    "nan-in-valid-row": (_nan_in_valid_row, "tau5 row 17"),
    "t-not-increasing": (_t_not_increasing, "row 40"),
    "joint-count": (_joint_count, "7 joints"),
    "joint-count-no-metadata": (_joint_count_no_meta, "5 joint position columns"),
    "degrees": (_degrees, "q2 row"),
    "too-few-samples": (_too_few, "too few"),
    "unknown-joint": (_unknown_joint, "elbow_roll"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_session_exit_2_one_sentence(case: str, tmp_path: Path, good, capsys) -> None:
    make, fragment = CASES[case]
    frame, meta = good
    path = make(tmp_path, frame, meta)
    before = path.read_bytes()
    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out), "--methods", "ols", "--no-plots",
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0] and fragment in lines[0]
    assert "Traceback" not in err
    assert path.read_bytes() == before  # the input is never touched
    assert not (out / "result.json").exists()


def test_degrees_message_names_joint_and_value_in_degrees(tmp_path: Path, good) -> None:
    frame, meta = good
    path = _degrees(tmp_path, frame, meta)
    with pytest.raises(SessionError) as info:
        read_session(path, load_robot())
    msg = str(info.value)
    row = int(re.search(r"row (\d+)", msg).group(1))  # type: ignore[union-attr]
    stored = np.degrees(frame["q2"].to_numpy())[row]  # the file holds degrees
    assert "joint2" in msg and "radians" in msg
    assert f"{math.degrees(stored):.2f}°" in msg  # read as radians, reported in degrees


def test_joint_count_against_a_given_model(tmp_path: Path, good) -> None:
    frame, meta = good
    f = frame.drop(columns=["q6", "tau6", "dq6"])
    path = simdata.write_raw(tmp_path / "five.parquet", f,
                             _meta_bytes(dict(meta, joints=meta["joints"][:5])))
    with pytest.raises(SessionError, match=r"5 joints .* has 6"):
        read_session(path, load_robot())
    # without a model the five named joints are identified and joint6 is locked
    s = read_session(path)
    assert s.joint_names == ("joint1", "joint2", "joint3", "joint4", "joint5")


def test_missing_file_exit_2(tmp_path: Path, capsys) -> None:
    code = main(["run", str(tmp_path / "nope.parquet"), "--out", str(tmp_path / "o"),
                 "--methods", "ols", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "nope.parquet" in err and len(err.strip().splitlines()) == 1


def test_joint_names_given_for_a_file_without_metadata(tmp_path: Path, good) -> None:
    frame, _ = good
    f = frame.drop(columns=["q6", "tau6", "dq6"])
    path = simdata.write_raw(tmp_path / "foreign.parquet", f, None)
    names = ["joint1", "joint2", "joint3", "joint4", "joint5"]
    s = read_session(path, joints=names)
    assert s.joint_names == tuple(names) and s.notes == []
    np.testing.assert_array_equal(s.q[:, 4], f["q5"].to_numpy())


def test_prismatic_joint_limit_message_is_in_metres(tmp_path: Path) -> None:
    urdf = Path(__file__).resolve().parents[1] / "data" / "arm4_gripper.urdf"
    arm = ["a1", "a2", "a3", "a4"]
    sim = simdata.sim_robot(urdf, joints=arm)
    traj = simdata.fourier(sim, 2)
    frame, _ = simdata.make_frame(sim, traj, simdata.sample_times(5.0, 100.0))
    frame["q3"] = frame["q3"] * 1000.0  # millimetres
    path = tmp_path / "mm.parquet"
    write_session(path, frame, simdata.meta_for(sim))
    with pytest.raises(SessionError, match=r"column q3 row \d+ holds .* m for a3.*metres"):
        read_session(path, load_robot(urdf, joints=arm))


def test_phase_filter_keeps_only_that_phase(tmp_path: Path, good) -> None:
    frame, meta = good
    phase = np.where(frame["t"] < 2.0, "approach", "trajectory")
    path = tmp_path / "ph.parquet"
    write_session(path, frame.assign(phase=phase), meta)
    everything = read_session(path, load_robot())
    assert everything.valid.all()  # the contract: unknown columns are ignored by default
    s = read_session(path, load_robot(), phase="trajectory")
    np.testing.assert_array_equal(s.valid, frame["t"].to_numpy() >= 2.0)
    assert any("phase 'trajectory'" in n for n in s.notes)
    with pytest.raises(SessionError, match="no row has phase 'rest'"):
        read_session(path, load_robot(), phase="rest")
    with pytest.raises(SessionError, match="no phase column"):
        read_session(simdata.write_raw(tmp_path / "np.parquet", frame, _meta_bytes(meta)),
                     load_robot(), phase="trajectory")


# --- streaming: the same rules one row group at a time ------------------------------------


def _small_groups(tmp: Path, frame: pd.DataFrame, meta: dict, rows: int = 97) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = table.replace_schema_metadata(_meta_bytes(meta))
    path = tmp / "groups.parquet"
    pq.write_table(table, path, row_group_size=rows)
    assert pq.ParquetFile(path).metadata.num_row_groups > 5
    return path


def test_streamed_file_equals_the_whole_arrays(tmp_path: Path, good) -> None:
    from ident.session.stream import open_session

    frame, meta = good
    frame = frame.copy()
    frame.loc[300:310, "valid"] = False
    frame.loc[300:310, "q4"] = np.nan
    phase = np.where(frame["t"] < 1.0, "approach", "trajectory")
    path = _small_groups(tmp_path, frame.assign(phase=phase), meta)
    whole = read_session(path, load_robot(), phase="trajectory")
    src = open_session(path, load_robot(), phase="trajectory")
    assert (src.samples, src.valid_samples) == (whole.samples, int(whole.valid.sum()))
    assert src.notes == whole.notes and src.sha256 == whole.sha256
    assert src.duration_s == whole.duration_s and src.has_dq
    for data in (True, False):
        got = list(src.batches(data=data))
        np.testing.assert_array_equal(np.concatenate([b.t for b in got]), whole.t)
        np.testing.assert_array_equal(np.concatenate([b.valid for b in got]), whole.valid)
        assert [b.start for b in got] == sorted({b.start for b in got})
        if data:
            for key in ("q", "tau", "dq"):
                np.testing.assert_array_equal(np.concatenate([getattr(b, key) for b in got]),
                                              getattr(whole, key))
        else:
            assert all(b.q is None and b.tau is None for b in got)


@pytest.mark.parametrize(("row", "edit", "fragment"), [
    (194, "t", "column t is not strictly increasing at row 194"),  # first row of a group
    (400, "tau5", "column tau5 row 400 holds inf"),
    (401, "q2", "column q2 row 401 holds"),
    (402, "t", "column t row 402 holds nan"),
])
def test_rules_name_the_file_row_in_later_row_groups(tmp_path: Path, good, row: int, edit: str,
                                                     fragment: str) -> None:
    frame, meta = good
    f = frame.copy()
    if edit == "t" and "increasing" in fragment:
        f.loc[row, "t"] = f.loc[row - 1, "t"]
    elif edit == "t":
        f.loc[row, "t"] = np.nan
    elif edit == "q2":
        f.loc[row:, "q2"] = np.degrees(f.loc[row:, "q2"]) + 10.0
    else:
        f.loc[row, edit] = np.inf
    path = _small_groups(tmp_path, f, meta)
    with pytest.raises(SessionError, match=re.escape(fragment)):
        read_session(path, load_robot())
