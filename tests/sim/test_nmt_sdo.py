"""NMT, SDO and heartbeat of simulated drives, seen from a RemoteNode on another bus instance."""

from __future__ import annotations

import numpy as np
import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.sim.cell import SimCell
from drivers.sim.drive import NMT_OPERATIONAL, NMT_PRE_OPERATIONAL, NMT_STOPPED
from drivers.sim.statemachine import DriveState
from tests.sim.conftest import joint
from tests.sim.helpers import EDS


def test_boot_up_message_then_sdo_upload_and_download(bus, master) -> None:
    with SimCell(bus, [joint(1), joint(2)], EDS) as cell:
        assert master.log.wait_count(0x701, 1) and master.log.wait_count(0x702, 1)
        assert master.log.of(0x701)[0][1] == b"\x00"  # boot-up
        node = master.node(2)
        assert node.sdo[0x1000].raw == 0x00020192
        assert node.sdo[0x1008].raw == "GSK 150SJTRG servo (dynid model)"
        assert node.sdo[0x6075].raw == 7500  # commissioned from the JointSpec, mA
        assert node.sdo[0x6076].raw == 10000  # mN·m
        assert node.sdo[0x6065].raw == round(0.05 * 12 * 131072 / (2 * np.pi))  # counts
        node.sdo[0x6065].raw = 12345
        assert node.sdo[0x6065].raw == 12345
        assert cell.drive(2).node.data_store[0x6065][0] == (12345).to_bytes(4, "little")
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo.upload(0x2345, 0)
        assert exc.value.code == 0x06020000  # object does not exist
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo[0x6041].raw = 0
        assert exc.value.code == 0x06010002  # read only
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo[0x6060].raw = 3  # profile velocity: not in 0x6502
        assert exc.value.code == 0x06090030


def test_actual_position_is_in_encoder_counts_of_the_joint_spec(bus, master) -> None:
    specs = [joint(1, direction=-1, offset_counts=1000, gear_ratio=30.0)]
    q0 = np.array([0.25])
    with SimCell(bus, specs, EDS, q0=q0):
        node = master.node(1)
        expected = 1000 - 0.25 * 30.0 * 131072 / (2 * np.pi)
        assert node.sdo[0x6064].raw == round(expected)


def test_heartbeat_arrives_at_the_period_written_to_0x1017(bus, master) -> None:
    with SimCell(bus, [joint(1)], EDS) as cell:
        node = master.node(1)
        assert master.log.wait_count(0x701, 1)[0][1] == b"\x00"  # boot-up first
        node.sdo[0x1017].raw = 20
        frames = master.log.wait_count(0x701, 14, timeout=2.0)[1:]  # skip the boot-up
        assert len(frames) >= 13
        t = np.array([f[0] for f in frames])
        period = np.median(np.diff(t))
        assert 0.015 < period < 0.027
        assert frames[-1][1] == bytes([NMT_PRE_OPERATIONAL])
        node.nmt.state = "OPERATIONAL"
        master.log.wait(lambda: master.log.of(0x701)[-1][1] == bytes([NMT_OPERATIONAL]), 1.0)
        assert cell.drive(1).nmt_state == NMT_OPERATIONAL
        assert master.log.of(0x701)[-1][1] == bytes([NMT_OPERATIONAL])
        node.sdo[0x1017].raw = 0
        n_before = len(master.log.of(0x701))
        assert not master.log.wait(lambda: len(master.log.of(0x701)) > n_before + 1, 0.1)


def test_stopped_drive_does_not_answer_sdo_and_reset_communication_boots_again(bus, master) -> None:
    with SimCell(bus, [joint(1)], EDS) as cell:
        node = master.node(1)
        node.sdo.RESPONSE_TIMEOUT = 0.2
        node.sdo[0x1017].raw = 50
        node.sdo[0x1800][1].raw = 0x80000181  # communication parameters written...
        node.sdo[0x1A00][0].raw = 0
        node.nmt.state = "STOPPED"
        master.log.wait(lambda: cell.drive(1).nmt_state == NMT_STOPPED, 1.0)
        with pytest.raises(SdoCommunicationError):
            node.sdo[0x1000].raw  # noqa: B018
        n_boot = sum(1 for _, d in master.log.of(0x701) if d == b"\x00")
        node.nmt.state = "RESET COMMUNICATION"
        assert master.log.wait(
            lambda: sum(1 for _, d in master.log.of(0x701) if d == b"\x00") > n_boot, 1.0
        )
        assert cell.drive(1).nmt_state == NMT_PRE_OPERATIONAL
        assert node.sdo[0x1017].raw == 0  # ...and reset to the EDS default
        assert node.sdo[0x1A00][0].raw == 3
        assert node.sdo[0x1800][1].raw == 0x181


def test_pdo_mapping_follows_cia301_rules(bus, master) -> None:
    with SimCell(bus, [joint(1)], EDS):
        node = master.node(1)
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo[0x1A00][0].raw = 0  # TPDO1 is valid: its mapping is frozen
        assert exc.value.code == 0x06010000
        node.sdo[0x1800][1].raw = 0x80000181
        with pytest.raises(SdoAbortedError):
            node.sdo[0x1A00][1].raw = 0x60410010  # entries only while sub 0 is 0
        node.sdo[0x1A00][0].raw = 0
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo[0x1A00][1].raw = 0x60650020  # following error window: not mappable
        assert exc.value.code == 0x06040041
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo[0x1A00][1].raw = 0x60640010  # wrong length
        assert exc.value.code == 0x06040041
        for s, entry in enumerate([0x60640020, 0x606C0020, 0x60410010], start=1):
            node.sdo[0x1A00][s].raw = entry
        with pytest.raises(SdoAbortedError) as exc:
            node.sdo[0x1A00][0].raw = 3  # 80 bits > 64
        assert exc.value.code == 0x06040042
        node.sdo[0x1A00][0].raw = 2
        node.sdo[0x1800][1].raw = 0x181
        with pytest.raises(SdoAbortedError):
            node.sdo[0x1800][1].raw = 0x191  # a valid COB-ID changes only through invalid


def test_mode_display_starts_from_the_eds_default_and_reset_node_restores_it(bus, master) -> None:
    from tests.sim.helpers import THIRD_PARTY

    e35 = [p for p in THIRD_PARTY if p.name == "e35.eds"]
    if not e35:
        pytest.skip("third-party EDS not present")
    with SimCell(bus, [joint(1)], e35[0]) as cell:
        node = master.node(1, e35[0])
        assert node.sdo[0x6060].raw == 1 and node.sdo[0x6061].raw == 1  # e35 default: PP
        node.sdo[0x6060].raw = 8
        assert node.sdo[0x6061].raw == 8
        n_boot = len(master.log.of(0x701))
        node.nmt.state = "RESET"
        assert master.log.wait(lambda: len(master.log.of(0x701)) > n_boot, 1.0)
        assert node.sdo[0x6061].raw == 1
        assert cell.drive(1).state == DriveState.SWITCH_ON_DISABLED
