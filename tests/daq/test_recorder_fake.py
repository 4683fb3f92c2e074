"""daq.recorder against a bus-free stand-in cell: stream, phases, every stop path."""

from __future__ import annotations

import functools
import threading
from pathlib import Path

import numpy as np
import pytest

from daq.config import load_config
from daq.errors import LimitViolation
from daq.journal import journal_path
from daq.recorder import Recording, RecordRequest, prepare
from drivers import errors as de

from .conftest import Q0, short_fourier
from .fakecell import FakeCell
from .helpers import read_session_checked, session_meta

RATE = 100.0


def _recording(cell_dir: Path, out: Path, **cell_kw) -> tuple[Recording, list[FakeCell]]:
    cfg = load_config(cell_dir / "cell.toml", env={}, overrides={"cell.rate_hz": RATE})
    plan = prepare(RecordRequest(config=cfg, traj="short", out=out, rest_s=0.3))
    made: list[FakeCell] = []

    def factory(*a, **kw):
        c = FakeCell(*a, **kw, **cell_kw)
        made.append(c)
        return c

    return Recording(plan, cell_factory=factory), made


def test_completed_stream_and_session(cell_dir: Path, tmp_path: Path) -> None:
    q_start = Q0 + np.array([0.1, -0.1, 0.05, 0.2, -0.1, 0.3])
    out = tmp_path / "s.parquet"
    rec, made = _recording(cell_dir, out, q0=q_start)
    res = rec.run()
    assert res.ok and res.stop_reason == "completed", res.sentence()
    cell = made[0]
    assert cell.shutdowns >= 1 and cell.quick_stops == 0
    sent = np.array(cell.sent)
    np.testing.assert_allclose(sent[0], q_start, atol=1e-12)  # approach starts at the pose
    frame = read_session_checked(out)
    assert len(frame) == len(sent) == rec.n_cycles == res.rows
    meta = session_meta(out)
    assert meta["stop_reason"] == "completed" and meta["source"] == "daq"
    assert [j["name"] for j in meta["joints"]] == [f"joint{i}" for i in range(1, 7)]
    assert meta["rate_hz"] == RATE and meta["bus"]["interface"] == "virtual"
    assert meta["trajectory"]["file"] == "short.traj.json"
    ph = meta["phases"]
    assert ph["approach"][0] == 0 and ph["trajectory"][0] == ph["approach"][1] + 1
    assert ph["rest"][1] == len(frame) - 1
    # the trajectory phase lasts the trajectory's 2 s, the rest 0.3 s
    assert ph["trajectory"][1] - ph["trajectory"][0] + 1 == pytest.approx(2.0 * RATE, abs=1)
    assert ph["rest"][1] - ph["rest"][0] + 1 == pytest.approx(0.3 * RATE, abs=1)
    traj_rows = frame[frame["phase"] == "trajectory"]
    start = short_fourier().start_pose
    np.testing.assert_allclose(traj_rows[[f"q{i}" for i in range(1, 7)]].iloc[0], start,
                               atol=1e-5)
    np.testing.assert_allclose(frame["t"], np.arange(len(frame)) / RATE)
    assert not journal_path(out).exists()


@pytest.mark.parametrize(
    ("fault", "reason"),
    [
        (de.HeartbeatLost("drive 2 heartbeat lost", node_id=2), "heartbeat_lost"),
        (de.EmergencyReceived("drive 3 EMCY 0x2310", node_id=3, code=0x2310), "emergency"),
        (de.DriveFaulted("drive 1 in FAULT", node_id=1, statusword=0x0218), "drive_fault"),
        (de.FollowingError("drive 4 following error", node_id=4), "following_error"),
        (de.SetpointLate("the setpoint of cycle 156 had not left the host", cycle=156),
         "setpoint_late"),
        (de.BusError("bus off"), "bus_error"),
        (ValueError("a bug in our own code"), "error"),
    ],
)
def test_fault_keeps_data(cell_dir: Path, tmp_path: Path, fault: BaseException,
                          reason: str) -> None:
    out = tmp_path / "f.parquet"
    rec, made = _recording(cell_dir, out, q0=Q0, fault_at=157, fault=fault)
    res = rec.run()
    assert not res.ok and res.stop_reason == reason
    assert res.rows == 158
    assert made[0].quick_stops >= 1 and made[0].shutdowns >= 1
    meta = session_meta(out)
    assert meta["stop_reason"] == reason and str(fault) in meta["stop_detail"]
    assert len(read_session_checked(out)) == 158
    assert reason in res.sentence() and "158 samples kept" in res.sentence()


