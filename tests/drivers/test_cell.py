"""DriveCell against D2's simulated cell (real CANopen peers on the virtual bus)."""

from __future__ import annotations

import struct
import threading
import time

import can
import canopen
import numpy as np
import pytest

from drivers.cell.drive_cell import CycleSample, DriveCell
from drivers.cell.supervision import SupervisionSpec
from drivers.cycle.guard import SetpointGuard
from drivers.errors import (
    ConfigurationError,
    DriveFaulted,
    EmergencyReceived,
    FollowingError,
    HeartbeatLost,
    StopRequested,
    UnsafeSetpoint,
)
from drivers.spec import BusSpec, JointSpec

from .conftest import GSK_EDS, joint

sim_cell = pytest.importorskip("drivers.sim.cell")
sim_faults = pytest.importorskip("drivers.sim.faults")

RATE = 50.0
N = 6


MARKER_ID = 0x7FF  # no CANopen service uses it


class Sniffer(can.Listener):
    """Every frame on the channel, as (arbitration id, data)."""

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[tuple[int, bytes]] = []
        self.stamps: list[float] = []
        self._lock = threading.Lock()
        self._marker = threading.Event()
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def settle(self, timeout: float = 5.0) -> None:
        """Return once every frame sent before the call is recorded: the sniffer's own
        thread may lag behind the bus. A marker sent now queues up behind them."""
        self._marker.clear()
        with can.Bus(interface="virtual", channel=self.channel) as tx:
            tx.send(can.Message(arbitration_id=MARKER_ID, data=b"", is_extended_id=False))
        assert self._marker.wait(timeout), "the sniffer did not catch up"

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == MARKER_ID:
            self._marker.set()
            return
        with self._lock:
            self.frames.append((msg.arbitration_id, bytes(msg.data)))
            self.stamps.append(msg.timestamp)

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()

    def rpdo_controlwords(self, node_id: int) -> list[int]:
        with self._lock:
            return [struct.unpack_from("<H", d, 4)[0] for i, d in self.frames
                    if i == 0x200 + node_id and len(d) == 6]

    def sdo_controlwords(self, node_id: int) -> list[int]:
        with self._lock:
            return [struct.unpack_from("<H", d, 4)[0] for i, d in self.frames
                    if i == 0x600 + node_id and d[0] & 0xE0 == 0x20 and d[1:3] == b"\x40\x60"]

    def count(self, can_id: int) -> int:
        with self._lock:
            return sum(1 for i, _ in self.frames if i == can_id)


def joints() -> list[JointSpec]:
    return [joint(i, direction=(-1) ** i, following_error_rad=0.05) for i in range(1, N + 1)]


def guard() -> SetpointGuard:
    return SetpointGuard(-np.full(N, 3.0), np.full(N, 3.0), np.full(N, 2.0), np.full(N, 20.0),
                         1.0 / RATE)


def wave(k: int) -> np.ndarray:
    t = k / RATE
    return 0.3 * (1.0 - np.cos(2.0 * t)) * np.linspace(1.0, 0.5, N)


@pytest.fixture
def fast(monkeypatch):
    monkeypatch.setattr(canopen.Network, "NOTIFIER_CYCLE", 0.05)  # quicker teardown
    # patient enough that a loaded machine's pauses are no heartbeat loss; the test of a
    # lost heartbeat shortens it again
    monkeypatch.setattr(DriveCell, "HEARTBEAT_TIMEOUT_S", 2.0)
    # waits, not deadlines of the behaviour under test: a loaded machine starves the
    # simulated drives for a second or more now and then
    monkeypatch.setattr(DriveCell, "STATE_TIMEOUT_S", 5.0)
    monkeypatch.setattr(DriveCell, "SDO_TIMEOUT_S", 3.0)
    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 3.0)


#: the master's bus in the cell tests: python-can's virtual bus (wire-time stamps), an
#: adapter stamping on arrival a little late, one with its own drifting clock and echoes
#: (tests/drivers/stampbus.py); the simulated drives are on plain ``virtual`` always
MASTER_BUSES = {
    "virtual": ("virtual", {}),
    "arrival": ("test_arrival", {"delay_min_s": 0.05 / RATE, "delay_max_s": 0.3 / RATE,
                                 "seed": 1}),
    "skew": ("test_skew", {"offset_s": -0.25, "drift_ppm": 300.0}),
}


