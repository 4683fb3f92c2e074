"""SYNC produced by the bus (python-can's periodic sender), the loop locked to its echo
(drivers.cycle.echo_loop), against the simulated cell on the virtual bus."""

from __future__ import annotations

import itertools
import threading
import time

import can
import numpy as np
import pytest

from drivers.cell.drive_cell import CycleSample, DriveCell
from drivers.cell.supervision import SupervisionSpec
from drivers.cycle.echo_book import EchoBook
from drivers.cycle.guard import SetpointGuard
from drivers.cycle.producer import PeriodicSync, SyncProducer, sync_frames
from drivers.errors import (
    ConfigurationError,
    EmergencyReceived,
    MasterStalled,
    StopRequested,
    UnsafeSetpoint,
)
from drivers.spec import BusSpec

from .conftest import GSK_EDS
from .hung import hung_master
from .test_cell import (  # noqa: F401  (fast: a fixture)
    RATE,
    N,
    Sniffer,
    assert_all_quick_stopped,
    fast,
    guard,
    joints,
    wave,
)

sim_cell = pytest.importorskip("drivers.sim.cell")
sim_faults = pytest.importorskip("drivers.sim.faults")

SYNC = 0x80
PERIOD = 1.0 / RATE

pytestmark = pytest.mark.usefixtures("fast")  # test_cell's shorter cell timeouts

#: master buses that echo: python-can's virtual bus (echo on request), and an adapter with
#: its own drifting clock (tests/drivers/stampbus.py)
ECHO_BUSES = {
    "virtual": ("virtual", {}),
    "skew": ("test_skew", {"offset_s": -0.25, "drift_ppm": 300.0}),
}


@pytest.fixture(params=sorted(ECHO_BUSES))
def echo_bus(request, channel, monkeypatch) -> BusSpec:
    from . import stampbus

    stampbus.register(monkeypatch)
    name, options = ECHO_BUSES[request.param]
    return BusSpec(name, channel, options=options)


@pytest.fixture
def env(channel, echo_bus):
    made = []

    def make(faults=(), js=None, eds=GSK_EDS, **kw):
        js = joints() if js is None else js
        sim = sim_cell.SimCell(BusSpec("virtual", channel), js, eds,
                               faults=sim_faults.FaultPlan(list(faults)))
        sniffer = Sniffer(channel)
        g = kw.pop("guard", None) or guard()
        cell = DriveCell(echo_bus, js, eds, guard=g, sync_producer="bus", **kw)
        made.append((cell, sniffer, sim))
        return cell, sniffer, sim

    yield make
    for cell, sniffer, sim in made:
        cell.shutdown()
        sniffer.close()
        sim.shutdown()


def syncs(sniffer: Sniffer) -> list[tuple[bytes, float]]:
    sniffer.settle()
    with sniffer._lock:
        return [(d, t) for (i, d), t in zip(sniffer.frames, sniffer.stamps, strict=True)
                if i == SYNC]


def assert_sync_silent(sniffer: Sniffer, periods: float = 5.0) -> None:
    """No SYNC on the bus for ``periods`` periods, and no periodic sender thread alive."""
    before = len(syncs(sniffer))
    time.sleep(periods * PERIOD)
    assert len(syncs(sniffer)) == before, "SYNC frames after the stop"
    assert not [t for t in threading.enumerate() if t.name.startswith("Cyclic send task")]


def setpoints_in_force(samples: list[CycleSample], n: int) -> np.ndarray:
    """(rows, drives): which setpoint ``wave(i)`` each drive had at each row's SYNC, checked:
    one row per SYNC (cycle without gaps), every q_cmd exactly a setpoint of the stream,
    per drive never back nor a jump, the drives at most one setpoint apart, the row's
    setpoint index the lowest, from all at 0 to all at the last."""
    assert [s.cycle for s in samples] == list(range(len(samples)))
    table = np.stack([wave(i) for i in range(n)])
    q_cmd = np.stack([s.q_cmd for s in samples])
    idx = np.abs(q_cmd[:, None, :] - table[None, :, :]).argmin(axis=1)
    np.testing.assert_allclose(q_cmd, np.take_along_axis(table, idx, 0), atol=1e-12)
    steps = np.diff(idx, axis=0)
    assert np.all(steps >= 0) and np.all(steps <= 1)
    assert np.all(idx.max(axis=1) - idx.min(axis=1) <= 1)
    assert [s.setpoint_index for s in samples] == idx.min(axis=1).tolist()
    assert np.all(idx[0] == 0) and np.all(idx[-1] == n - 1)
    return idx


