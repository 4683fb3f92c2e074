"""daq record against the simulated cell (drivers.sim) through the real DriveCell."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from daq.cli import main
from daq.config import load_config
from daq.journal import journal_path
from daq.recorder import Recording, RecordRequest, prepare, truth_path

from .helpers import read_session_checked, session_meta

pytest.importorskip("drivers.cell.drive_cell")
pytest.importorskip("drivers.sim.cell")

RATE = 200.0


def _recording(cell_dir: Path, out: Path, inject: tuple[str, ...] = (), rest_s: float = 0.3,
               ) -> Recording:
    cfg = load_config(cell_dir / "cell.toml", env={}, overrides={"cell.rate_hz": RATE})
    req = RecordRequest(config=cfg, traj="short", out=out, sim=True, inject=inject,
                        rest_s=rest_s)
    return Recording(prepare(req))


def _align_truth(frame, truth: dict) -> tuple[np.ndarray, np.ndarray]:
    """Session rows and truth samples of the same SYNC: row k of the run (its k-th SYNC
    sent; ``cycle`` also counts the slots a late master skipped) is the simulator's SYNC
    number k + 1 + shift (the shift found from the joint positions)."""
    sync = np.asarray(truth["samples"]["sync_index"])
    tq = np.asarray(truth["samples"]["q"])
    ttau = np.asarray(truth["samples"]["tau_true"])
    row_of = {int(s): i for i, s in enumerate(sync)}
    q = frame[[f"q{i}" for i in range(1, 7)]].to_numpy()
    tau = frame[[f"tau{i}" for i in range(1, 7)]].to_numpy()
    # every valid row, including the one after an invalid row (a late TPDO of an earlier
    # SYNC must never be taken as this cycle's answer)
    ok = frame["valid"].to_numpy()
    cycles = np.arange(len(frame))  # every SYNC sent is a row
    best = None
    for shift in range(-2, 3):
        idx = np.array([row_of.get(int(c) + 1 + shift, -1) for c in cycles])
        use = ok & (idx >= 0)
        err = float(np.max(np.abs(q[use] - tq[idx[use]])))
        if best is None or err < best[0]:
            best = (err, idx, use, shift)
    assert best is not None
    err, idx, use, shift = best
    assert shift == 0, shift  # the TPDO answering SYNC k carries the state after SYNC k
    assert err < 1e-4, err  # positions agree to encoder resolution
    assert use.sum() > 0.9 * len(frame)
    return tau[use], ttau[idx[use]]


def test_record_sim_cli_matches_truth(cell_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "s.parquet"
    dump = tmp_path / "bus.log"
    code = main(["record", "--traj", "short", "--config", str(cell_dir / "cell.toml"), "--sim",
                 "--rate", str(RATE), "--rest", "0.3", "--out", str(out), "--no-progress",
                 "--candump", str(dump)])
    assert code == 0, capsys.readouterr().err
    assert dump.stat().st_size > 1000  # every frame logged
    frame = read_session_checked(out)
    meta = session_meta(out)
    assert meta["stop_reason"] == "completed" and meta["simulated"] is True
    assert meta["rate_hz"] == RATE
    # no real-time settings in the fixture's cell: the session says so
    assert (meta["timing"]["rt_priority"], meta["timing"]["cpu_latency_us"]) == (None, None)
    # a loaded 2-core test machine may miss a TPDO deadline now and then
    assert meta["invalid_rows"] + meta["lost_cycles"] < 0.05 * len(frame)
    assert set(meta["phases"]) == {"approach", "trajectory", "rest"}
    assert not journal_path(out).exists()
    truth = json.loads(truth_path(out).read_text())
    assert set(truth["joints"]) == {f"joint{i}" for i in range(1, 7)}
    tau, tau_true = _align_truth(frame, truth)
    cfg = load_config(cell_dir / "cell.toml", env={})
    # current resolution: 1/1000 of the rated current, times gear ratio and Kt
    step = np.array([j.gear_ratio * j.kt_nm_per_a * (j.rated_current_a or 1.0) / 1000
                     for j in cfg.joints])
    sigma = np.asarray(truth["tau_noise_nm"])
    assert np.all(sigma > 0)  # the fixture's servos read their current with noise
    err = tau - tau_true
    # the measurement is truth + Gaussian noise + quantisation, nothing else: its spread
    # per joint is that of the noise (within sampling error), its mean is ~0 and no
    # sample is further off than the noise and the quantisation explain
    spread = np.sqrt(sigma**2 + step**2 / 12)
    n_rows = len(err)
    assert np.all(np.abs(err.std(axis=0) / spread - 1) < 0.15 + 5 / np.sqrt(n_rows)), (
        err.std(axis=0), spread)
    assert np.all(np.abs(err.mean(axis=0)) < 5 * spread / np.sqrt(n_rows) + step), err.mean(0)
    assert np.all(np.abs(err).max(axis=0) <= 5.5 * sigma + step), (np.abs(err).max(0), sigma)
    assert np.max(np.abs(tau_true)) > 10  # the robot really carried load


@pytest.mark.parametrize(
    ("fault", "reason"),
    [
        ("heartbeat_stop:node=2:at=150", "heartbeat_lost"),
        ("emcy:node=3:at=150", "emergency"),
        ("fault:node=1:at=150", "drive_fault"),
        ("following_error:node=4:at=150:drift=2.0", "following_error"),
        ("bus_off:node=1:at=150", "bus_off"),
        ("error_passive:node=1:at=150", "bus_error_passive"),
    ],
)
def test_injected_fault_ends_with_data_kept(cell_dir: Path, tmp_path: Path, fault: str,
                                            reason: str) -> None:
    out = tmp_path / "f.parquet"
    rec = _recording(cell_dir, out, inject=(fault,))
    res = rec.run()
    assert res.stop_reason == reason, res.sentence()
    assert not res.ok and 100 <= res.rows < rec.n_cycles
    meta = session_meta(out)
    assert meta["stop_reason"] == reason and meta["stop_detail"]
    frame = read_session_checked(out)
    assert len(frame) == res.rows
    assert not journal_path(out).exists()


def test_dropped_tpdos_are_invalid_rows(cell_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "d.parquet"
    rec = _recording(cell_dir, out, inject=("drop_tpdo:node=2:at=120:cycles=3",))
    res = rec.run()
    assert res.ok, res.sentence()
    frame = read_session_checked(out)
    # SYNC number 120..122 (1-based) are rows 119..121 of the run (every SYNC sent is a
    # row; their cycle numbers are higher by any slot a loaded machine skipped before)
    hit = np.isin(np.arange(len(frame)), [119, 120, 121])
    assert hit.sum() == 3
    assert not frame.loc[hit, "valid"].any()
    assert frame.loc[hit, "q2"].isna().all() and frame.loc[hit, "enc2"].isna().all()
    assert not frame.loc[hit, "q1"].isna().any()
    bad = ~frame["valid"].to_numpy()
    assert session_meta(out)["invalid_rows"] == bad.sum() >= 3
    # beyond the injected ones, a loaded test machine may miss a deadline now and then
    assert bad.sum() < 0.05 * len(frame)


def test_sigint_is_a_controlled_stop(cell_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "c.parquet"
    rec = _recording(cell_dir, out)
    fired = threading.Event()

    def on_cycle(s) -> None:
        if s.setpoint_index == 150 and not fired.is_set():
            fired.set()
            signal.raise_signal(signal.SIGINT)

    rec.on_cycle = on_cycle
    res = rec.run()
    assert res.stop_reason == "stop_requested", res.sentence()
    assert 150 <= res.rows < rec.n_cycles
    assert session_meta(out)["stop_reason"] == "stop_requested"
    assert len(read_session_checked(out)) == res.rows


def test_crash_in_our_own_code_stops_and_keeps_data(cell_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "x.parquet"
    rec = _recording(cell_dir, out)

    def on_cycle(s) -> None:
        if s.setpoint_index == 140:  # the 141st row (cycle counts skipped slots too)
            raise ZeroDivisionError("bug in a sample hook")

    rec.on_cycle = on_cycle
    res = rec.run()
    assert res.stop_reason == "error" and "bug in a sample hook" in res.stop_detail
    assert res.rows == 141
    assert session_meta(out)["stop_reason"] == "error"
    assert len(read_session_checked(out)) == 141


def _start_recorder(cell_dir: Path, out: Path, output: int) -> subprocess.Popen[bytes]:
    """``daq record --sim`` of the short trajectory in a child process."""
    root = Path(__file__).resolve().parents[2]
    return subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "record", "--traj", "short", "--config",
         str(cell_dir / "cell.toml"), "--sim", "--rate", str(RATE), "--out", str(out),
         "--no-progress"],
        cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
        stdout=output, stderr=output,
    )


def _wait_for_batches(proc: subprocess.Popen[bytes], journal: Path) -> None:
    """Until a few batches are on disk (the header alone is ~2 kB), at most 30 s."""
    deadline = time.monotonic() + 30
    while not (journal.exists() and journal.stat().st_size > 150_000):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)


def test_killed_recorder_leaves_a_recoverable_journal(cell_dir: Path, tmp_path: Path) -> None:
    """SIGKILL in the middle of a recording (no cleanup at all) -> daq recover."""
    out = tmp_path / "k.parquet"
    j = journal_path(out)
    proc = _start_recorder(cell_dir, out, subprocess.DEVNULL)
    try:
        _wait_for_batches(proc, j)
    finally:
        proc.kill()
        proc.wait()
    assert not out.exists()
    assert main(["recover", str(j)]) == 0
    frame = read_session_checked(out)
    assert len(frame) >= 200 and len(frame) % 20 == 0  # whole 0.1 s batches at 200 Hz
    meta = session_meta(out)
    assert meta["stop_reason"] == "recovered" and meta["simulated"] is True
    assert meta["phases"]["approach"][0] == 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_signal_saves_session_and_exits_1(cell_dir: Path, tmp_path: Path, sig) -> None:
    """Ctrl-C / SIGTERM to a running ``daq record``: controlled stop, session kept, exit 1."""
    out = tmp_path / "sig.parquet"
    j = journal_path(out)
    proc = _start_recorder(cell_dir, out, subprocess.PIPE)
    try:
        _wait_for_batches(proc, j)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1
    text = err.decode()
    assert "Traceback" not in text
    assert "stop_requested" in text and "samples kept" in text
    meta = session_meta(out)
    assert meta["stop_reason"] == "stop_requested"
    assert len(read_session_checked(out)) >= 200
    assert not j.exists()


def test_emcy_warning_kept_in_the_session_and_recording_completes(cell_dir: Path,
                                                                  tmp_path: Path) -> None:
    out = tmp_path / "w.parquet"
    rec = _recording(cell_dir, out)

    def on_cycle(s) -> None:
        if s.setpoint_index == 50:  # temperature warning: error register without the generic bit
            rec.sim.drive(3).send_emcy(0x4210, register=0x08)

    rec.on_cycle = on_cycle
    res = rec.run()
    assert res.stop_reason == "completed", res.sentence()
    meta = session_meta(out)
    warnings = [w for w in meta["drive_warnings"] if w["kind"] == "emcy"]
    assert len(warnings) == 1 and warnings[0]["node_id"] == 3
    assert warnings[0]["code"] == "0x4210" and warnings[0]["register_bits"] == ["temperature"]
    # the contract's fields: the joint, when on the session's time base, the text
    assert warnings[0]["joint"] == "joint3" and warnings[0]["text"]
    frame = read_session_checked(out)
    t50 = float(frame["t"].iloc[50])  # the 51st row: setpoint 50
    # the warning is stamped by the host's clock on arrival, the rows by the drives' latch
    # clock: the two agree to the loop's jitter, a few ms, not to the microsecond
    assert t50 - 0.02 <= warnings[0]["t"] <= t50 + 1.0
    assert meta["supervision"]["quick_stop_option"] == 6


def test_cpu_latency_request_held_while_recording(cell_dir: Path, tmp_path: Path,
                                                  monkeypatch, capsys) -> None:
    """``[cell] cpu_latency_us``: the recorder holds the request during the cycles only;
    one it cannot make is refused in one sentence (exit 2) before any motion."""
    import struct

    from drivers.realtime import cpu_latency
    toml = cell_dir / "cell.toml"
    toml.write_text(toml.read_text().replace("[cell]\n", "[cell]\ncpu_latency_us = 0\n", 1))
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(struct.pack("=i", 2_000_000_000))
    monkeypatch.setattr(cpu_latency, "DEVICE", dev)
    writes: list[bytes] = []
    real_write = os.write
    monkeypatch.setattr(os, "write", lambda fd, b: writes.append(bytes(b)) or real_write(fd, b))
    out = tmp_path / "lat.parquet"
    res = _recording(cell_dir, out).run()
    assert res.ok, res.sentence()
    assert struct.pack("=i", 0) in writes and dev.read_bytes()[:4] == struct.pack("=i", 0)
    timing = session_meta(out)["timing"]  # the session says what it was recorded under
    assert (timing["cpu_latency_us"], timing["rt_priority"]) == (0, None)  # rt_priority unset: null
    monkeypatch.setattr(cpu_latency, "DEVICE", tmp_path / "absent")
    code = main(["record", "--traj", "short", "--config", str(toml), "--sim", "--rate",
                 str(RATE), "--out", str(tmp_path / "refused.parquet"), "--no-progress"])
    assert code == 2 and not (tmp_path / "refused.parquet").exists()
    err = capsys.readouterr().err
    assert "cannot request a CPU latency of 0 us" in err and "Traceback" not in err


def test_a_skipped_sync_slot_leaves_a_gap_in_cycle(cell_dir: Path, tmp_path: Path) -> None:
    """SESSION_FORMAT: ``cycle`` is the slot of the nominal SYNC grid. A master stalled for
    2.5 periods before every 100th cycle skips at least one slot there each time: ``cycle``
    steps over the skipped slots, so ``t`` stays near ``t0 + cycle·period`` to the end
    (with a contiguous counter it would drift a period or more per stall)."""
    out = tmp_path / "m.parquet"
    rec = _recording(cell_dir, out, inject=(f"master_stall:at=100:every=100:ms={2.5e3 / RATE}",))
    res = rec.run()
    assert res.ok, res.sentence()
    frame = read_session_checked(out)
    meta = session_meta(out)
    cycle = frame["cycle"].to_numpy()
    step = np.diff(cycle)
    assert np.all(step >= 1)
    # setpoints k = 99, 199, ... (0-based) waited for the stall: the row before each is
    # followed by a gap of one skipped slot or more
    stalls = len(range(99, rec.n_cycles, 100))
    assert stalls >= 4
    assert int(np.sum(step > 1)) >= stalls and int(np.sum(step - 1)) >= stalls
    master = frame["t_master"].to_numpy() if "t_master" in frame else frame["t"].to_numpy()
    drift = (master[-1] - master[0]) * RATE - (cycle[-1] - cycle[0])
    assert abs(drift) < 1.5, drift  # periods: no stall left the counter behind the clock
    assert meta["timing"]["skipped_sync_slots"] >= stalls
    assert meta["timing"]["sync_producer"] == "master"
    assert meta["lost_cycles"] == int(np.sum(step - 1))  # counted once, not twice