@pytest.fixture(params=sorted(MASTER_BUSES))
def master_bus(request, channel, monkeypatch) -> BusSpec:
    from . import stampbus

    stampbus.register(monkeypatch)
    name, options = MASTER_BUSES[request.param]
    return BusSpec(name, channel, options=options)


@pytest.fixture
def env(channel, fast, master_bus):
    bus = BusSpec("virtual", channel)
    made = []

    def make(faults=(), **kw):
        sim = sim_cell.SimCell(bus, joints(), GSK_EDS, faults=sim_faults.FaultPlan(list(faults)))
        sniffer = Sniffer(channel)
        # drives that tolerate 2 s without the master's heartbeat (the default 250 ms is
        # the cell PC's): a test of something else does not end in MasterStalled because
        # a loaded test machine paused the process
        kw.setdefault("supervision", SupervisionSpec(consumer_time_ms=2000))
        cell = DriveCell(master_bus, joints(), GSK_EDS, guard=guard(), **kw)
        made.append((cell, sniffer, sim))
        return cell, sniffer, sim

    yield make
    for cell, sniffer, sim in made:
        cell.shutdown()
        sniffer.close()
        sim.shutdown()


def assert_all_quick_stopped(sniffer: Sniffer) -> None:
    sniffer.settle()
    for node_id in range(1, N + 1):
        cws = sniffer.rpdo_controlwords(node_id) + sniffer.sdo_controlwords(node_id)
        assert 0x02 in cws, f"drive {node_id} got no quick stop"


def test_run_six_drives_valid_samples(env):
    cell, sniffer, _ = env()
    cell.start(RATE)
    assert cell.torque_sources() == ("current",) * N
    np.testing.assert_allclose(cell.positions(), 0.0, atol=1e-5)
    samples: list[CycleSample] = []
    progress: list[int] = []
    summary = cell.run(wave, 40, samples.append, RATE, progress=lambda k, n: progress.append(k))
    assert summary.cycles == 40 and [s.setpoint_index for s in samples] == list(range(40))
    assert progress[-1] == 40
    # every drive answers every cycle the machine gives it time for: a loaded one (one
    # core beside two busy ones) costs rows now and then, never most of them
    assert summary.invalid_rows == sum(not s.valid for s in samples) <= 10
    assert summary.lost_cycles <= 10
    t = np.array([s.t for s in samples])
    dt = np.diff(t)
    assert t[0] == 0.0 and np.all(dt > 0)
    # one SYNC per slot of the grid (cycle), none before its slot: late ones catch up
    cyc = np.array([s.cycle for s in samples])
    assert np.all(np.diff(cyc) >= 1) and cyc[-1] - cyc[0] == 39 + summary.lost_cycles
    assert np.all(t - (cyc - cyc[0]) / RATE > -0.5 / RATE), t - (cyc - cyc[0]) / RATE
    q = np.stack([s.q for s in samples if s.valid])
    q_cmd = np.stack([s.q_cmd for s in samples if s.valid])
    assert np.max(np.abs(q - q_cmd)) < 0.05 and q[-1, 0] > 0.01  # it moved, and followed
    assert samples[-1].status.dtype == np.uint16 and samples[-1].enc.dtype == np.int64
    assert np.all(samples[-1].status & 0x6F == 0x27)  # OPERATION ENABLED
    # encoder sign follows the joint direction
    assert np.sign(samples[-1].enc[0]) == -1 and np.sign(samples[-1].enc[1]) == 1
    sniffer.settle()
    assert sniffer.count(0x80) >= 40
    # 40 setpoints, then the run ends in an orderly quick stop (its heartbeat ends with it)
    cws = sniffer.rpdo_controlwords(3)
    assert cws[:40] == [0x0F] * 40 and cws[40:] and set(cws[40:]) == {0x02}