def assert_one_row_per_sync(samples: list[CycleSample]) -> None:
    """Row k holds what the drives latched at the run's SYNC k: their clock (SYNC-slaved in
    the simulator) reads k periods; a row without it is an invalid one, and rare."""
    t_latch = np.array([s.t_latch for s in samples])
    k = np.array([s.cycle for s in samples])
    has = np.isfinite(t_latch)
    np.testing.assert_allclose(t_latch[has], k[has] * PERIOD, atol=1e-6)
    assert all(not s.valid for s, h in zip(samples, has, strict=True) if not h)
    # python-can's thread-based sender, late on this shared 2-CPU box, catches up with
    # SYNCs back to back, whose answers are used in no row (drivers.cycle.echo_book)
    assert has.sum() >= 0.9 * len(samples)


def held_rows(idx: np.ndarray) -> int:
    """Rows at which some drive still had the setpoint of the row before."""
    return int(np.any(np.diff(idx, axis=0) == 0, axis=1).sum())


def test_bus_produced_sync_records_valid_rows_at_the_sender_period(env):
    cell, sniffer, _ = env()
    cell.start(RATE)
    samples: list[CycleSample] = []
    progress: list[int] = []
    summary = cell.run(wave, 40, samples.append, RATE, progress=lambda k, n: progress.append(k))
    idx = setpoints_in_force(samples, 40)
    assert progress[-1] == 40
    assert summary.cycles == len(samples) and summary.held_setpoints == held_rows(idx)
    assert summary.lost_cycles == 0
    # every drive answers nearly every cycle: python-can's sender thread in this process,
    # late on this shared 2-CPU box, costs a few rows (drivers.cycle.producer)
    assert summary.invalid_rows == sum(not s.valid for s in samples) <= 0.1 * len(samples)
    assert_one_row_per_sync(samples)
    # the master's clock of a row is its SYNC's own echo stamp (the sender's slot)
    assert [s.t for s in samples] == [s.t_bus for s in samples] and samples[0].t == 0.0
    stamps = np.array([t for _, t in syncs(sniffer)])
    assert np.median(np.diff(stamps[:len(samples)])) == pytest.approx(PERIOD, rel=0.05)
    q = np.stack([s.q for s in samples if s.valid])
    q_cmd = np.stack([s.q_cmd for s in samples if s.valid])
    assert np.max(np.abs(q - q_cmd)) < 0.05 and q[-1, 0] > 0.01  # it moved, and followed
    # the run ends in an orderly quick stop, then the bus sends no SYNC of its own
    assert_all_quick_stopped(sniffer)
    cws = sniffer.rpdo_controlwords(3)
    assert cws[:40] == [0x0F] * 40 and set(cws[40:]) == {0x02}
    assert_sync_silent(sniffer)


def test_sync_counter_sequence_from_the_sender(env, tmp_path):
    eds = tmp_path / "with_1019.eds"
    eds.write_text(GSK_EDS.read_text() + (
        "\n[1019]\nParameterName=Synchronous counter overflow value\nObjectType=0x7\n"
        "DataType=0x0005\nAccessType=rw\nDefaultValue=0\nPDOMapping=0\n"))
    js = joints()[:2]
    g = SetpointGuard(-np.full(2, 3.0), np.full(2, 3.0), np.full(2, 2.0), np.full(2, 20.0),
                      PERIOD)
    cell, sniffer, sim = env(js=js, eds=eds, guard=g, sync_counter=3)
    cell.start(RATE)
    cell.run(lambda k: np.zeros(2), 10, lambda s: None, RATE)
    assert sim.drive(1)._read(0x1019, 0) == 3
    data = [d for d, _ in syncs(sniffer)]
    assert len(data) >= 10
    # the sender's frames 1..3, cycled; the stop's own SYNCs go on counting from there
    assert data == [bytes([i % 3 + 1]) for i in range(len(data))]


