"""Time truth of daq sessions: ``t`` is the drives' latch time, so a late master (an
injected ``master_stall``) changes neither the time base nor the identified parameters."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from daq.config import load_config
from daq.recorder import Recording, RecordRequest, prepare

pytest.importorskip("drivers.sim.cell")

RATE = 200.0
STALL = "master_stall:at=400:every=400:ms=50"  # 50 ms every 2 s at 200 Hz


def _excitation(period_s: float = 4.0):
    """A rest-to-rest 5-harmonic Fourier trajectory about the RH06 rest pose, seeded."""
    from daq.traj.fourier import FourierTrajectory

    from .conftest import Q0

    rng = np.random.default_rng(7)
    harmonics = np.arange(1, 6)
    a = rng.uniform(-1, 1, (6, 5)) * 0.15 / harmonics
    b = rng.uniform(-1, 1, (6, 5)) * 0.15 / harmonics
    a[:, -1] -= a.sum(axis=1)  # q(0) = q0: sum a = 0
    b[:, -1] -= (b * harmonics).sum(axis=1) / 5  # dq(0) = 0: sum l b = 0
    return FourierTrajectory(2 * np.pi / period_s, a, b, Q0)


def _record(cell_dir: Path, out: Path, inject: tuple[str, ...] = ()) -> Path:
    from daq.traj.io import save_trajectory

    save_trajectory(_excitation(), cell_dir / "excite.traj.json")
    cfg = load_config(cell_dir / "cell.toml", env={}, overrides={"cell.rate_hz": RATE})
    req = RecordRequest(config=cfg, traj="excite", out=out, sim=True, inject=inject,
                        periods=2, rest_s=0.2)
    res = Recording(prepare(req)).run()
    assert res.stop_reason == "completed", res.stop_detail
    return out


def _wls(session: Path, out_dir: Path, cell_dir: Path) -> dict:
    from ident.pipeline import run

    result = run(session, robot_urdf=cell_dir / "rh06.urdf", out_dir=out_dir,
                 methods=("wls",), progress=False, plots=False, phase="trajectory")
    return dict(result["methods"]["wls"])


def test_master_stall_changes_neither_t_nor_the_identified_parameters(
        cell_dir: Path, tmp_path: Path) -> None:
    quiet = _record(cell_dir, tmp_path / "quiet.parquet")
    stalled = _record(cell_dir, tmp_path / "stalled.parquet", (STALL,))
    meta = json.loads(pq.read_schema(stalled).metadata[b"dynid"])
    timing = meta["timing"]
    assert timing["t_source"] == "drive_latch"
    assert timing["skipped_sync_slots"] >= 3 * 9  # every stall skipped ~10 slots
    frame = pq.read_table(stalled).to_pandas()
    # the simulated drives' clock counts SYNCs (one period per SYNC received): t sits on
    # its grid, while cycle, the master's slot, steps over the slots it skipped
    np.testing.assert_allclose(np.diff(frame["t"]), 1 / RATE, atol=1e-6)
    assert int(np.sum(np.diff(frame["cycle"]) - 1)) == timing["skipped_sync_slots"]
    assert timing["ambiguous_answers"] == 0 and timing["stale_rows"] == 0
    chain = meta["joints"][0]
    assert chain["torque_source"] == "current" and chain["kt_nm_per_a"] > 0
    assert chain["values_from"]["kt_nm_per_a"] == "config"
    assert {"rated_current_a", "gear_ratio", "efficiency"} <= set(chain["values_from"])
    assert np.max(np.diff(frame["t_master"])) > 0.05  # the master really was late
    a = _wls(quiet, tmp_path / "r_quiet", cell_dir)
    b = _wls(stalled, tmp_path / "r_stalled", cell_dir)
    base_a, base_b = np.array(a["base"]), np.array(b["base"])
    std = np.hypot(np.array(a["base_std"]), np.array(b["base_std"]))
    assert np.all(std > 0)
    worst = np.max(np.abs(base_a - base_b) / std)
    assert worst < 1.0, worst  # within their standard deviations
    ratio = np.array(b["train_rms"]) / np.array(a["train_rms"])
    assert np.all(ratio < 1.2), ratio


def _table(cycles, t_master, **extra):
    import pyarrow as pa

    m = len(cycles)
    cols = {"cycle": pa.array(cycles, pa.int64()), "t_master": pa.array(t_master),
            "phase": pa.array([1] * m, pa.int8()), "valid": pa.array([True] * m)}
    for name in ("q_cmd1", "q1", "cur1", "tau1"):
        cols[name] = pa.array(np.zeros(m))
    cols["enc1"] = pa.array([0] * m, pa.int64())
    cols["status1"] = pa.array([0x27] * m, pa.uint16())
    cols.update({k: pa.array(v) for k, v in extra.items()})
    return pa.table(cols)


def test_session_t_comes_from_the_best_clock_and_timing_says_which() -> None:
    from daq.session_writer import frame_from_table, timing_block

    period = 1 / RATE
    cycles = np.arange(6)
    master = np.array([0.0, 0.005, 0.060, 0.065, 0.070, 0.075])  # a 50 ms stall
    latch = cycles * period
    latch[[0, 3]] = np.nan  # two TPDO2s missing: filled over the cycle counter
    stale = np.array([False, False, True, False, False, False])
    frame = frame_from_table(_table(cycles, master, t_latch=latch, stale=stale), RATE)
    assert frame.attrs["t_source"] == "drive_latch"
    np.testing.assert_allclose(frame["t"], cycles * period, atol=1e-12)
    np.testing.assert_allclose(frame["t_master"], master)
    assert list(frame["valid"]) == [True, True, False, True, True, True]  # stale: invalid
    tb = timing_block(frame, RATE)
    assert tb["t_source"] == "drive_latch" and tb["period_s"] == period
    assert tb["skipped_sync_slots"] == 10 and tb["stale_rows"] == 1
    assert tb["stamp_jitter_s"]["max"] < 1e-12
    # the bus's SYNC echo stamps, no latch clock: t from the echoes
    bus = cycles * period * (1 + 3e-4)
    frame = frame_from_table(_table(cycles, master, t_bus=bus, t_latch=np.full(6, np.nan)),
                             RATE)
    assert frame.attrs["t_source"] == "bus_sync_stamp"
    np.testing.assert_allclose(frame["t"], bus)
    # neither: the master's clock, its stall in the jitter figures
    frame = frame_from_table(_table(cycles, master), RATE)
    assert frame.attrs["t_source"] == "master_clock"
    assert timing_block(frame, RATE)["stamp_jitter_s"]["max"] == pytest.approx(0.05)


def test_a_reading_at_its_clipping_limit_is_flagged_and_a_stretch_of_it_refused(
        cell_dir: Path, tmp_path: Path) -> None:
    """Max torque 0x6072 = 30 % of rated: joint 2 holding the arm against gravity needs
    about 43 %, so the drive limits its torque and the current reading sits at the limit.

    The simulated plant is physical: a torque-limited joint sags under the arm, so the
    following-error limit is widened here to let the clipping check speak first."""
    from drivers.cycle.loop import SyncLoop

    eds = cell_dir / "gsk_150sjtrg.eds"
    text = eds.read_text()
    head, sep, rest = text.partition("[6072]\n")
    body, blank, tail = rest.partition("\n\n")
    body = "\n".join("DefaultValue=300" if ln.startswith("DefaultValue=") else ln
                     for ln in body.split("\n"))
    eds.write_text(head + sep + body + blank + tail)
    toml = cell_dir / "cell.toml"
    toml.write_text(toml.read_text().replace("following_error_rad = 0.1",
                                             "following_error_rad = 1.0"))
    out = tmp_path / "clipped.parquet"
    cfg = load_config(cell_dir / "cell.toml", env={}, overrides={"cell.rate_hz": RATE})
    req = RecordRequest(config=cfg, traj="short", out=out, sim=True, rest_s=0.2)
    res = Recording(prepare(req)).run()
    assert res.stop_reason == "torque_clipped", res.stop_detail
    # joint 2 cannot hold the arm; as it sags, joint 3 (rated 4 A) reaches its limit too
    named = [k for k in (2, 3) if f"joint{k}" in res.stop_detail]
    assert "clipping limit" in res.stop_detail and named, res.stop_detail
    k = named[0]
    frame = pq.read_table(out).to_pandas()
    assert len(frame) <= SyncLoop.MAX_CLIPPED_CYCLES + 5  # refused within the stretch
    assert frame["clipped"].sum() >= SyncLoop.MAX_CLIPPED_CYCLES
    rated = {2: 7.5, 3: 4.0}[k]
    tail = np.abs(frame[f"cur{k}"].to_numpy()[-SyncLoop.MAX_CLIPPED_CYCLES:])
    assert np.allclose(tail, 0.301 * rated, atol=0.01), tail
    meta = json.loads(pq.read_schema(out).metadata[b"dynid"])
    assert meta["timing"]["clipped_rows"] == int(frame["clipped"].sum())
    assert meta["stop_reason"] == "torque_clipped" and "clipping limit" in meta["stop_detail"]


def test_a_late_sync_is_no_skipped_slot_in_a_journal_whose_cycle_is_the_grid_slot() -> None:
    """A loaded master sent one SYNC 0.6 periods late and the next on time: no slot was
    skipped, and ``cycle`` (the grid's slot) has no gap. The master-clock fallback, for
    journals whose ``cycle`` counted SYNCs sent, would call that gap of 1.6 periods a
    skipped slot; it counts only for them."""
    from daq.session_writer import frame_from_table, skipped_sync_slots

    period = 1 / RATE
    cycles = np.arange(6)
    master = cycles * period
    master[3] += 0.6 * period
    frame = frame_from_table(_table(cycles, master), RATE)
    assert skipped_sync_slots(frame, RATE) == 1  # a journal of SYNCs sent: its clock decides
    frame.attrs["cycle_is_slot"] = True
    assert skipped_sync_slots(frame, RATE) == 0
    gap = frame_from_table(_table(np.array([0, 1, 2, 4, 5, 6]), master), RATE)
    gap.attrs["cycle_is_slot"] = True
    assert skipped_sync_slots(gap, RATE) == 1


def test_the_recorders_journal_says_its_cycle_is_the_grid_slot(
        cell_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import daq.recorder
    from daq.journal_format import CYCLE_KEY, CYCLE_SYNC_SLOT
    from daq.journal_read import read_journal

    headers: list[dict] = []
    original = daq.recorder.session_from_journal

    def spy(journal, out, **kw):  # the journal as the writer is handed it
        headers.append(read_journal(Path(journal)).header)
        return original(journal, out, **kw)

    monkeypatch.setattr(daq.recorder, "session_from_journal", spy)
    _record(cell_dir, tmp_path / "s.parquet")
    assert headers and headers[0].get(CYCLE_KEY) == CYCLE_SYNC_SLOT
