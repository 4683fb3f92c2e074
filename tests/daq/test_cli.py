"""The daq CLI without a cell: exit statuses, one-sentence errors, nothing destroyed."""

from __future__ import annotations

import threading
from pathlib import Path

import can

from daq.cli import main
from daq.config import load_config
from daq.journal import JournalWriter

from .helpers import fake_samples, read_session_checked, session_meta


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_limit_violation_refused_before_any_frame(cell_dir: Path, tmp_path: Path, capsys) -> None:
    cfg = load_config(cell_dir / "cell.toml", env={})
    seen: list[can.Message] = []
    got = threading.Event()
    with can.Bus(interface="virtual", channel=cfg.bus.channel) as listener:
        notifier = can.Notifier(listener, [lambda m: (seen.append(m), got.set())])
        try:
            out = tmp_path / "wild.parquet"
            code = main(["record", "--traj", "wild", "--config", str(cell_dir / "cell.toml"),
                         "--out", str(out), "--no-progress"])
            got.wait(0.3)
        finally:
            notifier.stop()
    assert code == 2
    line = _one_line(capsys.readouterr().err)
    assert "wild.traj.json" in line and "limit" in line
    assert seen == []
    assert not out.exists() and not Path(str(out) + ".journal.arrows").exists()


def test_existing_out_refused_and_untouched(cell_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "s.parquet"
    out.write_bytes(b"an earlier recording")
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                 "--out", str(out), "--sim", "--no-progress"])
    assert code == 2
    assert "refusing to overwrite" in _one_line(capsys.readouterr().err)
    assert out.read_bytes() == b"an earlier recording"


def test_unrecovered_journal_refused_even_with_force(cell_dir: Path, tmp_path: Path,
                                                      capsys) -> None:
    out = tmp_path / "s.parquet"
    j = Path(str(out) + ".journal.arrows")
    j.write_bytes(b"samples of a crashed run")
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                 "--out", str(out), "--force", "--no-progress"])
    assert code == 2
    assert "daq recover" in _one_line(capsys.readouterr().err)
    assert j.read_bytes() == b"samples of a crashed run"


def test_bad_config_exit_2(cell_dir: Path, tmp_path: Path, capsys) -> None:
    cfg = cell_dir / "cell.toml"
    cfg.write_text(cfg.read_text().replace("direction = -1", "direction = 0", 1))
    code = main(["record", "--traj", "short", "--config", str(cfg), "--out",
                 str(tmp_path / "x.parquet")])
    assert code == 2
    line = _one_line(capsys.readouterr().err)
    assert "joints[1].direction" in line and str(cfg) in line


def test_bad_trajectory_and_flag(cell_dir: Path, tmp_path: Path, capsys) -> None:
    code = main(["record", "--traj", "nonexistent", "--config", str(cell_dir / "cell.toml"),
                 "--out", str(tmp_path / "x.parquet")])
    assert code == 2
    assert "nonexistent.traj.json" in _one_line(capsys.readouterr().err)
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                 "--periods", "0", "--out", str(tmp_path / "x.parquet")])
    assert code == 2
    assert "--periods" in _one_line(capsys.readouterr().err)


def test_recover_cli(tmp_path: Path, capsys) -> None:
    j = tmp_path / "run.parquet.journal.arrows"
    with JournalWriter(j, 6, 200.0, header={"session": {"joints": [
            {"name": f"joint{i}"} for i in range(1, 7)]}}) as w:
        for s in fake_samples(250):
            w.append(s)
    data = j.read_bytes()
    j.write_bytes(data[: len(data) - 100])  # cut inside the last batch
    assert main(["recover", str(j)]) == 0
    out = tmp_path / "run.parquet"
    assert "recovered" in capsys.readouterr().out
    frame = read_session_checked(out)
    assert len(frame) == 240  # 20-row batches at 200 Hz; the cut one is lost
    assert session_meta(out)["stop_reason"] == "recovered"
    assert not j.exists()
    # nothing left to recover: one sentence, exit 2
    assert main(["recover", str(j)]) == 2
    assert "does not exist" in _one_line(capsys.readouterr().err)


def test_recover_garbage_exit_2(tmp_path: Path, capsys) -> None:
    j = tmp_path / "g.journal.arrows"
    j.write_bytes(b"\x00" * 50)
    assert main(["recover", str(j)]) == 2
    _one_line(capsys.readouterr().err)
    assert j.exists()


def test_sim_serve_refuses_non_loopback(cell_dir: Path, capsys) -> None:
    code = main(["sim", "serve", "--config", str(cell_dir / "cell.toml"), "--host", "0.0.0.0"])
    assert code == 2
    assert "loopback" in _one_line(capsys.readouterr().err)


def test_inject_needs_sim_and_a_valid_fault(cell_dir: Path, tmp_path: Path, capsys) -> None:
    base = ["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
            "--out", str(tmp_path / "x.parquet"), "--no-progress"]
    assert main([*base, "--inject", "heartbeat_stop:node=2:at=10"]) == 2
    assert "--sim" in _one_line(capsys.readouterr().err)
    assert main([*base, "--sim", "--inject", "heartbeat_stop:node=2"]) == 2
    assert "heartbeat_stop:node=2" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "x.parquet").exists()


def test_no_drives_on_the_bus_exit_1_one_sentence(cell_dir: Path, tmp_path: Path,
                                                  capsys, monkeypatch) -> None:
    from drivers.cell.drive_cell import DriveCell

    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 0.1)
    monkeypatch.setattr(DriveCell, "SDO_TIMEOUT_S", 0.05)
    out = tmp_path / "none.parquet"
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                 "--out", str(out), "--no-progress"])
    assert code == 1
    line = _one_line(capsys.readouterr().err)
    assert "no drive answered" in line and "no session written" in line
    assert "1000000 bit/s" in line and "carried nothing" in line and "termination" in line
    assert not out.exists() and not Path(str(out) + ".journal.arrows").exists()