def _run_until_error(cell, error, n=100, **kw):
    samples: list[CycleSample] = []
    with pytest.raises(error) as e:
        cell.run(kw.pop("setpoints", wave), n, kw.pop("on_sample", samples.append), RATE)
    return e.value, samples


def test_each_period_carries_one_answer_and_one_setpoint_per_drive_early(env):
    """Bus order per period: SYNC k-1, then its TPDOs and the RPDOs of cycle k (written
    right after SYNC k-1, one cycle ahead), then SYNC k at its time; every period holds
    exactly one TPDO and one RPDO per drive, and the RPDOs leave early in the period."""
    cell, sniffer, _ = env()
    cell.start(RATE)
    n_syncs = sniffer.count(0x80)
    cell.run(wave, 30, lambda s: None, RATE)
    sniffer.settle()
    with sniffer._lock:
        frames = list(zip(sniffer.frames, sniffer.stamps, strict=True))
    syncs = [t for (i, _), t in frames if i == 0x80][n_syncs:n_syncs + 30]
    assert len(syncs) == 30
    gaps = []
    for k in range(1, 30):
        ids = [i for (i, _), t in frames if syncs[k - 1] < t < syncs[k]]
        for j in range(1, N + 1):
            assert ids.count(0x180 + j) == 1 and ids.count(0x200 + j) == 1, (k, j, ids)
        last_rpdo = max(t for (i, _), t in frames
                        if syncs[k - 1] < t < syncs[k] and 0x201 <= i <= 0x200 + N)
        gaps.append(syncs[k] - last_rpdo)
    assert np.median(gaps) > 0.5 / RATE  # RPDOs early in the period, SYNC at its time


def test_answers_processed_after_the_early_wait_still_count_for_their_cycle(env, master_bus):
    """The simulator's thread answers 0.8 periods after each SYNC (past EARLY_FRACTION),
    but its frames are stamped in time: every cycle stays open, is handed out after the
    next SYNC, and every row is valid and in order."""
    if master_bus.interface == "test_arrival":
        pytest.skip("stamped on arrival, answers read after the next SYNC are ambiguous by "
                    "design (test_cell_stamps.py and test_cell_attribution.py cover that)")
    cell, _, sim = env()
    cell.start(RATE)
    step = sim.physics.step

    def slow_step(q_cmd, dt):
        time.sleep(0.8 / RATE)  # the simulator thread stalls; the wire stamp does not
        return step(q_cmd, dt)

    sim.physics.step = slow_step
    handed: list[tuple[int, float]] = []
    syncs: list[float] = []
    send_sync = cell.frames.sync

    def stamped_sync():
        syncs.append(time.perf_counter())
        send_sync()

    cell.frames.sync = stamped_sync
    summary = cell.run(wave, 20, lambda s: handed.append((s.setpoint_index, time.perf_counter())),
                       RATE)
    assert [k for k, _ in handed] == list(range(20))
    # a loaded machine may cost a row now and then (an answer later than the late wait)
    assert summary.invalid_rows <= 3 and summary.lost_cycles <= 3
    # handed out after the next SYNC, not within the early wait
    assert sum(t > syncs[k + 1] for k, t in handed[:-1]) >= 14


def test_a_sync_whose_send_was_held_up_is_not_followed_by_the_next_before_its_answers(env):
    """The loop is held up 1.6 periods between opening cycle 5 and sending its SYNC (the
    interpreter lock, a slowed CPU): SYNC 6, already due when SYNC 5 leaves, waits for the
    answers to SYNC 5 instead of going out at once. Otherwise those answers would be on the
    wire after SYNC 6, be filed to cycle 6, and leave row 5 without them."""
    cell, sniffer, _ = env()
    cell.start(RATE)
    send_sync = cell.frames.sync
    sent = 0

    def held_up_sync():
        nonlocal sent
        sent += 1
        if sent == 6:  # cycle 5's
            time.sleep(1.6 / RATE)
        send_sync()

    cell.frames.sync = held_up_sync
    samples: list[CycleSample] = []
    cell.run(wave, 10, samples.append, RATE)
    assert [s.setpoint_index for s in samples] == list(range(10))
    assert samples[5].valid and samples[6].valid
    sniffer.settle()
    syncs = [i for i, (cob, _) in enumerate(sniffer.frames) if cob == 0x80]
    between = {cob for cob, _ in sniffer.frames[syncs[5]:syncs[6]]}
    assert {0x180 + n for n in range(1, N + 1)} <= between  # every answer before SYNC 6


