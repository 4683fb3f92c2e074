"""Issue 9: no output path eats an input, one recorder per bus and output, the
stop-and-save cannot be interrupted, an I/O error while saving keeps the journal."""

from __future__ import annotations

import errno
import hashlib
import os
import signal
import subprocess
import threading
from pathlib import Path

import can
import pytest

from daq.cli import main
from daq.config import load_config
from daq.journal import JournalWriter, journal_path
from daq.lock import bus_lock_path, hold, output_lock_path
from daq.recorder import Recording, RecordRequest, prepare

from .conftest import Q0
from .fakecell import FakeCell
from .helpers import fake_samples, read_session_checked, session_meta

RATE = 100.0


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(autouse=True)
def _private_locks(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("DYNID_LOCK_DIR", str(tmp_path / "locks"))


def _record(cell_dir: Path, *extra: str) -> int:
    return main(["record", "--config", str(cell_dir / "cell.toml"), "--no-progress",
                 "--rate", str(RATE), *extra])


def test_record_out_naming_the_trajectory_is_refused_even_with_force(cell_dir: Path,
                                                                    capsys) -> None:
    traj = cell_dir / "short.traj.json"
    before = _digest(traj)
    code = _record(cell_dir, "--traj", str(traj), "--out", str(traj), "--sim", "--force")
    assert code == 2
    line = _one_line(capsys.readouterr().err)
    assert "would overwrite the trajectory" in line
    assert _digest(traj) == before


def test_record_out_through_a_symlink_to_the_config_is_refused(cell_dir: Path, tmp_path: Path,
                                                              capsys) -> None:
    link = tmp_path / "s.parquet"
    link.symlink_to(cell_dir / "cell.toml")
    before = _digest(cell_dir / "cell.toml")
    code = _record(cell_dir, "--traj", "short", "--out", str(link), "--sim", "--force")
    assert code == 2
    assert "cell configuration" in _one_line(capsys.readouterr().err)
    assert _digest(cell_dir / "cell.toml") == before


def test_record_out_naming_a_folder_is_refused_before_the_recording(cell_dir: Path,
                                                                   tmp_path: Path,
                                                                   capsys) -> None:
    folder = tmp_path / "existing"
    folder.mkdir()
    code = _record(cell_dir, "--traj", "short", "--out", str(folder), "--sim")
    assert code == 2
    assert "existing folder" in _one_line(capsys.readouterr().err)
    assert list(folder.iterdir()) == []
    assert not journal_path(folder).exists()


def test_unwritable_output_folder_is_found_before_the_bus(cell_dir: Path, capsys) -> None:
    cfg = load_config(cell_dir / "cell.toml", env={})
    seen: list[can.Message] = []
    with can.Bus(interface="virtual", channel=cfg.bus.channel) as listener:
        notifier = can.Notifier(listener, [seen.append])
        try:
            # /proc takes no new file, not even from root
            code = _record(cell_dir, "--traj", "short", "--out", "/proc/dynid-x.parquet")
            threading.Event().wait(0.2)
        finally:
            notifier.stop()
    assert code == 2
    assert "not writable" in _one_line(capsys.readouterr().err)
    assert seen == []


def test_recover_onto_its_own_journal_is_refused(tmp_path: Path, capsys) -> None:
    j = tmp_path / "J.journal.arrows"
    with JournalWriter(j, 6, 1000.0, header={"session": {"joints": [
            {"name": f"joint{i}"} for i in range(1, 7)]}}) as w:
        for s in fake_samples(300):
            w.append(s)
    before = _digest(j)
    code = main(["recover", str(j), "--out", str(j), "--force"])
    assert code == 2
    assert "would overwrite the journal" in _one_line(capsys.readouterr().err)
    assert _digest(j) == before
    # through a symbolic link too
    link = tmp_path / "link.parquet"
    link.symlink_to(j)
    assert main(["recover", str(j), "--out", str(link), "--force"]) == 2
    assert _digest(j) == before
    capsys.readouterr()
    assert main(["recover", str(j)]) == 0
    assert "300 samples recovered, stop reason recovered" in capsys.readouterr().out


def test_second_recorder_on_a_busy_bus_sends_no_frame(cell_dir: Path, tmp_path: Path,
                                                      capsys) -> None:
    cfg = load_config(cell_dir / "cell.toml", env={})
    seen: list[can.Message] = []
    with hold(bus_lock_path(cfg.bus), "the first recorder's bus"), \
            can.Bus(interface="virtual", channel=cfg.bus.channel) as listener:
        notifier = can.Notifier(listener, [seen.append])
        try:
            code = _record(cell_dir, "--traj", "short", "--out", str(tmp_path / "b.parquet"))
            threading.Event().wait(0.2)
        finally:
            notifier.stop()
    assert code == 1
    line = _one_line(capsys.readouterr().err)
    assert "in use by another recorder" in line and cfg.bus.channel in line
    assert seen == []
    assert not (tmp_path / "b.parquet").exists()
    assert not journal_path(tmp_path / "b.parquet").exists()


def test_second_recorder_on_a_busy_output_writes_nothing(cell_dir: Path, tmp_path: Path,
                                                         capsys) -> None:
    out = tmp_path / "same.parquet"
    truth = tmp_path / "same.parquet.truth.json"
    truth.write_text("the first recorder's truth")
    with hold(output_lock_path(out), "the first recorder's output"):
        code = _record(cell_dir, "--traj", "short", "--out", str(out), "--sim", "--force")
    assert code == 1
    assert "in use by another recorder" in _one_line(capsys.readouterr().err)
    assert truth.read_text() == "the first recorder's truth"
    assert not out.exists() and not journal_path(out).exists()


def _fake_recording(cell_dir: Path, out: Path) -> tuple[Recording, list[FakeCell]]:
    cfg = load_config(cell_dir / "cell.toml", env={}, overrides={"cell.rate_hz": RATE})
    plan = prepare(RecordRequest(config=cfg, traj="short", out=out, rest_s=0.3))
    made: list[FakeCell] = []

    def factory(*a, **kw):
        c = FakeCell(*a, **kw, q0=Q0)
        made.append(c)
        return c

    return Recording(plan, cell_factory=factory), made


def test_signals_during_the_save_are_acknowledged_not_obeyed(cell_dir: Path, tmp_path: Path,
                                                            monkeypatch) -> None:
    """Ctrl-C, then two more while the session is written: the save completes."""
    import daq.recorder as rmod

    out = tmp_path / "s.parquet"
    rec, _ = _fake_recording(cell_dir, out)
    said: list[str] = []
    rec.notify = said.append
    real = rmod.session_from_journal

    def on_cycle(s) -> None:
        if s.cycle == 120:  # the fake cell numbers its cycles without gaps
            os.kill(os.getpid(), signal.SIGINT)

    def saving(*a, **kw):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGTERM)
        return real(*a, **kw)

    rec.on_cycle = on_cycle
    monkeypatch.setattr(rmod, "session_from_journal", saving)
    res = rec.run()
    assert res.stop_reason == "stop_requested"
    assert res.rows > 120 and len(read_session_checked(out)) == res.rows
    assert len(said) == 2 and all("saving" in m and "samples" in m for m in said)
    assert res.phase_at_stop == "approach" or res.phase_at_stop == "trajectory"
    assert "all drives stopped" in res.sentence()
    assert not journal_path(out).exists()


