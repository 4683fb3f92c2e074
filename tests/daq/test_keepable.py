"""No recording that cannot be kept (issue 19): a drive without a torque reading is refused
before anything moves unless positions only are asked for; whatever a journal holds becomes a
session; every stop sentence names its cause."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

from daq.cli import main
from daq.journal import JournalWriter
from daq.record_result import RecordResult
from daq.recorder import _not_written
from daq.session_writer import session_from_journal

from .helpers import fake_samples, read_session_checked, session_meta

ROS2 = Path("/work/shared/third_party/eds/ros2_cia402_slave.eds")


def _cell_with_eds(cell_dir: Path, eds: Path) -> Path:
    text = (cell_dir / "cell.toml").read_text()
    lines = [f'eds = "{eds}"' if ln.startswith("eds =") else ln for ln in text.splitlines()]
    (cell_dir / "cell.toml").write_text("\n".join(lines) + "\n")
    return cell_dir / "cell.toml"


@pytest.mark.skipif(not ROS2.exists(), reason="third-party EDS not present")
def test_a_dictionary_without_torque_is_refused_in_planning(cell_dir: Path, tmp_path: Path,
                                                            capsys) -> None:
    eds = tmp_path / "ros2.eds"
    shutil.copy(ROS2, eds)
    cfg = _cell_with_eds(cell_dir, eds)
    out = tmp_path / "x.parquet"
    code = main(["record", "--sim", "--config", str(cfg), "--traj", "short", "--out", str(out),
                 "--no-progress"])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1 and "drive 1 (joint1) maps neither 0x6077" in lines[0], err
    assert "0x6078" in lines[0] and "--positions-only" in lines[0]
    assert not out.exists() and not out.with_name(out.name + ".journal.arrows").exists()
    # a config asking for positions only passes planning
    from daq.config import load_config
    from daq.record_plan import check_torque_readings

    config = load_config(cfg, env={}, overrides={"cell.positions_only": True})
    assert config.positions_only
    check_torque_readings(config)
    named = dataclasses.replace(config, positions_only=False, joints=tuple(
        dataclasses.replace(j, torque_source="current") for j in config.joints))
    with pytest.raises(Exception, match="torque_source = 'current'"):
        check_torque_readings(named)


def test_a_journal_with_non_finite_torque_recovers_into_a_session(tmp_path: Path,
                                                                  capsys) -> None:
    j = tmp_path / "nt.parquet.journal.arrows"
    samples = fake_samples(600, drop_every=50)
    for s in samples[300:]:  # a drive without a torque reading, then a reading beyond any
        s.tau[2] = np.nan
    samples[10].tau[0] = np.inf
    with JournalWriter(j, 6, 1000.0, header={"session": {"joints": [
            {"name": f"joint{i}"} for i in range(1, 7)]}}) as w:
        for s in samples:
            w.append(s)
    assert main(["recover", str(j)]) == 0, capsys.readouterr().err
    out = tmp_path / "nt.parquet"
    frame = read_session_checked(out)
    meta = session_meta(out)
    assert len(frame) == 600 and not j.exists()
    assert not frame["valid"][300:].any() and frame["valid"][:300].sum() == 300 - 6 - 1
    reasons = frame["invalid_reason"]
    assert reasons[10] == "tau1 not finite" and reasons[350] == "tau3 not finite"
    assert reasons[49] == "missing answer" and reasons[:300].isna().sum() == 293
    assert meta["invalid_reasons"] == {"tau3 not finite": 294, "missing answer": 12,
                                       "tau1 not finite": 1}
    assert meta["invalid_rows"] == 307


def test_session_from_a_journal_never_fails_on_nan_positions(tmp_path: Path) -> None:
    j = tmp_path / "q.parquet.journal.arrows"
    samples = fake_samples(150)
    samples[5].q[4] = np.nan
    with JournalWriter(j, 6, 500.0, header={"session": {"joints": [
            {"name": f"joint{i}"} for i in range(1, 7)]}}) as w:
        for s in samples:
            w.append(s)
    rows = session_from_journal(j, tmp_path / "q.parquet", stop_reason="completed")
    frame = read_session_checked(tmp_path / "q.parquet")
    assert rows == 150 and not frame["valid"][5] and frame["invalid_reason"][5] == "q5 not finite"


@pytest.mark.parametrize(("reason", "detail", "words"), [
    ("completed", "", "stopped (error) during the rest, all drives stopped: the run completed, "
     "but session not written: disk full;"),
    ("heartbeat_lost", "drive 1 sent no heartbeat", "drive 1 sent no heartbeat (session not "
     "written: disk full)"),
    ("error", "", "stopped (error) during the rest, all drives stopped: session not written"),
])
def test_every_stop_sentence_names_its_cause(tmp_path: Path, reason, detail, words) -> None:
    res = RecordResult(out=tmp_path / "x.parquet", rows=0, stop_reason=reason,
                       stop_detail=detail, phase_at_stop="rest")
    _not_written(res, tmp_path / "x.journal", "session not written: disk full.")
    sentence = res.sentence()
    assert words in sentence, sentence
    assert ":  " not in sentence and "( " not in sentence


def test_a_simulated_cell_without_true_parameters_says_so_and_has_the_urdf_s_load(
        cell_dir: Path, tmp_path: Path, capsys, caplog) -> None:
    (cell_dir / "true_params.toml").unlink()
    out = tmp_path / "u.parquet"
    code = main(["record", "--sim", "--config", str(cell_dir / "cell.toml"), "--traj", "short",
                 "--rest", "0.2", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    # completed, or (a loaded machine) stopped with its samples kept: either shows the load
    assert code in (0, 1) and out.exists(), err
    said = " ".join(r.getMessage() for r in caplog.records if r.levelname == "WARNING")
    assert "true_params.toml is missing" in said and "inertials of rh06.urdf" in said
    meta = session_meta(out)
    assert meta["sim_truth"] == "urdf_inertials"
    frame = read_session_checked(out)
    tau2 = frame["tau2"][frame["valid"]].abs()
    assert tau2.median() > 10.0  # the shoulder holds the arm: not a robot without load


def test_a_journal_whose_joint_names_repeat_still_becomes_a_session(tmp_path: Path) -> None:
    j = tmp_path / "names.parquet.journal.arrows"
    with JournalWriter(j, 6, 500.0, header={"session": {"joints": [
            {"name": "joint1"}] * 6}}) as w:
        for s in fake_samples(150):
            w.append(s)
    assert session_from_journal(j, tmp_path / "names.parquet", stop_reason=None) == 150
    meta = session_meta(tmp_path / "names.parquet")
    assert [x["name"] for x in meta["joints"]] == [f"joint{i}" for i in range(1, 7)]


def test_a_journal_without_a_usable_rate_takes_it_from_the_master_s_clock(tmp_path: Path
                                                                          ) -> None:
    j = tmp_path / "rate.parquet.journal.arrows"
    with JournalWriter(j, 6, 500.0, header={"rate_hz": "fast", "session": {"joints": [
            {"name": f"joint{i}"} for i in range(1, 7)]}}) as w:
        for s in fake_samples(150):  # one sample per ms on the master's clock
            w.append(s)
    assert session_from_journal(j, tmp_path / "rate.parquet", stop_reason=None) == 150
    assert session_meta(tmp_path / "rate.parquet")["rate_hz"] == pytest.approx(1000.0)