def test_the_loop_offers_its_waits_for_the_next_slot_to_background_threads(env):
    """drivers.realtime.interpreter.quiet_windows: during run() each wait for the next slot is open
    to a background thread (the journal writer converts there), and only a wait: a thread
    woken by one finds the loop's next SYNC still ahead of it."""
    from drivers.realtime.interpreter import quiet_windows

    cell, _, _ = env()
    cell.start(RATE)
    syncs: list[float] = []
    send_sync = cell.frames.sync

    def stamped_sync():
        send_sync()
        syncs.append(time.perf_counter())

    cell.frames.sync = stamped_sync
    woken: list[float] = []
    done = threading.Event()

    def background() -> None:
        while not done.is_set():
            if quiet_windows.wait(0.2 / RATE, 0.05):
                woken.append(time.perf_counter())
                time.sleep(0.5 / RATE)  # the rest of this wait: the next one is another

    worker = threading.Thread(target=background)
    worker.start()
    try:
        cell.run(wave, 20, lambda s: None, RATE)
    finally:
        done.set()
        worker.join(5.0)
    assert len(woken) >= 10
    # each window lay between two SYNCs, at least 0.2 periods before the next
    nxt = np.searchsorted(syncs, woken)
    assert np.all(nxt < len(syncs)) and np.all(np.asarray(syncs)[nxt] - woken > 0.1 / RATE)
    assert not quiet_windows.wait(0.0, 0.0)  # the run ended: no loop offers its waits


def test_run_freezes_gc_and_shortens_switch_interval_then_restores(env):
    import gc
    import sys

    cell, _, _ = env()
    cell.start(RATE)
    before = sys.getswitchinterval()
    assert gc.isenabled() and before != cell.loop.SWITCH_INTERVAL_S
    seen: list[tuple[bool, float, int]] = []
    cell.run(wave, 5, lambda s: seen.append((gc.isenabled(), sys.getswitchinterval(),
                                             gc.get_freeze_count())), RATE)
    assert len(seen) == 5
    assert all(not on and sw == pytest.approx(cell.loop.SWITCH_INTERVAL_S) and frozen > 0
               for on, sw, frozen in seen)
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert sys.getswitchinterval() == before


def test_gc_and_switch_interval_restored_after_a_fault(env):
    import gc
    import sys

    cell, sniffer, _ = env([sim_faults.Fault("emcy", node_id=2, at_cycle=4, code=0x3210)])
    cell.start(RATE)
    before = sys.getswitchinterval()
    _run_until_error(cell, EmergencyReceived)
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert sys.getswitchinterval() == before
    assert_all_quick_stopped(sniffer)


def test_heartbeat_stop_quick_stops_all(env, monkeypatch):
    monkeypatch.setattr(DriveCell, "HEARTBEAT_TIMEOUT_S", 1.0)  # drive 2's stops outright
    cell, sniffer, _ = env([sim_faults.Fault("heartbeat_stop", node_id=2, at_cycle=5)])
    cell.start(RATE)
    err, samples = _run_until_error(cell, HeartbeatLost)
    assert err.node_id == 2
    # every cycle before the loss is handed out; one late cycle is tolerated on this
    # shared 2-CPU box (as in test_run_six_drives_valid_samples)
    assert len(samples) >= 5 and [s.setpoint_index for s in samples] == list(range(len(samples)))
    assert sum(not s.valid for s in samples) <= 1
    assert_all_quick_stopped(sniffer)


def test_emcy_quick_stops_all(env):
    cell, sniffer, _ = env([sim_faults.Fault("emcy", node_id=3, at_cycle=8, code=0x3210)])
    cell.start(RATE)
    err, samples = _run_until_error(cell, EmergencyReceived)
    assert (err.node_id, err.code, err.explanation) == (3, 0x3210, "DC link over-voltage")
    assert len(samples) >= 6
    assert_all_quick_stopped(sniffer)


