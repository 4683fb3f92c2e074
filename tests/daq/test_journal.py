"""daq.journal + daq.recover: cut anywhere, recover every complete batch."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet
import pytest

from daq.errors import JournalError
from daq.journal import JournalWriter, Phase, journal_path, read_journal
from daq.recover import default_output, recover

from .helpers import fake_samples, read_session_checked, session_meta

RATE = 1000.0  # 100-row batches


def _write(path: Path, n_cycles: int, drop_every: int = 0) -> list:
    samples = fake_samples(n_cycles, drop_every=drop_every)
    with JournalWriter(path, 6, RATE, header={"session": {"source": "daq", "joints": [
            {"name": f"joint{i}"} for i in range(1, 7)]}}) as w:
        for k, s in enumerate(samples):
            w.append(s, Phase.APPROACH if k < 100 else Phase.TRAJECTORY)
    assert w.error is None
    return samples


def _batch_ends(data: bytes) -> list[int]:
    """Byte offsets at which each message (schema, then batches) of a stream ends."""
    buf = pa.BufferReader(data)
    ends = []
    while True:
        try:
            msg = pa.ipc.read_message(buf)
        except (OSError, EOFError, pa.ArrowInvalid, StopIteration):
            break
        if msg is None:
            break
        ends.append(buf.tell())
    return ends


def test_round_trip_complete(tmp_path: Path) -> None:
    j = journal_path(tmp_path / "s.parquet")
    assert j.name == "s.parquet.journal.arrows"
    samples = _write(j, 1050, drop_every=10)
    c = read_journal(j)
    assert c.table.num_rows == 1050 and c.complete and c.n_joints == 6
    assert c.header["rate_hz"] == RATE
    np.testing.assert_array_equal(c.table.column("cycle").to_numpy(), np.arange(1050))
    q2 = c.table.column("q2").to_numpy(zero_copy_only=False)
    assert np.isnan(q2[9]) and q2[8] == samples[8].q[1]
    assert c.table.column("enc2").null_count == 105
    assert c.table.column("valid").to_numpy(zero_copy_only=False).sum() == 1050 - 105

    out, rows = recover(j)
    assert out == tmp_path / "s.parquet" and rows == 1050
    assert not j.exists()
    frame = read_session_checked(out)
    assert len(frame) == 1050
    np.testing.assert_allclose(frame["t"].to_numpy(), np.arange(1050) / RATE)
    assert frame["valid"].sum() == 1050 - 105
    assert list(frame["phase"][:2]) == ["approach", "approach"]
    assert frame["phase"].iloc[-1] == "trajectory"
    meta = session_meta(out)
    assert meta["stop_reason"] == "recovered"
    assert meta["phases"] == {"approach": [0, 99], "trajectory": [100, 1049]}
    assert meta["invalid_rows"] == 105 and meta["lost_cycles"] == 0
    assert np.isnan(frame["tau2"].iloc[9]) and frame["enc2"].isna().sum() == 105


def test_truncated_at_random_offsets(tmp_path: Path) -> None:
    j = tmp_path / "full.journal.arrows"
    _write(j, 1050)
    data = j.read_bytes()
    ends = _batch_ends(data)
    assert len(ends) >= 13  # schema + empty header batch + 11 batches (+ end marker)
    schema_end, batch_ends = ends[1], ends[2:13]
    rng = np.random.default_rng(42)
    offsets = list(rng.integers(schema_end, len(data), size=25)) + batch_ends[:3] + [
        schema_end, len(data) - 1]
    for k, off in enumerate(offsets):
        cut = tmp_path / f"cut{k}.parquet.journal.arrows"
        cut.write_bytes(data[:off])
        complete = sum(e <= off for e in batch_ends)
        expected = min(1050, 100 * complete)
        out, rows = recover(cut)
        assert rows == expected, (off, complete)
        if expected == 0:  # the header alone: an empty session
            assert len(pa.parquet.read_table(out)) == 0
            continue
        frame = read_session_checked(out)
        np.testing.assert_array_equal(frame["cycle"].to_numpy(), np.arange(expected))


def test_cut_inside_header_is_refused(tmp_path: Path) -> None:
    j = tmp_path / "x.journal.arrows"
    _write(j, 10)
    data = j.read_bytes()
    j.write_bytes(data[: _batch_ends(data)[0] - 5])
    with pytest.raises(JournalError, match="header"):
        recover(j)
    assert j.exists()


def test_not_a_journal_and_missing(tmp_path: Path) -> None:
    bad = tmp_path / "bad.journal.arrows"
    bad.write_bytes(b"hello world, not arrow")
    with pytest.raises(JournalError, match=str(bad)):
        read_journal(bad)
    with pytest.raises(JournalError, match="does not exist"):
        recover(tmp_path / "none.journal.arrows")


def test_recover_refuses_existing_output(tmp_path: Path) -> None:
    j = tmp_path / "r.parquet.journal.arrows"
    _write(j, 300)
    out = default_output(j)
    out.write_bytes(b"precious")
    with pytest.raises(JournalError, match="refusing"):
        recover(j)
    assert out.read_bytes() == b"precious" and j.exists()
    _, rows = recover(j, force=True, keep_journal=True)
    assert rows == 300 and j.exists()


def test_journal_never_overwrites(tmp_path: Path) -> None:
    j = tmp_path / "e.journal.arrows"
    j.write_bytes(b"old")
    with pytest.raises(FileExistsError):
        JournalWriter(j, 6, RATE)
    assert j.read_bytes() == b"old"


def test_partial_batch_reaches_disk_while_idle(tmp_path: Path, monkeypatch) -> None:
    """A crash while the recorder waits: what was appended is already on disk."""
    monkeypatch.setattr(JournalWriter, "IDLE_FLUSH_S", 0.02)
    j = tmp_path / "i.journal.arrows"
    w = JournalWriter(j, 6, RATE)
    for s in fake_samples(30):
        w.append(s)
    deadline = time.monotonic() + 5
    while w.rows_written < 30 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert read_journal(j).table.num_rows == 30  # read while still open: no end marker
    w.close()
    w.close()  # idempotent
    with pytest.raises(JournalError, match="closed"):
        w.append(fake_samples(1)[0])


def test_writer_keeps_up_with_1000_cycles_per_second(tmp_path: Path) -> None:
    j = tmp_path / "k.journal.arrows"
    samples = fake_samples(1000)
    backlog = []
    with JournalWriter(j, 6, RATE) as w:
        t0 = time.perf_counter()
        for k, s in enumerate(samples):
            while time.perf_counter() < t0 + k / RATE:
                pass
            w.append(s)
            if k % 100 == 99:
                backlog.append(k + 1 - w.rows_written)
    assert read_journal(j).table.num_rows == 1000
    # never more than half a second of samples waiting for the disk
    assert max(backlog) < 500, backlog


def test_writer_failure_is_reported_and_earlier_batches_kept(tmp_path: Path,
                                                             monkeypatch) -> None:
    from daq.errors import RecordingError

    j = tmp_path / "full-disk.journal.arrows"
    real = JournalWriter._write
    calls = []

    def failing(self, buf) -> None:
        calls.append(buf.k)
        if len(calls) > 3:
            raise OSError(28, "No space left on device")
        real(self, buf)

    monkeypatch.setattr(JournalWriter, "_write", failing)
    w = JournalWriter(j, 6, RATE)
    samples = fake_samples(2000)
    with pytest.raises(RecordingError, match="No space left"):
        for s in samples:
            w.append(s)
            if w.error is None:
                time.sleep(0.0002)
    w.close()
    assert isinstance(w.error, OSError)
    assert read_journal(j).table.num_rows == 300  # the three batches written before


@pytest.mark.parametrize("broken", [False, True])
def test_session_time_is_the_master_clock(tmp_path: Path, broken: bool) -> None:
    rng = np.random.default_rng(7)
    samples = fake_samples(400)
    t = np.arange(400) / RATE + rng.uniform(0, 2e-4, 400) + 5.0  # jittered master clock
    if broken:
        t[200] = t[199]  # a clock that stood still once
    for s, ti in zip(samples, t, strict=True):
        s.t = float(ti)
    j = tmp_path / "c.parquet.journal.arrows"
    with JournalWriter(j, 6, RATE, header={"session": {"joints": [
            {"name": f"joint{i}"} for i in range(1, 7)]}}) as w:
        for s in samples:
            w.append(s)
    out, _ = recover(j)
    frame = read_session_checked(out)
    np.testing.assert_allclose(frame["t_cycle"], np.arange(400) / RATE)
    meta = session_meta(out)
    if broken:
        assert meta["t_source"] == "sync_counter"
        np.testing.assert_allclose(frame["t"], frame["t_cycle"])
    else:
        assert meta["t_source"] == "master_clock"
        np.testing.assert_allclose(frame["t"], t - t[0])


def test_fsync_at_least_every_period(tmp_path: Path, monkeypatch) -> None:
    import daq.journal as jmod

    real = jmod.os.fsync
    times: list[float] = []

    def counting(fd: int) -> None:
        times.append(time.monotonic())
        real(fd)

    monkeypatch.setattr(jmod.os, "fsync", counting)
    monkeypatch.setattr(JournalWriter, "FSYNC_PERIOD_S", 0.1)
    j = tmp_path / "s.journal.arrows"
    w = JournalWriter(j, 6, RATE)
    assert len(times) == 2  # the header, then its name (the folder), durable before any sample
    t0 = time.monotonic()
    for k, s in enumerate(fake_samples(800)):
        while time.monotonic() < t0 + k / RATE:
            time.sleep(0.0005)
        w.append(s)
    w.close()
    gaps = np.diff([t0, *times[2:]])
    assert len(times) >= 6
    assert gaps.max() < 0.1 + 0.25  # one period plus scheduling slack on a shared box


def test_skipped_slots_from_sample_times() -> None:
    from daq.session_writer import skipped_slots

    t = np.arange(10) / 100.0
    assert skipped_slots(t, 100.0) == 0
    t2 = np.concatenate([t, 0.09 + np.array([0.03, 0.04, 0.1])])  # 2 slots, then 5 slots
    assert skipped_slots(t2, 100.0) == 2 + 5
    jitter = t + np.array([0, 4e-3, 0, 4e-3, 0, 0, 0, 0, 0, 0])  # late, not skipped
    assert skipped_slots(jitter, 100.0) == 0


def test_recover_refuses_a_journal_being_written(tmp_path: Path) -> None:
    j = tmp_path / "live.parquet.journal.arrows"
    w = JournalWriter(j, 6, RATE, header={"joint_names": [f"joint{i}" for i in range(1, 7)]})
    try:
        for s in fake_samples(300):
            w.append(s)
        with pytest.raises(JournalError, match="still writing"):
            recover(j)
        assert j.exists() and not (tmp_path / "live.parquet").exists()
    finally:
        w.close()
    _, rows = recover(j)  # once the writer is gone, recovery works
    assert rows == 300


def test_writer_wakes_once_per_batch_not_per_cycle(tmp_path: Path, monkeypatch) -> None:
    """The SYNC loop hands whole batches over: the writer converts 100 rows per wake-up."""
    import daq.journal as jmod

    sizes: list[int] = []
    real = jmod._Buffer.add

    def counting(self, items, pause=lambda: None) -> None:
        sizes.append(len(items))
        real(self, items, pause)

    monkeypatch.setattr(jmod._Buffer, "add", counting)
    j = tmp_path / "w.journal.arrows"
    with JournalWriter(j, 6, RATE) as w:  # 100-row batches
        for s in fake_samples(350):
            w.append(s)
        deadline = time.monotonic() + 5
        while w.rows_written < 300 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sizes == [100, 100, 100]  # the last 50 still wait for their batch
    assert sizes == [100, 100, 100, 50]  # close writes them
    np.testing.assert_array_equal(read_journal(j).table.column("cycle").to_numpy(),
                                  np.arange(350))


def test_writer_lets_go_of_the_interpreter_lock_between_column_groups(tmp_path: Path,
                                                                     monkeypatch) -> None:
    """Converting a batch is hundreds of microseconds of Python holding the interpreter
    lock: the writer pauses (time.sleep, which frees the lock) between column groups, so a
    SYNC loop waiting for the lock waits at most for one group, not for a whole batch."""
    import daq.journal as jmod

    calls: list[str] = []
    real_add, real_batch = jmod._Buffer.add, jmod._Buffer.batch

    def add(self, items, pause=lambda: None) -> None:
        calls.append("add")
        real_add(self, items, lambda: (calls.append("pause"), pause()))

    def batch(self, schema, pause=lambda: None):
        calls.append("batch")
        return real_batch(self, schema, lambda: (calls.append("pause"), pause()))

    slept: list[float] = []
    real_sleep = time.sleep
    monkeypatch.setattr(jmod._Buffer, "add", add)
    monkeypatch.setattr(jmod._Buffer, "batch", batch)
    monkeypatch.setattr(jmod.time, "sleep", lambda s: (slept.append(s), real_sleep(s)))
    from drivers.realtime.interpreter import realtime_interpreter

    with realtime_interpreter(None, False), \
            JournalWriter(tmp_path / "y.journal.arrows", 6, RATE) as w:  # a run's batches
        for s in fake_samples(100):
            w.append(s)
    runs = "".join("P" if c == "pause" else c[0] for c in calls)
    # one pause before the joint columns and one after each float field (4) while adding,
    # one after each of the 6 joints' columns while converting
    assert "aPPPPP" in runs and "b" + "P" * 6 in runs, runs
    pause_s = JournalWriter.YIELD_S
    assert pause_s and slept.count(pause_s) >= 11
    slept.clear()  # outside a run nobody waits for the lock: the pauses sleep not
    with JournalWriter(tmp_path / "x.journal.arrows", 6, RATE) as w:
        for s in fake_samples(100):
            w.append(s)
    assert pause_s not in slept and "aPPPPP" in "".join(
        "P" if c == "pause" else c[0] for c in calls)
    monkeypatch.setattr(JournalWriter, "YIELD_S", None)  # None: the pauses sleep no more
    slept.clear()
    with realtime_interpreter(None, False), \
            JournalWriter(tmp_path / "z.journal.arrows", 6, RATE) as w:
        for s in fake_samples(100):
            w.append(s)
    assert pause_s not in slept
    assert read_journal(tmp_path / "z.journal.arrows").table.num_rows == 100


def test_writer_converts_while_the_loop_waits_for_its_next_slot(tmp_path: Path,
                                                                monkeypatch) -> None:
    """Where the SYNC loop offers its waits (drivers.realtime.interpreter.quiet_windows), a full
    batch
    is not converted before the loop waits; one that finds no wait for QUIET_MAX_WAIT_S
    is converted anyway (a loop with no time to spare does not starve the writer)."""
    from drivers.realtime.interpreter import quiet_windows, realtime_interpreter

    monkeypatch.setattr(JournalWriter, "QUIET_MAX_WAIT_S", 30.0)

    def written_within(w: JournalWriter, rows: int, seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while w.rows_written < rows and time.monotonic() < deadline:
            time.sleep(0.005)
        return w.rows_written >= rows

    with realtime_interpreter(None, False), quiet_windows.offers(), \
            JournalWriter(tmp_path / "q.journal.arrows", 6, RATE) as w:
        samples = fake_samples(200)
        for s in samples[:100]:  # one full batch, handed to the writer
            w.append(s)
        assert not written_within(w, 100, 0.2)  # the loop never waited: nothing converted
        quiet_windows.open(time.perf_counter() + 30.0)  # the loop waits for its slot
        assert written_within(w, 100, 10.0)
        quiet_windows.close()
        monkeypatch.setattr(JournalWriter, "QUIET_MAX_WAIT_S", 0.01)
        for s in samples[100:]:  # no wait comes: converted all the same
            w.append(s)
        assert written_within(w, 200, 10.0)
    assert read_journal(tmp_path / "q.journal.arrows").table.num_rows == 200


def test_idle_flushes_racing_hand_overs_keep_every_row_in_order(tmp_path: Path,
                                                                 monkeypatch) -> None:
    monkeypatch.setattr(JournalWriter, "IDLE_FLUSH_S", 0.001)
    rng = np.random.default_rng(3)
    j = tmp_path / "r.journal.arrows"
    samples = fake_samples(1500, drop_every=7)
    with JournalWriter(j, 6, RATE) as w:
        for s in samples:
            w.append(s)
            if rng.random() < 0.02:
                time.sleep(float(rng.uniform(0.0, 0.003)))  # the writer flushes a partial batch
    assert w.error is None and w.batches_written > 15  # partial batches did happen
    t = read_journal(j).table
    np.testing.assert_array_equal(t.column("cycle").to_numpy(), np.arange(1500))
    q3 = t.column("q3").to_numpy(zero_copy_only=False)
    np.testing.assert_array_equal(q3, [s.q[2] for s in samples])
    assert t.column("enc2").null_count == 1500 // 7


def test_header_is_on_disk_before_the_first_sample(tmp_path: Path) -> None:
    """The journal's name appears only with a complete, fsynced header (schema + an empty
    batch): a kill before the first sample leaves a journal ``daq recover`` reads."""
    j = tmp_path / "h.parquet.journal.arrows"
    w = JournalWriter(j, 6, RATE, header={"session": {"joints": [
        {"name": f"joint{i}"} for i in range(1, 7)]}})
    try:
        data = j.read_bytes()  # the writer is still open, no sample appended
        assert len(_batch_ends(data)) == 2  # schema + the empty batch
        c = read_journal(j)
        assert c.table.num_rows == 0 and c.header["rate_hz"] == RATE and c.end is None
        assert [p.name for p in tmp_path.iterdir()] == [j.name]  # no temporary left
    finally:
        w.close()


def test_header_only_journal_recovers_as_an_empty_session(tmp_path: Path) -> None:
    j = tmp_path / "e.parquet.journal.arrows"
    data_dir = tmp_path / "cut"
    data_dir.mkdir()
    w = JournalWriter(j, 6, RATE, header={"session": {"joints": [
        {"name": f"joint{i}"} for i in range(1, 7)]}})
    cut = data_dir / j.name
    cut.write_bytes(j.read_bytes())  # as a kill -9 right after the journal appeared
    w.close()
    out, rows = recover(cut)
    assert rows == 0 and not cut.exists()
    assert len(pa.parquet.read_table(out)) == 0
    assert session_meta(out)["stop_reason"] == "recovered"


def test_end_marker_gives_the_recovered_stop_reason(tmp_path: Path) -> None:
    """A run that completed and died during the final write recovers as completed."""
    j = tmp_path / "c.parquet.journal.arrows"
    samples = fake_samples(250)
    w = JournalWriter(j, 6, RATE, header={"session": {"joints": [
        {"name": f"joint{i}"} for i in range(1, 7)]}})
    for s in samples:
        w.append(s)
    w.close(end={"stop_reason": "completed", "stop_detail": "", "n_cycles_planned": 250})
    assert read_journal(j).end == {"stop_reason": "completed", "stop_detail": "",
                                   "n_cycles_planned": 250}
    out, rows = recover(j)
    assert rows == 250
    meta = session_meta(out)
    assert meta["stop_reason"] == "completed" and meta["n_cycles_planned"] == 250
    assert "recovered from" in meta["stop_detail"]


def test_start_marker_survives_a_kill(tmp_path: Path) -> None:
    """What the recorder learns after the header (the drives' time source) is in the
    journal before the first sample, so a killed run's recovery knows it too."""
    import time as _time

    j = tmp_path / "m.parquet.journal.arrows"
    w = JournalWriter(j, 6, RATE, header={"session": {"joints": [
        {"name": f"joint{i}"} for i in range(1, 7)]}})
    try:
        w.mark_start({"t_source": "drive_latch", "n_cycles_planned": 400})
        for s in fake_samples(150):
            w.append(s)
        deadline = _time.monotonic() + 5
        while read_journal(j).table.num_rows < 100 and _time.monotonic() < deadline:
            _time.sleep(0.01)
        cut = tmp_path / "cut.parquet.journal.arrows"
        cut.write_bytes(j.read_bytes())  # as a kill -9 mid-run: no end marker
    finally:
        w.close()
    c = read_journal(cut)
    assert c.start == {"t_source": "drive_latch", "n_cycles_planned": 400} and c.end is None
    assert c.table.num_rows >= 100
    out, rows = recover(cut)
    assert rows == c.table.num_rows
    assert session_meta(out)["n_cycles_planned"] == 400
