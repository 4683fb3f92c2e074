"""Issue 9: every number daq takes is checked, with the work it implies, before any bus
opens; trajectory files' nesting and sizes are bounded."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from daq.cli import main
from daq.journal import journal_path


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(autouse=True)
def _private_locks(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("DYNID_LOCK_DIR", str(tmp_path / "locks"))


@pytest.mark.parametrize(("flags", "words"), [
    (["--rest", "1e9"], "closing rest"),
    (["--rest", "nan"], "finite"),
    (["--rest", "inf"], "finite"),
    (["--rate", "1e-3"], "SYNC rate"),
    (["--rate", "nan"], "finite"),
    (["--periods", "1000000"], "--periods"),
    (["--periods", "0"], "--periods"),
])
def test_record_numbers_refused_in_planning(cell_dir: Path, tmp_path: Path, capsys,
                                            flags: list[str], words: str) -> None:
    out = tmp_path / "x.parquet"
    import resource

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                 "--out", str(out), "--sim", "--no-progress", *flags])
    assert code == 2
    assert words in _one_line(capsys.readouterr().err)
    # refused while planning: no allocation for the absurd length (peak RSS, KiB)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < 512 * 1024
    assert not out.exists() and not journal_path(out).exists()


def _fourier(cell_dir: Path, **changes) -> Path:
    d = json.loads((cell_dir / "short.traj.json").read_text())
    d.update(changes)
    p = cell_dir / "hostile.traj.json"
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("changes", [{"wf": 1e-9}, {"periods": 1e9}, {"periods": 10**9}])
def test_trajectory_files_asking_for_huge_work_are_refused(cell_dir: Path, capsys,
                                                          changes) -> None:
    p = _fourier(cell_dir, **changes)
    code = main(["traj", "check", str(p), "--config", str(cell_dir / "cell.toml")])
    assert code == 2
    assert str(p) in _one_line(capsys.readouterr().err)


def test_sampled_file_rate_and_deep_nesting_are_refused(cell_dir: Path, capsys) -> None:
    cfg = str(cell_dir / "cell.toml")
    sampled = {"format": "dynid.traj/1", "kind": "sampled", "rate_hz": 1e9,
               "knots": [[0.0] * 6, [0.0] * 6]}
    p = cell_dir / "s.traj.json"
    p.write_text(json.dumps(sampled))
    assert main(["traj", "check", str(p), "--config", cfg]) == 2
    assert "rate_hz" in _one_line(capsys.readouterr().err)
    rest = {"format": "dynid.traj/1", "kind": "rest", "pose": [0.0] * 6, "duration": 1.0}
    head = '{"format": "dynid.traj/1", "kind": "sequence", "parts": ['
    deep = cell_dir / "deep.traj.json"
    deep.write_text(head * 5000 + json.dumps(rest) + "]}" * 5000)
    assert main(["traj", "check", str(deep), "--config", cfg]) == 2
    assert "nested" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize("rate", ["0", "-1", "nan", "inf", "1e12"])
def test_traj_check_rate_must_be_positive_and_bounded(cell_dir: Path, capsys, rate: str) -> None:
    code = main(["traj", "check", "short", "--config", str(cell_dir / "cell.toml"),
                 "--rate", rate])
    assert code == 2
    assert "--rate" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize(("old", "new", "key"), [
    ("bitrate = 1000000", "bitrate = 1", "bus.bitrate"),
    ("offset_counts = 0", "offset_counts = 100000000000000", "offset_counts"),
])
def test_config_numbers_bounded(cell_dir: Path, tmp_path: Path, capsys, old: str, new: str,
                                key: str) -> None:
    cfg = cell_dir / "cell.toml"
    text = cfg.read_text()
    assert old in text, old
    cfg.write_text(text.replace(old, new, 1))
    code = main(["record", "--traj", "short", "--config", str(cfg), "--out",
                 str(tmp_path / "x.parquet"), "--sim", "--no-progress"])
    assert code == 2
    assert key in _one_line(capsys.readouterr().err)