def test_master_stall_holds_the_setpoint_and_never_jumps(env):
    """A 200 ms stall (10 SYNC periods; the drives tolerate 1 s): the SYNCs go on, the rows
    meanwhile carry the held setpoint, and the trajectory resumes where it was."""
    cell, sniffer, _ = env(supervision=SupervisionSpec(consumer_time_ms=1000))
    cell.loop.master_stall = sim_faults.MasterStall.parse("master_stall:at=15:every=0:ms=200")
    cell.start(RATE)
    samples: list[CycleSample] = []
    summary = cell.run(wave, 40, samples.append, RATE)  # no UnsafeSetpoint, no FollowingError
    idx = setpoints_in_force(samples, 40)
    assert summary.held_setpoints == held_rows(idx) == cell.held_setpoints
    assert summary.cycles == len(samples) >= 40 + 5
    # the SYNC slots kept coming while the master slept: 6 rows in a row (a new setpoint,
    # then at least 5 held) with every drive at one setpoint
    rows = [tuple(r) for r in idx]
    longest = run = 1
    for a, b in itertools.pairwise(rows):
        run = run + 1 if a == b else 1
        longest = max(longest, run)
    assert longest >= 1 + 5, rows
    assert_one_row_per_sync(samples)
    assert_sync_silent(sniffer)


def test_emcy_stops_the_periodic_sync_and_every_drive(env):
    cell, sniffer, _ = env([sim_faults.Fault("emcy", node_id=3, at_cycle=8, code=0x3210)])
    cell.start(RATE)
    samples: list[CycleSample] = []
    with pytest.raises(EmergencyReceived):
        cell.run(wave, 100, samples.append, RATE)
    assert len(samples) >= 6
    assert_all_quick_stopped(sniffer)
    assert_sync_silent(sniffer)


def test_ctrl_c_stops_the_periodic_sync(env):
    cell, sniffer, _ = env()
    cell.start(RATE)

    def setpoints(k):
        if k == 4:
            raise KeyboardInterrupt
        return wave(k)

    samples: list[CycleSample] = []
    with pytest.raises(StopRequested) as e:
        cell.run(setpoints, 100, samples.append, RATE)
    assert isinstance(e.value.__cause__, KeyboardInterrupt) and len(samples) >= 4
    assert_all_quick_stopped(sniffer)
    assert_sync_silent(sniffer)


class HookFailed(Exception):
    pass


@pytest.mark.parametrize("how", ["hook_raises", "request_stop", "unsafe_setpoint"])
def test_every_other_way_out_stops_the_periodic_sync(env, how):
    """An exception in the sample hook, a stop requested from another thread, a setpoint
    the guard refuses: each ends with every drive quick-stopped and no SYNC after."""
    cell, sniffer, _ = env()
    cell.start(RATE)
    setpoints, error = wave, {"hook_raises": HookFailed, "request_stop": StopRequested,
                              "unsafe_setpoint": UnsafeSetpoint}[how]

    def on_sample(s: CycleSample) -> None:
        if s.cycle == 6 and how == "hook_raises":
            raise HookFailed("the hook broke")
        if s.cycle == 6 and how == "request_stop":
            threading.Thread(target=cell.request_stop, args=("operator",)).start()

    if how == "unsafe_setpoint":
        setpoints = lambda k: wave(k) if k < 8 else np.full(N, 0.5)  # noqa: E731  a jump
    with pytest.raises(error):
        cell.run(setpoints, 100, on_sample, RATE)
    assert_all_quick_stopped(sniffer)
    assert_sync_silent(sniffer)
    if how == "unsafe_setpoint":  # the refused setpoint never reached the bus
        assert sniffer.rpdo_controlwords(1).count(0x0F) == 8


