import pytest
from canopen.sdo import SdoAbortedError

from drivers.drive.cia402 import (
    Cia402Drive,
    OpMode,
    State,
    interpolation_period,
    state_from_statusword,
)
from drivers.errors import ConfigurationError, SdoError, StateTransitionTimeout

from .conftest import GSK_EDS, joint, window_counts
from .localdrive import LocalDrive


@pytest.fixture
def fast(monkeypatch):
    monkeypatch.setattr(Cia402Drive, "STATE_TIMEOUT_S", 0.5)
    monkeypatch.setattr(Cia402Drive, "SDO_TIMEOUT_S", 0.3)


def test_statusword_decoding():
    assert state_from_statusword(0x0250) == State.SWITCH_ON_DISABLED
    assert state_from_statusword(0x0231) == State.READY_TO_SWITCH_ON
    assert state_from_statusword(0x0233) == State.SWITCHED_ON
    assert state_from_statusword(0x1637) == State.OPERATION_ENABLED
    assert state_from_statusword(0x0617) == State.QUICK_STOP_ACTIVE
    assert state_from_statusword(0x021F) == State.FAULT_REACTION_ACTIVE
    assert state_from_statusword(0x0208) == State.FAULT
    assert state_from_statusword(0x0000) == State.NOT_READY


def test_interpolation_period():
    assert interpolation_period(0.005) == (5, -3)
    assert interpolation_period(0.0025) == (25, -4)
    # 3.333 ms: 333e-5 does not fit UNSIGNED8, the closest that does is 33e-4
    assert interpolation_period(1 / 300) == (33, -4)


def test_configure_writes_csp_heartbeat_periods_and_mapping(master, channel):
    peer = LocalDrive(channel, 3, GSK_EDS)
    peer.node.data_store[0x1005] = {0: (0x40000080).to_bytes(4, "little")}  # SYNC producer
    try:
        j = joint(3)
        drive = Cia402Drive(master, j, GSK_EDS)
        layout = drive.configure(period_s=0.005, heartbeat_period_ms=50)
        assert layout.torque_source == "current"
        assert peer.raw(0x1005) == 0x80  # the master is the only SYNC producer
        assert peer.node.nmt.state == "PRE-OPERATIONAL"
        assert peer.raw(0x6060) == OpMode.CSP
        assert peer.raw(0x1017) == 50
        assert peer.raw(0x1006) == 5000
        assert (peer.raw(0x60C2, 1), peer.raw(0x60C2, 2)) == (5, -3)
        assert peer.raw(0x6065) == window_counts(j)
        assert peer.raw(0x1A00, 0) == 3
        assert [peer.raw(0x1A00, s) for s in (1, 2, 3)] == [0x60640020, 0x60780010, 0x60410010]
        assert peer.raw(0x1800, 1) & 0x7FF == 0x183 and not peer.raw(0x1800, 1) & (1 << 31)
        assert peer.raw(0x1800, 2) == 1
        assert peer.raw(0x1600, 0) == 2
        assert [peer.raw(0x1600, s) for s in (1, 2)] == [0x607A0020, 0x60400010]
        assert peer.raw(0x1400, 1) & 0x7FF == 0x203 and not peer.raw(0x1400, 1) & (1 << 31)
        assert peer.raw(0x1400, 2) == 1
        # the drive's other PDOs are switched off
        assert peer.raw(0x1801, 1) & (1 << 31)
    finally:
        peer.close()


def test_enable_operation_walks_the_state_machine(master, channel, fast):
    peer = LocalDrive(channel, 1, GSK_EDS)
    try:
        drive = Cia402Drive(master, joint(1), GSK_EDS)
        drive.enable_operation()
        assert peer.controlwords == [0x06, 0x07, 0x0F]
        assert drive.state() == State.OPERATION_ENABLED
        drive.quick_stop()
        assert drive.state() == State.QUICK_STOP_ACTIVE
        drive.disable()
        assert peer.controlwords[-2:] == [0x02, 0x00]
    finally:
        peer.close()


def test_fault_reset_uses_rising_edge(master, channel, fast):
    peer = LocalDrive(channel, 2, GSK_EDS, state="FAULT")
    peer.prev_cw = 0x80  # bit 7 already high: only a fresh 0 -> 1 edge resets
    try:
        drive = Cia402Drive(master, joint(2), GSK_EDS)
        drive.enable_operation()
        assert peer.controlwords[:2] == [0x00, 0x80]
        assert peer.controlwords[2:] == [0x06, 0x07, 0x0F]
        assert drive.state() == State.OPERATION_ENABLED
    finally:
        peer.close()


def test_drive_that_never_changes_state_times_out(master, channel, fast):
    peer = LocalDrive(channel, 4, GSK_EDS, frozen=True)
    try:
        drive = Cia402Drive(master, joint(4), GSK_EDS)
        with pytest.raises(StateTransitionTimeout) as e:
            drive.enable_operation()
        assert e.value.wanted == "READY_TO_SWITCH_ON"
        assert e.value.seen == "SWITCH_ON_DISABLED"
        assert e.value.node_id == 4
    finally:
        peer.close()


def test_mode_not_shown_times_out(master, channel, fast):
    peer = LocalDrive(channel, 5, GSK_EDS, frozen=True)
    try:
        drive = Cia402Drive(master, joint(5), GSK_EDS)
        with pytest.raises(StateTransitionTimeout, match="CSP"):
            drive.configure(0.005, 50)
    finally:
        peer.close()


def test_absent_drive_is_sdo_error_without_abort_code(master, fast):
    drive = Cia402Drive(master, joint(9), GSK_EDS)
    with pytest.raises(SdoError) as e:
        drive.configure(0.005, 50)
    assert e.value.abort_code is None and e.value.node_id == 9


def test_sdo_abort_keeps_the_code(master, channel, fast):
    peer = LocalDrive(channel, 6, GSK_EDS)
    try:
        drive = Cia402Drive(master, joint(6), GSK_EDS)
        with pytest.raises(SdoError) as e:
            drive.sdo_write(0x6041, None, 1)
        assert e.value.abort_code == 0x06010002
        assert "read only" in e.value.explanation
        assert isinstance(e.value.__cause__, SdoAbortedError)
    finally:
        peer.close()


def test_rated_values_disagreeing_with_config(master, channel, fast):
    peer = LocalDrive(channel, 7, GSK_EDS)
    try:
        drive = Cia402Drive(master, joint(7, rated_current_a=4.0), GSK_EDS)
        with pytest.raises(ConfigurationError, match="rated current"):
            drive.configure(0.005, 50)
    finally:
        peer.close()


def test_bad_eds_is_configuration_error(master, tmp_path):
    bad = tmp_path / "broken.eds"
    bad.write_text("this is not an EDS\n")
    with pytest.raises(ConfigurationError, match=r"broken\.eds"):
        Cia402Drive(master, joint(1), bad)