def test_fault_state_quick_stops_all(env):
    cell, sniffer, _ = env([sim_faults.Fault("fault", node_id=1, at_cycle=10, code=0x2310)])
    cell.start(RATE)
    err, samples = _run_until_error(cell, DriveFaulted)
    assert err.node_id == 1 and "0x2310" in str(err)
    assert samples[-1].status[0] & 0x4F in (0x08, 0x0F)  # the faulted sample was delivered
    assert_all_quick_stopped(sniffer)


def test_fault_whose_tpdo_never_came_is_still_a_drive_fault(env):
    """A faulting drive sends its EMCY first and shows FAULT in its next TPDO; when that
    TPDO is lost (or late), the EMCY alone ended the run: the stop reads the statusword
    by SDO and names the FAULT, the EMCY as its cause, whatever the frames' timing."""
    cell, sniffer, _ = env([sim_faults.Fault("drop_tpdo", node_id=1, at_cycle=10, cycles=50),
                            sim_faults.Fault("fault", node_id=1, at_cycle=10, code=0x2310)])
    cell.start(RATE)
    err, samples = _run_until_error(cell, DriveFaulted)
    assert err.node_id == 1 and "FAULT" in str(err) and "after EMCY 0x2310" in str(err)
    assert isinstance(err.__cause__, EmergencyReceived) and err.__cause__.code == 0x2310
    assert not any(s.status[0] & 0x08 for s in samples if s.valid)  # no TPDO showed FAULT
    assert_all_quick_stopped(sniffer)


def test_following_error_quick_stops_all(env):
    cell, sniffer, _ = env([sim_faults.Fault("following_error", node_id=4, at_cycle=3)])
    cell.start(RATE)
    fast_wave = lambda k: 1.5 * (1.0 - np.cos(1.0 * k / RATE)) * np.ones(N)  # noqa: E731
    err, samples = _run_until_error(cell, FollowingError, setpoints=fast_wave)
    assert err.node_id == 4 and err.error_rad > 0.04
    assert len(samples) > 3 and abs(samples[-1].q[3] - samples[-1].q_cmd[3]) > 0.04
    assert_all_quick_stopped(sniffer)


def test_request_stop_from_another_thread(env):
    cell, sniffer, _ = env()
    cell.start(RATE)
    samples: list[CycleSample] = []

    def on_sample(s):
        samples.append(s)
        if s.setpoint_index == 6:
            threading.Thread(target=cell.request_stop, args=("operator",)).start()

    err, _ = _run_until_error(cell, StopRequested, on_sample=on_sample)
    assert "operator" in str(err)
    assert 7 <= len(samples) <= 9
    assert_all_quick_stopped(sniffer)


def test_ctrl_c_is_stop_requested(env):
    cell, sniffer, _ = env()
    cell.start(RATE)

    def setpoints(k):
        if k == 4:
            raise KeyboardInterrupt
        return wave(k)

    err, samples = _run_until_error(cell, StopRequested, setpoints=setpoints)
    assert isinstance(err.__cause__, KeyboardInterrupt) and len(samples) == 4
    assert_all_quick_stopped(sniffer)


def test_unsafe_setpoint_never_sent(env):
    cell, sniffer, _ = env()
    cell.start(RATE)
    before = [sniffer.count(0x200 + i) for i in range(1, N + 1)]
    jump = lambda k: np.full(N, 0.5)  # noqa: E731  0.5 rad in one 20 ms cycle: 25 rad/s
    err, samples = _run_until_error(cell, UnsafeSetpoint, setpoints=jump)
    assert samples == [] and "rad/s" in str(err)
    sniffer.settle()
    assert [sniffer.count(0x200 + i) for i in range(1, N + 1)] == before == [0] * N
    for node_id in range(1, N + 1):  # stopped by SDO
        assert 0x02 in sniffer.sdo_controlwords(node_id)


