"""``daq traj`` sub-commands: check, plot, line, design; bad input -> one sentence, exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from daq.cli import main
from daq.traj.fourier import FourierTrajectory
from daq.traj.io import load_trajectory, save_trajectory

from .conftest import FIXTURES


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_check_shipped_file_passes(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run(["traj", "check", "fourier5"], capsys)
    assert code == 0, err
    assert "joint1" in out and "OK" in out


def test_check_bad_json_is_one_sentence_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.traj.json"
    bad.write_text('{"kind": "fourier", ')
    code, _, err = _run(["traj", "check", str(bad)], capsys)
    assert code == 2
    assert err.count("\n") == 1 and "bad.traj.json" in err and "Traceback" not in err


def test_check_violation_is_exit_2_naming_joint_and_quantity(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fast = load_trajectory("fourier5")
    assert isinstance(fast, FourierTrajectory)
    path = tmp_path / "fast.traj.json"
    save_trajectory(fast.scaled(1.5), path)
    code, out, err = _run(["traj", "check", str(path)], capsys)
    assert code == 2
    assert "VIOLATED" in out
    assert err.count("\n") == 1 and "joint" in err
    assert any(q in err for q in ("position", "velocity", "acceleration"))


def test_check_missing_file_and_bad_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = _run(["traj", "check", str(tmp_path / "none.traj.json")], capsys)
    assert code == 2 and "not found" in err
    cfg = tmp_path / "cell.toml"
    cfg.write_text("[robot\n")
    code, _, err = _run(["traj", "check", "fourier5", "--config", str(cfg)], capsys)
    assert code == 2 and "cell.toml" in err and err.count("\n") == 1


def test_line_command_writes_a_checked_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "l.traj.json"
    argv = ["traj", "line", "--seed-deg", "0,-80,-20,0,45,0", "--delta", "0,0.2,0",
            "--speed", "0.3", "--out", str(out)]
    code, _, err = _run(argv, capsys)
    assert code == 0, err
    data = json.loads(out.read_text())
    assert data["kind"] == "sampled" and data["meta"]["path"]["kind"] == "line"
    assert data["tracking_error"]["position_m"] < 1e-4
    code, _, err = _run([*argv[:-2], "--seed-deg", "0,0", "--out", str(out)], capsys)
    assert code == 2 and "--seed-deg" in err
    assert json.loads(out.read_text()) == data  # a failed command leaves the old file alone


def test_arc_too_fast_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "a.traj.json"
    argv = ["traj", "arc", "--seed-deg", "0,-80,-20,0,45,0", "--centre", "0.9,0,1.1137",
            "--angle", "180", "--speed", "5", "--accel", "50", "--out", str(out)]
    code, _, err = _run(argv, capsys)
    assert code == 2 and "joint" in err and not out.exists()
    assert "velocity" in err or "acceleration" in err


def test_design_command_small(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "d.traj.json"
    argv = ["traj", "design", "--starts", "1", "--maxiter", "3", "--n-obj", "20", "--n-con",
            "30", "--check-rate", "100", "--seed", "2", "--out", str(out)]
    code, _, err = _run(argv, capsys)
    assert code == 0, err
    data = json.loads(out.read_text())
    assert data["kind"] == "fourier" and data["seed"] == 2 and data["margin"] == 0.1
    assert set(data["achieved"]) == {"cond", "logdet"}
    assert data["sample_rate_hz"] == 200.0 and data["check_rate_hz"] == 100.0
    assert data["limits"]["ddq_max_deg_s2"] == [135.0, 135.0, 200.0, 200.0, 200.0, 200.0]
    traj = load_trajectory(out)
    assert np.abs(traj.sample(np.array([0.0]))[1]).max() < 1e-9


def test_design_sample_rate_and_quiet(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--sample-rate`` (not ``--rate``, which is the SYNC rate elsewhere) is written to
    the file; ``-q`` hides the progress lines the design prints on stderr."""
    out = tmp_path / "d.traj.json"
    argv = ["traj", "design", "--starts", "1", "--maxiter", "3", "--n-obj", "20", "--n-con",
            "30", "--check-rate", "100", "--out", str(out), "--sample-rate", "250"]
    code, _, err = _run(argv, capsys)
    assert code == 0 and err.strip(), err  # progress lines
    assert json.loads(out.read_text())["sample_rate_hz"] == 250.0
    code, _, err = _run([*argv, "-q"], capsys)
    assert code == 0 and err == "", err


def test_plot_writes_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "p.png"
    code, _, err = _run(["traj", "plot", str(FIXTURES / "line.traj.json"), "--out", str(out),
                         "--rate", "20"], capsys)
    assert code == 0, err
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_registered_in_the_daq_command() -> None:
    daq_cli = pytest.importorskip("daq.cli")
    code = daq_cli.main(["traj", "check", "line"])
    assert code == 0


def test_robot_flag_is_relative_to_the_working_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "copy.urdf").write_text((FIXTURES / "rh06.urdf").read_text())
    monkeypatch.chdir(tmp_path)
    code, _, err = _run(["traj", "check", "line", "--robot", "copy.urdf"], capsys)
    assert code == 0, err
    code, _, err = _run(["traj", "check", "line", "--robot", "missing.urdf"], capsys)
    assert code == 2 and "missing.urdf" in err