def test_dropped_tpdos_become_invalid_rows(cell_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "d.parquet"
    rec, _ = _recording(cell_dir, out, q0=Q0, drop=(10, 11, 200))
    res = rec.run()
    assert res.ok and res.invalid_rows == 3
    frame = read_session_checked(out)
    assert list(np.flatnonzero(~frame["valid"].to_numpy())) == [10, 11, 200]
    assert frame["q2"].isna().sum() == 3 and frame["q1"].isna().sum() == 0
    assert session_meta(out)["invalid_rows"] == 3


def test_request_stop_from_another_thread(cell_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "c.parquet"
    rec, _ = _recording(cell_dir, out, q0=Q0)
    hits = []

    def slow(s) -> None:
        hits.append(s.cycle)
        if s.cycle == 30:
            threading.Thread(target=functools.partial(rec.request_stop, "operator")).start()
            threading.Event().wait(0.05)

    rec.on_cycle = slow
    res = rec.run()
    assert res.stop_reason == "stop_requested"
    assert res.rows == len(hits) and 30 < res.rows < rec.n_cycles
    assert session_meta(out)["stop_reason"] == "stop_requested"


def test_approach_beyond_limit_is_bad_input_and_nothing_sent(cell_dir: Path,
                                                             tmp_path: Path) -> None:
    q_bad = Q0.copy()
    q_bad[1] = 0.5  # joint 2 above its upper limit (-0.17 rad)
    out = tmp_path / "a.parquet"
    rec, made = _recording(cell_dir, out, q0=q_bad)
    with pytest.raises(LimitViolation):
        rec.run()
    assert made[0].sent == [] and not made[0].started and made[0].shutdowns >= 1
    assert not out.exists() and not journal_path(out).exists()


def test_journal_failure_stops_the_motion(cell_dir: Path, tmp_path: Path, monkeypatch) -> None:
    from daq.journal import JournalWriter

    real = JournalWriter._write
    calls = []

    def failing(self, buf) -> None:
        calls.append(buf.k)
        if len(calls) > 2:
            raise OSError(28, "No space left on device")
        real(self, buf)

    monkeypatch.setattr(JournalWriter, "_write", failing)
    out = tmp_path / "j.parquet"
    rec, made = _recording(cell_dir, out, q0=Q0)

    def slow(_s) -> None:
        threading.Event().wait(0.001)  # let the writer thread run between cycles

    rec.on_cycle = slow
    res = rec.run()
    assert res.stop_reason == "journal_failed", res.sentence()
    assert made[0].quick_stops >= 1
    assert len(made[0].sent) < rec.n_cycles
    # the batches on disk became a session (too short to identify, but kept)
    assert res.rows == 20 and session_meta(out)["stop_reason"] == "journal_failed"


def test_periods_repeat_the_trajectory(cell_dir: Path, tmp_path: Path) -> None:
    cfg = load_config(cell_dir / "cell.toml", env={}, overrides={"cell.rate_hz": RATE})
    out = tmp_path / "p.parquet"
    plan = prepare(RecordRequest(config=cfg, traj="short", out=out, rest_s=0.0, periods=3))
    res = Recording(plan, cell_factory=lambda *a, **kw: FakeCell(*a, **kw, q0=Q0)).run()
    assert res.ok
    meta = session_meta(out)
    ph = meta["phases"]
    assert ph["trajectory"][1] - ph["trajectory"][0] + 1 == pytest.approx(3 * 2.0 * RATE, abs=1)
    assert meta["trajectory"] == {"kind": "fourier", "name": "short", "file": "short.traj.json",
                                  "periods": 3, "duration_s": pytest.approx(6.0)}
