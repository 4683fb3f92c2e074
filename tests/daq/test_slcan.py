"""``daq sim serve`` in a subprocess + ``daq record`` over slcan on socket://127.0.0.1:PORT,
and over a simlink (``--link``) on UDP 127.0.0.1:PORT."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from daq.cli import main

from .helpers import read_session_checked, session_meta

pytest.importorskip("drivers.cell.drive_cell")
pytest.importorskip("drivers.sim.slcan_bridge")

ROOT = Path(__file__).resolve().parents[2]


@contextlib.contextmanager
def sim_serve(cell_dir: Path, tmp_path: Path, *extra: str) -> Iterator[int]:
    """``daq sim serve`` in a subprocess; yields its port; SIGTERM must end it with 0."""
    ready = tmp_path / "port"
    proc = subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "sim", "serve", *extra, "--config",
         str(cell_dir / "cell.toml"), "--port", "0", "--ready-file", str(ready)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        deadline = time.monotonic() + 20
        while not ready.exists():
            assert proc.poll() is None, proc.communicate()[1].decode()
            assert time.monotonic() < deadline, "sim serve did not come up"
            time.sleep(0.05)
        yield int(ready.read_text())
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise
    assert rc == 0


def test_record_through_slcan_bridge(cell_dir: Path, tmp_path: Path, capsys) -> None:
    with sim_serve(cell_dir, tmp_path) as port:
        out = tmp_path / "slcan.parquet"
        code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                     "--interface", "slcan", "--channel", f"socket://127.0.0.1:{port}",
                     "--rate", "100", "--rest", "0.2", "--out", str(out), "--no-progress"])
        assert code == 0, capsys.readouterr().err
        frame = read_session_checked(out)
        meta = session_meta(out)
        assert meta["stop_reason"] == "completed"
        assert meta["bus"] == {"interface": "slcan", "channel": f"socket://127.0.0.1:{port}",
                               "bitrate": 1_000_000}
        # over TCP on a shared 2-core box a TPDO may miss its deadline now and then
        assert (~frame["valid"]).sum() < 0.05 * len(frame)
        assert meta["phases"]["trajectory"][1] - meta["phases"]["trajectory"][0] + 1 == 200


def test_record_through_a_simlink(cell_dir: Path, tmp_path: Path, capsys) -> None:
    """The simulated cell in its own process, the recorder on a simlink to it: the drives'
    answers keep their wire times (host stamps), so every cycle is filed exactly."""
    with sim_serve(cell_dir, tmp_path, "--link") as port:
        out = tmp_path / "link.parquet"
        code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"),
                     "--interface", "simlink", "--channel", f"127.0.0.1:{port}",
                     "--rate", "100", "--rest", "0.2", "--out", str(out), "--no-progress"])
        assert code == 0, capsys.readouterr().err
        frame = read_session_checked(out)
        meta = session_meta(out)
        assert meta["stop_reason"] == "completed"
        assert meta["bus"]["interface"] == "simlink"
        assert meta["timing"]["t_source"] == "drive_latch"
        assert meta["timing"]["stale_rows"] == 0
        assert (~frame["valid"]).sum() < 0.05 * len(frame)
        assert meta["phases"]["trajectory"][1] - meta["phases"]["trajectory"][0] + 1 == 200