def test_hung_loop_drives_quick_stop_by_consumer_heartbeat_while_sync_goes_on(env):
    # 200 ms: the loop also waits on the receive thread's echo here, so a loaded box's
    # stalls of it must not reach the 80 % at which the master gives up (MasterStalled)
    consumer_s = 0.2
    cell, sniffer, sim = env(supervision=SupervisionSpec(
        master_heartbeat_ms=20, consumer_time_ms=int(consumer_s * 1000),
        abort_connection_option=3, quick_stop_option=6))
    cell.start(RATE)
    with hung_master(cell, wave, 200, 20, RATE, hang_s=10.0) as errors:
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not all(d.connection_events for d in sim.drives):
            time.sleep(0.01)
        for d in sim.drives:
            assert d.connection_events, f"drive {d.node_id} never noticed the master was gone"
            _, kind, _, _ = d.connection_events[0]
            assert kind == "heartbeat" and d.state.name == "QUICK_STOP_ACTIVE"
        before = len(syncs(sniffer))
        time.sleep(5 * PERIOD)
        assert len(syncs(sniffer)) >= before + 2  # the bus's SYNC went on meanwhile
    assert errors and isinstance(errors[0], MasterStalled), errors
    assert_sync_silent(sniffer)


def test_shutdown_stops_the_periodic_sync_of_a_hung_loop(env):
    cell, sniffer, _ = env()
    cell.start(RATE)
    with hung_master(cell, wave, 200, 10, RATE, hang_s=10.0):
        before = len(syncs(sniffer))
        time.sleep(4 * PERIOD)
        assert len(syncs(sniffer)) > before
        cell.shutdown()
        cell.shutdown()  # idempotent
        assert not [t for t in threading.enumerate() if t.name.startswith("Cyclic send task")]
        after = len(syncs(sniffer))
        time.sleep(5 * PERIOD)
        assert len(syncs(sniffer)) == after


@pytest.mark.parametrize("interface, options", [
    ("test_arrival", {}),  # an adapter that cannot echo the master's frames
    ("virtual", {"receive_own_messages": False}),  # echo switched off
])
def test_a_bus_without_the_echo_is_refused_before_any_frame(channel, monkeypatch, interface,
                                                           options):
    from . import stampbus

    stampbus.register(monkeypatch)
    sniffer = Sniffer(channel)
    try:
        with pytest.raises(ConfigurationError, match="sync_producer 'bus' needs the echo"):
            DriveCell(BusSpec(interface, channel, options=options), joints(), GSK_EDS,
                      guard=guard(), sync_producer="bus")
        sniffer.settle()
        assert sniffer.frames == []
    finally:
        sniffer.close()


def test_sync_producer_names():
    assert SyncProducer.parse("BUS") is SyncProducer.BUS and SyncProducer.BUS.label == "bus"
    with pytest.raises(ConfigurationError, match="'loop' or 'bus'"):
        SyncProducer.parse("kernel")
    assert [bytes(m.data) for m in sync_frames(3)] == [b"\x01", b"\x02", b"\x03"]
    assert [bytes(m.data) for m in sync_frames(0)] == [b""]


def test_periodic_sync_stop_is_idempotent_and_final(channel):
    sniffer = Sniffer(channel)
    bus = can.Bus(interface="virtual", channel=channel)
    sender = PeriodicSync()
    try:
        sender.start(bus, sync_frames(0), PERIOD)
        time.sleep(3 * PERIOD)
        sender.stop()
        sender.stop()
        n = len(syncs(sniffer))
        assert n >= 2 and not sender.running
        time.sleep(3 * PERIOD)
        assert len(syncs(sniffer)) == n
    finally:
        sender.stop()
        bus.shutdown()
        sniffer.close()


