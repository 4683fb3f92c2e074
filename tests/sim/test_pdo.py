"""SYNC -> TPDO per the master's mapping, RPDO setpoints followed through the servo lag."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from drivers.sim.cell import SimCell
from drivers.sim.physics import ServoPhysics
from drivers.sim.statemachine import DriveState
from tests.sim.conftest import joint
from tests.sim.helpers import EDS, enable


def test_no_tpdo_before_operational_then_one_per_sync_with_the_default_mapping(bus, master) -> None:
    q0 = np.array([0.1, -0.2])
    with SimCell(bus, [joint(1), joint(2)], EDS, q0=q0) as cell:
        master.sync(3)
        assert not master.log.wait(lambda: bool(master.log.of(0x181)), 0.1)
        master.node(1).nmt.state = "OPERATIONAL"
        master.node(2).nmt.state = "OPERATIONAL"
        master.sync(5, wait_ids=(0x181, 0x182))
        for node_id in (1, 2):
            frames = master.log.of(0x180 + node_id)
            assert len(frames) == 5
            pos, cur, sw = struct.unpack("<ihH", frames[-1][1])
            d = cell.drive(node_id)
            assert pos == d.counts_from_q(q0[node_id - 1])
            assert cur == 0  # no load in the servo-only physics
            assert sw & 0x4F == 0x40  # switch on disabled
        assert cell.sync_count == 8


def test_remapped_tpdo_and_second_tpdo_arrive_with_the_new_layout(bus, master) -> None:
    with SimCell(bus, [joint(3)], EDS, q0=np.array([0.3])) as cell:
        node = master.node(3)
        node.tpdo.read()
        node.tpdo[1].clear()
        node.tpdo[1].add_variable(0x6041)
        node.tpdo[1].add_variable(0x6061)
        node.tpdo[1].add_variable(0x6064)
        node.tpdo[1].trans_type = 1
        node.tpdo[1].enabled = True
        node.tpdo[2].clear()
        node.tpdo[2].add_variable(0x606C)
        node.tpdo[2].trans_type = 2  # every second SYNC
        node.tpdo[2].enabled = True
        node.tpdo.save()
        node.sdo[0x6060].raw = 8
        node.nmt.state = "OPERATIONAL"
        master.sync(4, wait_ids=(0x183,))
        sw, mode, pos = struct.unpack("<Hbi", master.log.of(0x183)[-1][1])
        assert mode == 8 and pos == cell.drive(3).counts_from_q(0.3) and sw & 0x40
        assert master.log.wait(lambda: len(master.log.of(0x283)) == 2, 0.5)
        assert all(len(d) == 4 for _, d in master.log.of(0x283))


def test_rpdo_target_is_followed_with_the_servo_lag(bus, master) -> None:
    bw = 40.0
    dt = 0.002
    physics = ServoPhysics(1, servo_bandwidth_hz=bw)
    with SimCell(bus, [joint(1)], EDS, physics=physics) as cell:
        node = master.node(1)
        node.sdo[0x1006].raw = round(dt * 1e6)
        enable(node)
        node.rpdo.read()
        node.nmt.state = "OPERATIONAL"
        drive = cell.drive(1)
        v = 0.5  # rad/s ramp
        positions = []
        for k in range(1, 201):
            node.rpdo[1]["Target position"].raw = drive.counts_from_q(v * k * dt)
            node.rpdo[1]["Controlword"].raw = 0x0F
            node.rpdo[1].transmit()
            master.sync(1, wait_ids=(0x181,))
            positions.append(struct.unpack("<ihH", master.log.of(0x181)[-1][1])[0])
        assert drive.state == DriveState.OPERATION_ENABLED
        q = np.array([drive.q_from_counts(c) for c in positions])
        t = np.arange(1, 201) * dt
        # steady state: 2/w behind the setpoint ramp (the sample of SYNC k is the state at
        # t_k, the reference interpolated up to the k-th setpoint)
        lag = (v * t[-1] - q[-1]) / v
        expected = 2.0 / (2 * np.pi * bw)
        assert abs(lag - expected) < 0.1 * expected
        assert np.all(np.diff(q) >= -1e-9)  # monotone, no overshoot on a ramp
        truth = cell.truth_arrays()
        assert truth["q"].shape == (200, 1)
        np.testing.assert_allclose(truth["t"], t, rtol=1e-9)


def test_rpdo_controlword_drives_the_state_machine_and_short_rpdo_is_refused(bus, master) -> None:
    with SimCell(bus, [joint(2)], EDS) as cell:
        node = master.node(2)
        node.sdo[0x6060].raw = 8
        node.nmt.state = "OPERATIONAL"
        master.sync(1, wait_ids=(0x182,))
        for cw in (0x06, 0x07, 0x0F):
            master.send(0x202, struct.pack("<iH", 0, cw))
            master.sync(1, wait_ids=(0x182,))
        assert cell.drive(2).state == DriveState.OPERATION_ENABLED
        master.send(0x202, b"\x00\x00")  # 2 bytes instead of 6
        frames = master.log.wait_count(0x82, 1, timeout=1.0)
        assert frames and frames[-1][1][:2] == struct.pack("<H", 0x8210)


def test_truth_ring_buffer_keeps_the_last_samples_in_order() -> None:
    from drivers.sim.truth_buffer import TruthBuffer

    buf = TruthBuffer(2, capacity=5)
    for k in range(1, 9):
        v = np.array([k, -k], float)
        buf.append(k, 0.01 * k, v, 2 * v, 3 * v, 4 * v)
    assert len(buf) == 5
    a = buf.arrays()
    assert a["sync_index"].tolist() == [4, 5, 6, 7, 8]
    np.testing.assert_allclose(a["tau_true"][:, 1], [-16, -20, -24, -28, -32])
    assert buf[-1].sync_index == 8 and buf[0].sync_index == 4
    np.testing.assert_allclose(buf[-1].ddq, [24, -24])
    with pytest.raises(IndexError):
        buf[5]


def test_a_physics_error_is_counted_and_the_cell_keeps_serving(bus, master) -> None:
    class Broken(ServoPhysics):
        def step(self, q_cmd, dt):
            raise ValueError("boom")

    with SimCell(bus, [joint(1)], EDS, physics=Broken(1)) as cell:
        node = master.node(1)
        master.sync(3)
        assert node.sdo[0x1000].raw == 0x00020192  # still answering
        assert cell.sync_errors == 3 and cell.sync_count == 3


def test_event_driven_tpdo_is_sent_on_change_only(bus, master) -> None:
    with SimCell(bus, [joint(1)], EDS):
        node = master.node(1)
        node.tpdo.read()
        node.tpdo[1].trans_type = 255
        node.tpdo.save()
        node.nmt.state = "OPERATIONAL"
        master.sync(5)
        node.sdo[0x1000].raw  # noqa: B018  (SDO answered: the SYNCs were served)
        assert len(master.log.of(0x181)) == 1  # nothing changed after the first
        node.sdo[0x6040].raw = 0x06  # statusword changes
        master.sync(3)
        node.sdo[0x1000].raw  # noqa: B018
        assert len(master.log.of(0x181)) == 2


def test_a_cell_of_mixed_third_party_drives_enables_and_answers(bus, master) -> None:
    from tests.sim.helpers import THIRD_PARTY

    if len(THIRD_PARTY) < 2:
        pytest.skip("third-party EDS not present")
    eds = [EDS, *THIRD_PARTY[:2]]
    with SimCell(bus, [joint(1), joint(2), joint(3)], eds) as cell:
        for node_id, path in zip((1, 2, 3), eds, strict=True):
            node = master.node(node_id, path)
            enable(node)
            assert cell.drive(node_id).state == DriveState.OPERATION_ENABLED, path.name
            assert node.sdo[0x6061].raw == 8
            node.tpdo.read()
            # CiA 301: a valid PDO's COB-ID cannot change, not even in the write that
            # sets bit 31 (canopen's save() does both at once): make it invalid first
            node.tpdo[1].enabled = False
            node.tpdo[1].save()
            node.tpdo[1].clear()
            node.tpdo[1].add_variable(0x6064)
            node.tpdo[1].add_variable(0x6041)
            node.tpdo[1].cob_id = 0x180 + node_id
            node.tpdo[1].trans_type = 1
            node.tpdo[1].enabled = True
            node.tpdo.save()
            node.nmt.state = "OPERATIONAL"
        master.sync(2, wait_ids=(0x181, 0x182, 0x183))
        for node_id in (1, 2, 3):
            pos, sw = struct.unpack("<iH", master.log.of(0x180 + node_id)[-1][1])
            assert sw & 0x6F == 0x27 and pos == cell.drive(node_id).counts_from_q(0.0)
        assert [d.has_current for d in cell.drives] == [0x6078 in d.od for d in cell.drives]


def test_sync_period_from_0x60c2_or_measured_from_the_frames(bus, master) -> None:
    with SimCell(bus, [joint(1)], EDS) as cell:
        node = master.node(1)
        node.nmt.state = "OPERATIONAL"
        master.sync(3, wait_ids=(0x181,))
        t = cell.truth_arrays()["t"]
        assert t[0] == 0.0 and np.all(np.diff(t) > 0.0)  # measured: wall time between SYNCs
        node.sdo[0x60C2][1].raw = 4
        node.sdo[0x60C2][2].raw = -3
        master.sync(3, wait_ids=(0x181,))
        np.testing.assert_allclose(np.diff(cell.truth_arrays()["t"])[-3:], 0.004, rtol=1e-12)
        node.sdo[0x1006].raw = 2500  # 0x1006 wins over 0x60C2
        master.sync(2, wait_ids=(0x181,))
        np.testing.assert_allclose(np.diff(cell.truth_arrays()["t"])[-2:], 0.0025, rtol=1e-12)


def test_answers_carry_the_time_a_hardware_drive_would_put_them_on_the_wire(bus, master) -> None:
    """Stamp of drive i's TPDO = SYNC stamp + ANSWER_LATENCY_S + i frame times, however
    late the simulator's thread ran; other frames carry their send time."""
    import can

    with can.Bus(interface="virtual", channel=bus.channel) as spy, \
            SimCell(bus, [joint(1), joint(2)], EDS) as cell:
        for node_id in (1, 2):
            master.node(node_id).nmt.state = "OPERATIONAL"
        master.sync(3, wait_ids=(0x181, 0x182))
        frames = []
        while (m := spy.recv(0.05)) is not None:
            frames.append(m)
        frame_s = (47 + 64) / bus.bitrate
        syncs = [m.timestamp for m in frames if m.arbitration_id == 0x80]
        answered = 0
        for s in syncs:
            for i, cob in enumerate((0x181, 0x182)):
                want = s + cell.ANSWER_LATENCY_S + i * frame_s
                answered += any(m.arbitration_id == cob and m.timestamp == pytest.approx(
                    want, abs=1e-9) for m in frames)
        assert len(syncs) == 3 and answered == 6
        beats = [m for m in frames if m.arbitration_id in (0x701, 0x702)]
        assert all(m.timestamp > syncs[0] - 5.0 for m in beats)  # send time, not 0