def test_disk_full_while_saving_keeps_the_journal_and_says_how_to_recover(
        cell_dir: Path, tmp_path: Path, monkeypatch) -> None:
    import daq.recorder as rmod

    out = tmp_path / "f.parquet"
    rec, _ = _fake_recording(cell_dir, out)

    def full(*a, **kw):
        raise OSError(errno.ENOSPC, "No space left on device", str(out))

    monkeypatch.setattr(rmod, "session_from_journal", full)
    res = rec.run()
    j = journal_path(out)
    assert res.journal_kept == j and j.exists()
    text = res.sentence()
    assert "No space left on device" in text and f"daq recover {j}" in text
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    monkeypatch.undo()
    from daq.recover import recover

    _, rows = recover(j)
    assert rows == rec.n_cycles
    assert session_meta(out)["stop_reason"] == "completed"  # from the journal's end marker


def test_two_ctrl_c_50_ms_apart_still_save_the_session(cell_dir: Path, tmp_path: Path) -> None:
    """The issue's case: exit 130 'nothing was moving' and no session; now a controlled
    stop, the second signal acknowledged, every sample saved."""
    import time

    from .test_record_sim import _start_recorder, _wait_for_batches

    out = tmp_path / "twice.parquet"
    proc = _start_recorder(cell_dir, out, subprocess.PIPE)
    try:
        _wait_for_batches(proc, journal_path(out))
        proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = err.decode()
    assert proc.returncode == 1, text
    assert "Traceback" not in text and "nothing was moving" not in text
    assert "stop_requested" in text and "samples kept" in text and "all drives stopped" in text
    assert session_meta(out)["stop_reason"] == "stop_requested"
    assert len(read_session_checked(out)) >= 200
    assert not journal_path(out).exists()


def test_a_background_thread_error_prints_no_traceback() -> None:
    """python-can's notifier thread re-raises a bus error (the adapter gone): the CLI keeps
    its traceback off stderr, beside the one stop sentence (in a child process: pytest
    catches thread exceptions itself)."""
    import sys
    import textwrap

    script = textwrap.dedent("""
        import sys, threading, can
        import daq.cli as cli

        def record(_args):
            def rx():
                raise can.CanOperationError("adapter gone")
            t = threading.Thread(target=rx, name="can.notifier")
            t.start()
            t.join()
            print("daq record: recording stopped (bus_error).", file=sys.stderr)
            return 1

        cli._cmd_record = record
        sys.exit(cli.main(["record", "--traj", "short", "--out", "x.parquet"]))
    """)
    root = Path(__file__).resolve().parents[2]
    env = {k: v for k, v in os.environ.items() if k != "DYNID_DEBUG"}
    proc = subprocess.run([sys.executable, "-c", script], cwd=root, capture_output=True,
                          text=True, env={**env, "PYTHONPATH": str(root)}, timeout=60)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and "adapter gone" not in proc.stderr
    assert len([ln for ln in proc.stderr.splitlines() if ln.strip()]) == 1, proc.stderr