def test_dropped_tpdo_is_an_invalid_row_not_filled_in(env):
    cell, _, _ = env([sim_faults.Fault("drop_tpdo", node_id=5, at_cycle=6, cycles=2)])
    cell.start(RATE)
    samples: list[CycleSample] = []
    summary = cell.run(wave, 15, samples.append, RATE)
    assert summary.invalid_rows == sum(not s.valid for s in samples)
    # SYNC 6 and 7 of the simulator are cycles 5 and 6 of the run
    only_5 = [s.setpoint_index for s in samples
              if np.isnan(s.q[4]) and np.all(np.isfinite(np.delete(s.q, 4)))]
    assert only_5 == [5, 6]
    last_good = samples[4]
    for s in samples[5:7]:
        assert not s.valid and np.isnan(s.tau[4]) and np.isnan(s.cur[4])
        assert s.enc[4] == last_good.enc[4]  # last known count, flagged invalid


def test_candump_records_both_directions(env, tmp_path):
    log = tmp_path / "bus.log"
    cell, _, _ = env(candump=log)
    cell.start(RATE)
    cell.run(wave, 5, lambda s: None, RATE)
    cell.shutdown()
    text = log.read_text()
    assert " 080#" in text  # our SYNC (sent)
    assert " 181#" in text and " 201#" in text  # TPDO (received), RPDO (sent)
    with pytest.raises(ConfigurationError, match="already exists"):
        DriveCell(BusSpec("virtual", "x"), joints(), GSK_EDS, guard=guard(), candump=log).connect()


def test_guard_cycle_time_must_match(env):
    cell, _, _ = env()
    with pytest.raises(ConfigurationError, match="guard"):
        cell.start(RATE * 2)


def test_shutdown_idempotent_and_disables(env):
    cell, sniffer, _ = env()
    cell.start(RATE)
    cell.shutdown()
    cell.shutdown()
    assert 0x00 in sniffer.sdo_controlwords(1)


@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_bus_error_during_run(env):
    """The adapter goes away: the run ends in a BusError caused by python-can's error,
    and the notifier thread that found the bus closed ends without a traceback (the
    cell's bus-health listener takes the error)."""
    from drivers.errors import BusError

    cell, _, _ = env()
    cell.start(RATE)
    cell.network.bus.shutdown()  # the adapter goes away
    err, samples = _run_until_error(cell, BusError)
    assert samples == [] and isinstance(err.__cause__, can.CanError)


def test_sync_counter_byte(fast, tmp_path):
    eds = tmp_path / "with_1019.eds"
    eds.write_text(GSK_EDS.read_text() + (
        "\n[1019]\nParameterName=Synchronous counter overflow value\nObjectType=0x7\n"
        "DataType=0x0005\nAccessType=rw\nDefaultValue=0\nPDOMapping=0\n"))
    bus = BusSpec("virtual", f"sync-counter-{tmp_path.name}")
    sniffer = Sniffer(bus.channel)
    js = joints()[:2]
    g = SetpointGuard(-np.full(2, 3.0), np.full(2, 3.0), np.full(2, 2.0), np.full(2, 20.0),
                      1 / RATE)
    try:
        with sim_cell.SimCell(bus, js, eds) as sim, \
                DriveCell(bus, js, eds, guard=g, sync_counter=3) as cell:
            cell.start(RATE)
            cell.run(lambda k: np.zeros(2), 7, lambda s: None, RATE)
            assert sim.drive(1)._read(0x1019, 0) == 3
        sniffer.settle()
        with sniffer._lock:
            syncs = [d for i, d in sniffer.frames if i == 0x80]
        assert syncs[:7] == [bytes([c]) for c in (1, 2, 3, 1, 2, 3, 1)]
    finally:
        sniffer.close()
    with pytest.raises(ConfigurationError, match="overflow"):
        DriveCell(bus, js, eds, guard=g, sync_counter=1)


def test_sync_counter_needs_0x1019(env):
    cell, _, _ = env(sync_counter=4)
    with pytest.raises(ConfigurationError, match="0x1019"):
        cell.start(RATE)