def test_echo_book_reads_the_setpoint_in_force_off_the_wire_order():
    book = EchoBook(3, 2)
    book.echo(1.0)  # not armed: no cycle
    assert book.next_echo(0.0) is None
    book.arm()
    book.expect(0)
    book.rpdo_echo(0, 0x201, bytearray(), 0.9)
    book.rpdo_echo(1, 0x202, bytearray(), 0.9)
    book.echo(1.0)
    book.expect(1)
    book.rpdo_echo(0, 0x201, bytearray(), 1.01)  # drive 2's RPDO leaves after the SYNC
    book.echo(1.02)
    book.rpdo_echo(1, 0x202, bytearray(), 1.03)
    book.echo(1.04)
    got = [book.next_echo(0.0) for _ in range(3)]
    assert [(c.k, c.applied, c.bus_t) for c in got] == [
        (0, (0, 0), 1.0), (1, (1, 0), 1.02), (2, (1, 1), 1.04)]
    book.offer(0, "a", 1.021)  # filed by the echo stamps
    assert got[1].got[0] == "a" and got[0].got[0] is None
    book.disarm()
    book.echo(1.06)
    assert book.next_echo(0.0) is None and book.echoes == 3


def test_answers_after_sync_close_together_are_used_in_neither_row():
    """A thread-based sender catching up puts two SYNCs back to back: an answer stamped
    after the second while its drive's slot of the first is empty could answer either."""
    book = EchoBook(2, 2, close_s=0.01)
    book.arm()
    book.echo(1.000)
    book.offer(0, "a0", 1.001)  # drive 0 answered SYNC 0 in time
    book.echo(1.0005)  # SYNC 1, 0.5 ms after SYNC 0: close
    book.offer(1, "b?", 1.0006)  # drive 1: its answer to SYNC 0 or to SYNC 1?
    book.offer(0, "a1", 1.0007)  # drive 0 had answered SYNC 0: this is SYNC 1's
    book.offer(1, "b1", 1.0008)  # after an ambiguous one: not used either
    c0, c1 = book.next_echo(0.0), book.next_echo(0.0)
    assert c0 is not None and c1 is not None and c1.close_to is c0
    assert book.close(c0) == ["a0", None] and c0.stale == [False, True] and c0.complete
    assert book.close(c1) == ["a1", None] and c1.stale == [False, True] and c1.complete
    assert book.ambiguous == 1
    book.echo(1.020)  # a SYNC a period later is not close: filed by stamp alone
    book.offer(1, "b2", 1.021)
    c2 = book.next_echo(0.0)
    assert c2 is not None and c2.close_to is None and c2.got == [None, "b2"]


def test_virtual_echoes_only_when_the_bus_produces_sync():
    """python-can's virtual bus can echo; the simulated cell's answers stay filed by host
    time unless the SYNC comes from the bus (or the options ask for the echo)."""
    from drivers.cell.bringup import stamp_mode_of
    from drivers.cycle.answers import StampMode

    plain = BusSpec("virtual", "x")
    assert stamp_mode_of(plain) == StampMode.HOST
    assert stamp_mode_of(plain, echo=True) == StampMode.BUS
    asked = BusSpec("virtual", "x", options={"receive_own_messages": True})
    assert stamp_mode_of(asked) == StampMode.BUS
    assert stamp_mode_of(BusSpec("socketcan", "can0")) == StampMode.BUS  # echo by default


