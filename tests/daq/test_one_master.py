"""One master per robot (issue 19): a second recorder on the same ``daq sim serve``, its
channel spelt differently, is refused before it sends a frame, and the first completes."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from daq.cli import main

from .helpers import read_session_checked, session_meta
from .test_slcan import ROOT, sim_serve

pytest.importorskip("drivers.sim.slcan_bridge")


@pytest.mark.parametrize(("link", "first", "second"), [
    ((), "socket://127.0.0.1:{port}", "socket://localhost:{port}"),
    (("--link",), "127.0.0.1:{port}", "localhost:{port}"),
])
def test_a_second_recorder_spelling_the_channel_otherwise_is_refused(
        cell_dir: Path, tmp_path: Path, capsys, monkeypatch, link, first, second) -> None:
    locks = tmp_path / "locks"
    monkeypatch.setenv("DYNID_LOCK_DIR", str(locks))
    interface = "simlink" if link else "slcan"
    with sim_serve(cell_dir, tmp_path, *link) as port:
        a_out = tmp_path / "a.parquet"
        common = ["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                  "--interface", interface, "--rate", "100", "--rest", "0.2",
                  "--no-progress"]
        a = subprocess.Popen(
            [sys.executable, "-m", "daq.cli", *common, "--channel", first.format(port=port),
             "--out", str(a_out)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            # a patient heartbeat: A must complete on a loaded machine too
            env={**os.environ, "PYTHONPATH": str(ROOT), "DYNID_LOCK_DIR": str(locks),
                 "DYNID_HEARTBEAT_TIMEOUT_MS": "1000"})
        try:
            journal = a_out.with_name(a_out.name + ".journal.arrows")
            deadline = time.monotonic() + 30
            while not journal.exists():  # A's journal: A holds its locks from here on
                assert a.poll() is None, a.communicate()[1].decode()
                assert time.monotonic() < deadline, "the first recorder did not start"
                time.sleep(0.02)
            b_out = tmp_path / "b.parquet"
            code = main([*common, "--channel", second.format(port=port), "--out", str(b_out)])
            err = capsys.readouterr().err
            _, a_err = a.communicate(timeout=120)
        finally:
            if a.poll() is None:
                a.kill()
                a.wait()
    assert code == 1, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "in use by another recorder" in lines[0], err
    assert "nothing was sent" in lines[0]
    assert not b_out.exists()
    assert a.returncode == 0, a_err.decode()
    assert session_meta(a_out)["stop_reason"] == "completed"
    frame = read_session_checked(a_out)  # B reset no drive: A ran to its end, in order
    assert frame["valid"].sum() > len(frame) / 2 and frame["phase"].iloc[-1] == "rest"


def test_daq_record_beside_a_foreign_master_refuses_in_one_sentence(cell_dir: Path,
                                                                    tmp_path: Path, capsys,
                                                                    monkeypatch) -> None:
    """A bare canopen master (no lock of ours) drives the cell's bus: ``daq record`` hears
    it before its first frame, says so in one sentence, exit 1, and leaves no file."""
    import canopen

    from daq.config import load_config
    from drivers.cell.drive_cell import DriveCell

    monkeypatch.setenv("DYNID_LOCK_DIR", str(tmp_path / "locks"))
    monkeypatch.setattr(DriveCell, "LISTEN_MIN_S", 0.1)
    channel = load_config(cell_dir / "cell.toml", env={}).bus.channel
    other = canopen.Network()
    other.connect(interface="virtual", channel=channel)
    other.sync.start(0.01)
    seen: list[int] = []
    spy = canopen.Network()
    spy.connect(interface="virtual", channel=channel)
    spy.listeners.append(lambda m: seen.append(m.arbitration_id))  # type: ignore[arg-type]
    try:
        out = tmp_path / "x.parquet"
        code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                     "--out", str(out), "--no-progress"])
    finally:
        other.sync.stop()
        other.disconnect()
        spy.disconnect()
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 1 and len(lines) == 1, err
    assert "(foreign_master) before the robot moved" in lines[0], lines[0]
    assert "another master is active" in lines[0] and "nothing was sent" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell", "locks"]  # no output
    assert set(seen) <= {0x80}, {hex(c) for c in seen}