@pytest.mark.vcan
def test_run_on_vcan0_when_present(fast):
    import os

    if not os.path.exists("/sys/class/net/vcan0"):
        pytest.skip("no vcan0 interface here")
    bus = BusSpec("socketcan", "vcan0")
    js = joints()[:2]
    g = SetpointGuard(-np.full(2, 3.0), np.full(2, 3.0), np.full(2, 2.0), np.full(2, 20.0),
                      1 / RATE)
    with sim_cell.SimCell(bus, js, GSK_EDS), DriveCell(bus, js, GSK_EDS, guard=g) as cell:
        cell.start(RATE)
        samples: list[CycleSample] = []
        cell.run(lambda k: np.zeros(2), 10, samples.append, RATE)
    assert len(samples) == 10 and all(s.valid for s in samples)


def test_drive_leaving_operation_enabled_stops_the_cell(env):
    from drivers.errors import DriveError

    cell, sniffer, sim = env()
    cell.start(RATE)

    def on_sample(s):
        if s.setpoint_index == 3:  # someone switches drive 6 off behind our back (its panel)
            with sim.lock:
                sim.drive(6).node.set_data(0x6040, 0, b"\x00\x00")  # disable voltage

    err, _ = _run_until_error(cell, DriveError, on_sample=on_sample)
    assert err.node_id == 6 and "SWITCH_ON_DISABLED" in str(err)
    assert_all_quick_stopped(sniffer)


@pytest.mark.parametrize("option", [2, 6])
def test_shutdown_lets_the_quick_stop_ramp_finish_before_disabling(env, option):
    cell, sniffer, _ = env(supervision=SupervisionSpec(quick_stop_option=option))
    cell.start(RATE)
    fast_wave = lambda k: 0.5 * (1.0 - np.cos(4.0 * k / RATE)) * np.ones(N)  # noqa: E731

    def on_sample(s):
        if s.setpoint_index == 12:
            cell.request_stop("test")

    _run_until_error(cell, StopRequested, setpoints=fast_wave, on_sample=on_sample)
    cell.shutdown()
    sniffer.settle()
    with sniffer._lock:
        frames = list(sniffer.frames)
    disable_at = next(k for k, (i, d) in enumerate(frames)
                      if i == 0x601 and d[1:3] == b"\x40\x60" and d[4:6] == b"\x00\x00")
    words = [struct.unpack_from("<H", d, 6)[0] for i, d in frames[:disable_at]
             if i == 0x181 and len(d) == 8]
    assert 0x07 in [w & 0x6F for w in words]  # QUICK STOP ACTIVE was reported ...
    if option == 2:  # ... and SWITCH ON DISABLED before the disable
        assert words[-1] & 0x4F == 0x40
    else:  # ... or, staying in QUICK STOP ACTIVE, "target reached" (bit 10)
        assert words[-1] & 0x6F == 0x07 and words[-1] & 0x400


def test_positions_before_start_match_the_simulated_pose(channel, fast):
    bus = BusSpec("virtual", channel)
    q0 = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    js = [joint(i, direction=(-1) ** i, offset_counts=1000 * i) for i in range(1, N + 1)]
    with sim_cell.SimCell(bus, js, GSK_EDS, q0=q0), \
            DriveCell(bus, js, GSK_EDS, guard=guard()) as cell:
        cell.connect()
        np.testing.assert_allclose(cell.positions(), q0, atol=1e-5)
        cell.start(RATE)
        samples: list[CycleSample] = []
        cell.run(lambda k: q0, 5, samples.append, RATE)  # hold the pose
    np.testing.assert_allclose(samples[-1].q, q0, atol=1e-4)


def test_corrupt_tpdo_is_an_invalid_row(env):
    cell, _, _ = env([sim_faults.Fault("corrupt_frame", node_id=2, at_cycle=4, count=1)])
    cell.start(RATE)
    samples: list[CycleSample] = []
    summary = cell.run(wave, 8, samples.append, RATE)
    seen = [(s.cycle, s.valid, bool(np.isnan(s.q[1]))) for s in samples]
    assert not samples[3].valid and np.isnan(samples[3].q[1]), (seen, summary)
    assert np.isfinite(samples[3].q[0]) and samples[4].valid