def test_one_wire_order_for_frames_sent_from_two_threads(channel):
    """Every receiver, the sender's own echo included, sees the frames of two sending
    threads in one order (LeanVirtualBus sends under one lock), as on one wire."""
    from drivers.bus import open_bus

    tx = open_bus(BusSpec("virtual", channel, options={"receive_own_messages": True}))
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        def blast(can_id: int) -> None:
            for _ in range(2000):
                tx.send(can.Message(arbitration_id=can_id, is_extended_id=False))

        threads = [threading.Thread(target=blast, args=(i,)) for i in (0x80, 0x201)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

        def order(bus: can.BusABC) -> list[int]:
            got = []
            while (m := bus.recv(0.0)) is not None:
                got.append(m.arbitration_id)
            return got

        own, other = order(tx), order(rx)
        assert len(own) == 4000 and own == other
    finally:
        tx.shutdown()
        rx.shutdown()


class _FakeDrive:
    """Just what a hand-out asks of a drive."""

    class _Enc:
        last = 0

    encoder = _Enc()
    statusword = 0x27

    def convert(self, v):
        return 0, float(v.position), 0.0, 0.0

    def clipped(self, v):
        return False


def test_a_stale_answer_is_no_silent_drive():
    """An answer used in no row (it could belong to two SYNCs) still shows the drive is
    alive: only slots without any answer count toward MAX_MISSING_CYCLES."""
    from drivers.cycle.handout import HandOut
    from drivers.cycle.sample import LatchClock

    book = EchoBook(2, 2, close_s=0.01)
    seen: list[CycleSample] = []
    missing: list[list[int]] = []
    hand = HandOut(book, [_FakeDrive(), _FakeDrive()], None, LatchClock(), seen.append,
                   lambda s, p, m, c: missing.append(m.tolist()), None)
    from types import SimpleNamespace

    def tp(q: float) -> SimpleNamespace:
        return SimpleNamespace(position=q, statusword=0x27)

    book.arm()
    book.echo(1.0)
    book.offer(0, tp(0.1), 1.001)
    book.echo(1.0005)  # close: drive 1's next answer is ambiguous
    book.offer(1, tp(0.2), 1.0006)
    book.offer(0, tp(0.3), 1.0007)
    book.echo(1.02)
    book.offer(0, tp(0.4), 1.021)  # drive 1 silent
    for _ in range(3):
        c = book.next_echo(0.0)
        assert c is not None
        c.q_cmd = np.zeros(2)
        hand(c)
    assert [s.valid for s in seen] == [False, False, False]
    assert missing == [[0, 0], [0, 0], [0, 1]]


def test_thread_based_sender_is_held_to_a_minimum_gap_instead_of_a_burst():
    """python-can's thread catches up after a late wake-up with its missed SYNCs back to
    back; the pacer it calls before each frame holds them MIN_GAP_FRACTION apart, and
    stop() releases a waiting pacer at once."""
    sender = PeriodicSync()
    pace = sender._pacer(0.05)
    msg = sync_frames(0)[0]
    t0 = time.perf_counter()
    pace(msg)
    pace(msg)  # a burst: the second frame right after the first
    t1 = time.perf_counter()
    assert t1 - t0 >= 0.05
    sender._release.set()  # what stop() does
    pace(msg)
    assert time.perf_counter() - t1 < 0.04


def test_periodic_sync_on_the_virtual_bus_is_paced(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    sender = PeriodicSync()
    try:
        sender.start(bus, sync_frames(0), PERIOD)
        task = sender._task
        assert isinstance(task, can.broadcastmanager.ThreadBasedCyclicSendTask)
        assert task.modifier_callback is not None
    finally:
        sender.stop()
        bus.shutdown()


def test_a_second_stop_returns_only_once_the_sender_is_gone(channel):
    """shutdown() from another thread while the loop stops the sender itself: whichever
    returns second still returns only once the sender thread has ended."""
    bus = can.Bus(interface="virtual", channel=channel)
    sender = PeriodicSync()
    try:
        sender.start(bus, sync_frames(0), 0.3)  # its thread sleeps most of the time
        task = sender._task
        assert isinstance(task, can.broadcastmanager.ThreadBasedCyclicSendTask)
        thread = task.thread
        assert thread is not None
        first = threading.Thread(target=sender.stop)
        first.start()
        deadline = time.monotonic() + 2.0
        while sender.running and time.monotonic() < deadline:
            time.sleep(0.001)  # until the first stop has begun
        sender.stop()
        assert not thread.is_alive()
        first.join()
    finally:
        sender.stop()
        bus.shutdown()
