"""The driver configures drives described by third-party EDS files, not only our own."""

import canopen
import pytest

from drivers.drive.cia402 import Cia402Drive, State
from drivers.drive.pdo import choose_layout
from drivers.errors import ConfigurationError

from .conftest import THIRD_PARTY, joint
from .localdrive import LocalDrive

E35 = THIRD_PARTY / "e35.eds"
ROS2 = THIRD_PARTY / "ros2_cia402_slave.eds"

pytestmark = pytest.mark.skipif(not E35.exists() or not ROS2.exists(),
                                reason="third-party EDS files not present")


@pytest.fixture
def fast(monkeypatch):
    monkeypatch.setattr(Cia402Drive, "STATE_TIMEOUT_S", 0.5)
    monkeypatch.setattr(Cia402Drive, "SDO_TIMEOUT_S", 0.5)


def test_e35_configured_with_current_and_its_rated_values(master, channel, fast):
    # e35 reports 3000 mA / 310 mN·m; several of its objects have no default (seeded by the peer)
    peer = LocalDrive(channel, 5, E35)
    try:
        # its factor group: 0x608F = 2000 increments per revolution, feed 1/1 (set to 2000/1
        # so that a position unit is an increment)
        drive = Cia402Drive(master, joint(5, rated_current_a=3.0, rated_torque_nm=0.31,
                                          counts_per_rev=2000), E35)
        layout = drive.configure(0.005, 50)
        assert layout.torque_source == "current"
        # its EDS fixes TPDO1 COB-ID at 0x1A0 (node 32); we use the predefined set for node 5
        assert peer.raw(0x1800, 1) & 0x7FF == 0x185
        assert [peer.raw(0x1A00, s) for s in range(1, peer.raw(0x1A00, 0) + 1)] == [
            0x60640020, 0x60780010, 0x60410010]
        assert [peer.raw(0x1600, s) for s in range(1, peer.raw(0x1600, 0) + 1)] == [
            0x607A0020, 0x60400010]
        assert peer.raw(0x6060) == 8
        assert (peer.raw(0x6092, 1), peer.raw(0x6092, 2)) == (2000, 1)
        assert drive.units.counts_per_unit == 1.0 and "0x6092" in drive.notes[0]
        assert peer.raw(0x6066) == 10  # 2 cycles of 5 ms
        drive.enable_operation()
        assert drive.state() == State.OPERATION_ENABLED
    finally:
        peer.close()


def test_e35_rated_mismatch_refused(master, channel, fast):
    peer = LocalDrive(channel, 5, E35)
    try:
        drive = Cia402Drive(master, joint(5, counts_per_rev=2000), E35)  # 7.5 A vs its 3 A
        with pytest.raises(ConfigurationError, match="0x6075"):
            drive.configure(0.005, 50)
    finally:
        peer.close()


def test_ros2_slave_has_no_current_or_torque(master, channel, fast):
    peer = LocalDrive(channel, 2, ROS2)
    try:
        drive = Cia402Drive(master, joint(2, rated_current_a=None, rated_torque_nm=None), ROS2)
        layout = drive.configure(0.005, 50)
        assert layout.torque_source == "none"
        assert [peer.raw(0x1A00, s) for s in range(1, peer.raw(0x1A00, 0) + 1)] == [
            0x60640020, 0x60410010]
        # its default RPDO1/TPDO1 COB-IDs were disabled (bit 31); now enabled
        assert not peer.raw(0x1400, 1) & (1 << 31)
        assert not peer.raw(0x1800, 1) & (1 << 31)
        drive.enable_operation()
    finally:
        peer.close()


def test_layout_decodes_frames_of_both():
    e35 = choose_layout(canopen.import_od(str(E35), 5), 5)
    assert e35.tpdo_size == 8
    v = e35.decode_tpdo(bytes.fromhex("feffffff" "e803" "3712"))
    assert (v.position, v.actual, v.statusword) == (-2, 1000, 0x1237)
    ros = choose_layout(canopen.import_od(str(ROS2), 2), 2)
    assert ros.tpdo_size == 6
    v = ros.decode_tpdo(bytes.fromhex("10000000" "5002"))
    assert (v.position, v.actual, v.statusword) == (16, None, 0x0250)
    assert ros.encode_rpdo(-1, 0x0F) == bytes.fromhex("ffffffff" "0f00")
    with pytest.raises(ConfigurationError, match="torque_source"):
        choose_layout(canopen.import_od(str(ROS2), 2), 2, "current")


def test_mixed_cell_runs_with_simulated_third_party_drives(channel, monkeypatch):
    """D2's SimDrive built from each EDS: the whole cycle works, ros2's drive without torque."""
    import numpy as np

    sim_cell = pytest.importorskip("drivers.sim.cell")
    from drivers.cell.drive_cell import DriveCell
    from drivers.cell.supervision import SupervisionSpec
    from drivers.cycle.guard import SetpointGuard
    from drivers.spec import BusSpec

    from .conftest import GSK_EDS

    monkeypatch.setattr(canopen.Network, "NOTIFIER_CYCLE", 0.05)
    js = [joint(1),
          joint(2, rated_current_a=3.0, rated_torque_nm=0.31, counts_per_rev=2000, eds=E35),
          joint(3, rated_current_a=None, rated_torque_nm=None, counts_per_rev=4096, eds=ROS2)]
    bus = BusSpec("virtual", channel)
    g = SetpointGuard(-np.ones(3), np.ones(3), np.ones(3), np.full(3, 20.0), 0.02)
    samples = []
    # e35 has neither 0x1016 nor an RPDO event timer: it cannot watch the master, which is
    # refused unless accepted, and then named in the cell's warnings
    with sim_cell.SimCell(bus, js, GSK_EDS), DriveCell(bus, js, GSK_EDS, guard=g) as cell, \
            pytest.raises(ConfigurationError, match="drive 2 cannot notice a lost master"):
        cell.start(50.0)
    with sim_cell.SimCell(bus, js, GSK_EDS), DriveCell(
            bus, js, GSK_EDS, guard=g,
            supervision=SupervisionSpec(allow_unwatched=True)) as cell:
        cell.start(50.0)
        assert [w["node_id"] for w in cell.warnings
                if "cannot notice" in str(w["text"])] == [2]
        assert cell.torque_sources() == ("current", "current", "none")
        cell.run(lambda k: 0.1 * (1 - np.cos(2 * k / 50)) * np.ones(3), 20, samples.append, 50.0)
    assert all(s.valid for s in samples)
    last = samples[-1]
    assert np.all(np.abs(last.q - last.q_cmd) < 0.05) and last.q[2] > 0.005
    assert np.isfinite(last.tau[:2]).all() and np.isnan(last.tau[2]) and np.isnan(last.cur[2])
