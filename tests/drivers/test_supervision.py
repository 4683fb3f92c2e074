"""Supervision both ways, against the simulated cell: the drives watch the master's
heartbeat (0x1016) and act per 0x6007; the quick stop ends on the drive's own word; EMCY
frames are classed by their error register."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.cell.drive_cell import DriveCell
from drivers.cell.supervision import (
    EmcyClass,
    EmcyPolicy,
    MasterHeartbeat,
    MasterWatch,
    SupervisionSpec,
    decode_register,
    rpdo_deadline_ms,
    stop_settled,
)
from drivers.cycle.guard import SetpointGuard
from drivers.drive.emcy import EmcyFrame
from drivers.errors import ConfigurationError, DriveError, EmergencyReceived, MasterStalled
from drivers.spec import BusSpec

from .conftest import GSK_EDS, joint
from .hung import hung_master
from .test_cell import RATE, N, Sniffer, joints, wave
from .test_cell import guard as default_guard

sim_cell = pytest.importorskip("drivers.sim.cell")
MASTER = 127


@pytest.fixture
def env(channel, monkeypatch):
    monkeypatch.setattr(DriveCell, "HEARTBEAT_TIMEOUT_S", 0.3)
    monkeypatch.setattr(DriveCell, "SDO_TIMEOUT_S", 0.5)
    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 1.0)
    bus = BusSpec("virtual", channel)
    made = []

    def make(js=None, eds=GSK_EDS, guard=None, **kw):
        js = joints() if js is None else js
        sim = sim_cell.SimCell(bus, js, eds)
        sniffer = Sniffer(channel)
        cell = DriveCell(bus, js, eds, guard=guard if guard is not None else default_guard(),
                         **kw)
        made.append((cell, sniffer, sim))
        return cell, sniffer, sim

    yield make
    for cell, sniffer, sim in made:
        cell.shutdown()
        sniffer.close()
        sim.shutdown()


# ---------------------------------------------------------------------- pure parts
def test_master_heartbeat_paced_by_its_caller():
    sent = []
    hb = MasterHeartbeat(lambda i, d: sent.append((i, d)), 127, 0.02)
    assert hb.tick(0.0) and sent == [(0x77F, b"\x05")]
    assert not hb.tick(0.019)
    assert hb.tick(0.021) and not hb.tick(0.035) and hb.tick(0.04)
    assert hb.tick(1.0) and not hb.tick(1.019)  # after a gap: no burst, a fresh period
    assert len(sent) == 4


def test_emcy_classed_by_error_register():
    policy = EmcyPolicy()
    assert policy.classify(EmcyFrame(0x0000, 0x00, b"")) == EmcyClass.RESET
    assert policy.classify(EmcyFrame(0x4210, 0x08, b"")) == EmcyClass.WARNING  # no generic bit
    assert policy.classify(EmcyFrame(0x2310, 0x03, b"")) == EmcyClass.ERROR
    assert EmcyPolicy(stop_mask=0x08).classify(EmcyFrame(0x4210, 0x08, b"")) == EmcyClass.ERROR
    assert decode_register(0x13) == ("generic", "current", "communication")
    assert decode_register(0) == ()


def test_stop_settled_on_the_drives_own_word():
    assert not stop_settled(0x0217)  # quick stop active, moving
    assert stop_settled(0x0617)  # quick stop active + target reached (options 5..8)
    assert stop_settled(0x0250)  # switch on disabled (options 0..4)
    assert not stop_settled(0x021F)  # fault reaction active
    assert stop_settled(None)


def test_spec_checks_its_times():
    with pytest.raises(ConfigurationError, match="consumer heartbeat time"):
        SupervisionSpec(master_heartbeat_ms=100, consumer_time_ms=100)
    with pytest.raises(ConfigurationError, match="0x605A"):
        SupervisionSpec(quick_stop_option=9)
    assert rpdo_deadline_ms(SupervisionSpec(), 0.005) == 250  # the consumer time
    assert rpdo_deadline_ms(SupervisionSpec(consumer_time_ms=100), 0.05) == 500  # 10 periods
    assert rpdo_deadline_ms(SupervisionSpec(rpdo_timeout_ms=30), 0.02) == 30


def test_master_node_id_must_not_be_a_drive(env):
    with pytest.raises(ConfigurationError, match="also a drive"):
        DriveCell(BusSpec("virtual", "x"), joints(), GSK_EDS, guard=default_guard(),
                  supervision=SupervisionSpec(master_node_id=3))


# ---------------------------------------------------------------------- on the bus
def test_start_configures_every_drives_side(env):
    spec = SupervisionSpec(consumer_time_ms=150, abort_connection_option=2, quick_stop_option=5)
    js = [joint(i, direction=(-1) ** i, quick_stop_decel=3.0) for i in range(1, N + 1)]
    cell, _, sim = env(js, supervision=spec)
    cell.start(RATE)
    for d, j in zip(sim.drives, js, strict=True):
        assert d._read(0x1016, 1) == (MASTER << 16) | 150
        assert d._read(0x6007, 0) == 2 and d._read(0x605A, 0) == 5
        counts_per_rad = j.gear_ratio * j.counts_per_rev / (2 * np.pi)
        assert d._read(0x6085, 0) == pytest.approx(3.0 * counts_per_rad, abs=1)
        assert d._decel == pytest.approx(3.0, rel=1e-5)  # the simulated ramp uses it


def test_master_heartbeat_comes_from_the_loop_and_stops_with_it(env):
    cell, sniffer, _ = env(supervision=SupervisionSpec(master_heartbeat_ms=20))
    cell.start(RATE)
    sniffer.settle()
    assert sniffer.count(0x700 + MASTER) == 0  # nothing before the loop runs
    cell.run(wave, 25, lambda s: None, RATE)
    sniffer.settle()
    during = sniffer.count(0x700 + MASTER)
    assert 20 <= during <= 40  # one per 20 ms cycle at 50 Hz, plus the stop ramp's
    time.sleep(0.2)  # the loop is over: nothing may keep the heartbeat alive
    sniffer.settle()
    assert sniffer.count(0x700 + MASTER) == during


def test_a_master_that_stops_makes_every_drive_quick_stop_within_its_consumer_time(env):
    """The loop hangs (the sample hook never returns): the master heartbeat stops, and each
    simulated drive, by its own 0x1016 consumer and 0x6007 = quick stop, enters QUICK STOP
    ACTIVE within its consumer time of the last heartbeat."""
    consumer_s = 0.1
    cell, sniffer, sim = env(supervision=SupervisionSpec(
        master_heartbeat_ms=20, consumer_time_ms=int(consumer_s * 1000),
        abort_connection_option=3, quick_stop_option=6))
    cell.start(RATE)
    with hung_master(cell, wave, 200, 20, RATE, hang_s=10.0) as errors:
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not all(d.connection_events for d in sim.drives):
            time.sleep(0.01)
        sniffer.settle()
        with sniffer._lock:
            beats = [t for (i, _), t in zip(sniffer.frames, sniffer.stamps, strict=True)
                     if i == 0x700 + MASTER]
        for d in sim.drives:
            assert d.connection_events, f"drive {d.node_id} never noticed the master was gone"
            t_event, kind, who, state = d.connection_events[0]
            assert (kind, who, state) == ("heartbeat", MASTER, "OPERATION_ENABLED")
            last_beat = max(t for t in beats if t < t_event)
            assert consumer_s * 0.9 <= t_event - last_beat <= consumer_s + 0.05, (
                d.node_id, t_event - last_beat)
            assert d.state.name == "QUICK_STOP_ACTIVE"
        sniffer.settle()
        n_before = len(sniffer.rpdo_controlwords(1))
    # the master, back, knows it was gone too long: it stops and sends no "enable operation"
    # (option 6 would take a drive from QUICK STOP ACTIVE back to a stale setpoint)
    assert errors and isinstance(errors[0], MasterStalled), errors
    sniffer.settle()
    assert set(sniffer.rpdo_controlwords(1)[n_before:]) <= {0x02}
    assert all(d.state.name == "QUICK_STOP_ACTIVE" for d in sim.drives)


def test_shutdown_with_option_6_takes_the_ramp_time_not_two_seconds(env, caplog):
    decel = 4.0  # rad/s^2
    js = [joint(i, quick_stop_decel=decel) for i in range(1, N + 1)]
    cell, _, sim = env(js, supervision=SupervisionSpec(quick_stop_option=6))
    cell.start(RATE)
    fast = lambda k: 0.5 * (1.0 - np.cos(4.0 * k / RATE)) * np.ones(N)  # noqa: E731
    speed = {}

    def on_sample(s):
        if s.cycle == 12:
            speed["v"] = max(abs(d._dq) for d in sim.drives)
            cell.request_stop("test")

    with pytest.raises(DriveError):
        cell.run(fast, 100, on_sample, RATE)
    ramp = speed["v"] / decel
    assert ramp > 0.2
    caplog.set_level(logging.INFO, "drivers.cell.stopping")
    t0 = time.perf_counter()
    cell.shutdown()
    took = time.perf_counter() - t0
    assert 0.8 * ramp <= took <= ramp + 0.5 < cell.QUICK_STOP_TIMEOUT_S, (took, ramp)
    assert "did not report their stop done" not in caplog.text
    assert all(d.state.name == "SWITCH_ON_DISABLED" for d in sim.drives)  # disabled after


def test_emcy_warning_is_kept_and_the_run_goes_on(env):
    cell, _, sim = env()
    cell.start(RATE)

    def on_sample(s):
        if s.cycle == 5:
            sim.drive(2).send_emcy(0x4210, register=0x08)  # temperature, no generic bit

    summary = cell.run(wave, 20, on_sample, RATE)
    assert summary.cycles == 20
    kept = [w for w in cell.warnings if w["kind"] == "emcy"]
    assert len(kept) == 1 and kept[0]["node_id"] == 2 and kept[0]["code"] == 0x4210
    assert kept[0]["register_bits"] == ["temperature"]


def test_short_emcy_frame_is_accepted_and_an_error_stops(env):
    cell, _, _ = env()
    cell.start(RATE)
    tx = can.Bus(interface="virtual", channel=cell.bus_spec.channel)

    def on_sample(s):
        if s.cycle == 5:  # 3 bytes: code 0x2310, register 0x03 (generic + current)
            tx.send(can.Message(arbitration_id=0x83, data=b"\x10\x23\x03", is_extended_id=False))

    try:
        with pytest.raises(EmergencyReceived) as e:
            cell.run(wave, 100, on_sample, RATE)
    finally:
        tx.shutdown()
    assert e.value.node_id == 3 and e.value.code == 0x2310 and e.value.register == 0x03
    assert "generic, current" in str(e.value)


def _eds_without(tmp_path: Path, *sections: str) -> Path:
    text = GSK_EDS.read_text()
    out = []
    skip = False
    for line in text.splitlines():
        if line.startswith("["):
            name = line.strip("[]")
            skip = any(name == s or name.startswith(s + "sub") for s in sections)
        if not skip and not any(line.endswith("=0x" + s) for s in sections):
            out.append(line)
    path = tmp_path / "unwatched.eds"
    path.write_text("\n".join(out) + "\n")
    return path


def test_a_drive_that_cannot_watch_the_master_is_refused(env, tmp_path):
    eds = _eds_without(tmp_path, "1016", "6007")
    cell, _, _ = env(eds=eds)
    with pytest.raises(ConfigurationError, match="cannot notice a lost master"):
        cell.start(RATE)


def test_unwatched_drive_allowed_with_a_warning(env, tmp_path):
    eds = _eds_without(tmp_path, "1016", "6007")
    cell, _, _ = env(eds=eds, supervision=SupervisionSpec(allow_unwatched=True))
    cell.start(RATE)
    texts = [w["text"] for w in cell.warnings if w["kind"] == "supervision"]
    assert len(texts) == N and all("cannot notice a lost master" in t for t in texts)


def test_orderly_end_leaves_no_heartbeat_error_in_the_drives(env):
    cell, _, sim = env(supervision=SupervisionSpec(consumer_time_ms=100))
    cell.start(RATE)
    cell.run(wave, 10, lambda s: None, RATE)
    assert all(d._read(0x1016, 1) & 0xFFFF == 100 for d in sim.drives)
    cell.shutdown()
    time.sleep(0.3)  # three consumer times: a forgotten consumer would have fired by now
    assert [d.connection_events for d in sim.drives] == [[]] * N
    assert all(d._read(0x1016, 1) == MASTER << 16 for d in sim.drives)


def test_option_5_stops_on_the_slow_down_ramp_0x6084(env, tmp_path, caplog):
    eds = tmp_path / "with6084.eds"
    eds.write_text(GSK_EDS.read_text() + "\n[6084]\nParameterName=Profile deceleration\n"
                   "ObjectType=0x7\nDataType=0x0007\nAccessType=rw\nDefaultValue=0\n")
    slow, quick = 2.0, 8.0  # rad/s^2 joint side
    js = [joint(i, quick_stop_decel=quick) for i in range(1, N + 1)]
    cell, _, sim = env(js, eds=eds, supervision=SupervisionSpec(quick_stop_option=5))
    cell.start(RATE)
    for d, j in zip(sim.drives, js, strict=True):
        d.node.sdo[0x6084].raw = round(slow * j.gear_ratio * j.counts_per_rev / (2 * np.pi))
    fast = lambda k: 0.5 * (1.0 - np.cos(4.0 * k / RATE)) * np.ones(N)  # noqa: E731
    speed = {}

    def on_sample(s):
        if s.cycle == 12:
            speed["v"] = max(abs(d._dq) for d in sim.drives)
            cell.request_stop("test")

    with pytest.raises(DriveError):
        cell.run(fast, 100, on_sample, RATE)
    t0 = time.perf_counter()
    cell.shutdown()
    took = time.perf_counter() - t0
    ramp = speed["v"] / slow
    assert 0.8 * ramp <= took <= ramp + 0.5, (took, ramp, speed["v"] / quick)


def test_master_watch_knows_when_it_must_not_resume():
    spec = SupervisionSpec(consumer_time_ms=100, rpdo_timeout_ms=50)
    w = MasterWatch(lambda i, d: None, spec, 0.005, heartbeat_watched=True, rpdo_watched=True)
    w.check(0.0)  # nothing sent yet: nobody watches
    w.tick(0.0)
    w.rpdos_sent(0.0)
    w.check(0.039)
    with pytest.raises(MasterStalled, match="setpoints stopped for 41 ms"):
        w.check(0.041)  # 80 % of the 50 ms RPDO deadline
    w.rpdos_sent(0.07)
    with pytest.raises(MasterStalled, match="heartbeat stopped for 81 ms"):
        w.check(0.081)
    only_hb = MasterWatch(lambda i, d: None, spec, 0.005, heartbeat_watched=True,
                          rpdo_watched=False)
    only_hb.tick(0.0)
    only_hb.rpdos_sent(0.0)
    only_hb.check(0.079)  # the RPDO deadline was never written: only the heartbeat counts


ROS2 = Path("/work/shared/third_party/eds/ros2_cia402_slave.eds")


@pytest.mark.skipif(not ROS2.exists(), reason="third-party EDS not present")
def test_error_behaviour_0x1029_takes_a_drive_out_of_operational(env):
    """ros2's EDS has 0x1016 and 0x1029 but no 0x6007: the drive leaves NMT OPERATIONAL
    when the master goes silent (0x1029:1 = 0) and reacts by its default (fault)."""
    js = [joint(1, rated_current_a=None, rated_torque_nm=None, counts_per_rev=4096, eds=ROS2)]
    g = SetpointGuard(-np.ones(1), np.ones(1), np.ones(1), np.full(1, 20.0), 1 / RATE)
    cell, _, sim = env(js, eds=ROS2, guard=g)
    cell.start(RATE)
    d = sim.drives[0]
    assert d._read(0x1029, 1) == 0 and d._read(0x1016, 1) >> 16 == MASTER
    assert any("0x6007" in str(w["text"]) for w in cell.warnings)
    with hung_master(cell, lambda k: np.zeros(1), 50, 5, RATE, hang_s=5.0) as errors:
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not d.connection_events:
            time.sleep(0.01)
        assert d.connection_events and d.connection_events[0][1] == "heartbeat"
        assert d.nmt_state == 127  # PRE-OPERATIONAL
        assert d.state.name in ("FAULT", "FAULT_REACTION_ACTIVE")
    assert errors and isinstance(errors[0], MasterStalled)
