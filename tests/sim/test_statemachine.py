"""CiA 402 state machine: pure transitions, and over the bus by SDO / RPDO."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sim.cell import SimCell
from drivers.sim.statemachine import (
    DriveState,
    on_controlword,
    on_standstill,
    state_from_statusword,
    statusword,
)
from tests.sim.conftest import joint
from tests.sim.helpers import EDS, enable

S = DriveState


@pytest.mark.parametrize(
    ("state", "cw", "expected"),
    [
        (S.SWITCH_ON_DISABLED, 0x06, S.READY_TO_SWITCH_ON),  # 2
        (S.SWITCH_ON_DISABLED, 0x0F, S.SWITCH_ON_DISABLED),  # no jump over states
        (S.READY_TO_SWITCH_ON, 0x07, S.SWITCHED_ON),  # 3
        (S.READY_TO_SWITCH_ON, 0x00, S.SWITCH_ON_DISABLED),  # 7
        (S.SWITCHED_ON, 0x0F, S.OPERATION_ENABLED),  # 4
        (S.SWITCHED_ON, 0x06, S.READY_TO_SWITCH_ON),  # 6
        (S.SWITCHED_ON, 0x02, S.SWITCH_ON_DISABLED),  # 10
        (S.OPERATION_ENABLED, 0x07, S.SWITCHED_ON),  # 5
        (S.OPERATION_ENABLED, 0x06, S.READY_TO_SWITCH_ON),  # 8
        (S.OPERATION_ENABLED, 0x00, S.SWITCH_ON_DISABLED),  # 9
        (S.OPERATION_ENABLED, 0x02, S.QUICK_STOP_ACTIVE),  # 11
        (S.OPERATION_ENABLED, 0x0F, S.OPERATION_ENABLED),
        (S.QUICK_STOP_ACTIVE, 0x00, S.SWITCH_ON_DISABLED),  # 12
        (S.QUICK_STOP_ACTIVE, 0x0F, S.QUICK_STOP_ACTIVE),  # option 2: no way back
        (S.FAULT, 0x06, S.FAULT),
        (S.FAULT_REACTION_ACTIVE, 0x80, S.FAULT_REACTION_ACTIVE),
    ],
)
def test_controlword_transitions(state: DriveState, cw: int, expected: DriveState) -> None:
    assert on_controlword(state, cw, 0x00) == expected


def test_fault_reset_needs_a_rising_edge_and_stopping_states_end_per_option() -> None:
    assert on_controlword(S.FAULT, 0x80, 0x00) == S.SWITCH_ON_DISABLED
    assert on_controlword(S.FAULT, 0x80, 0x80) == S.FAULT  # bit 7 held high: no reset
    assert on_controlword(S.QUICK_STOP_ACTIVE, 0x0F, 0, quick_stop_option=6) == S.OPERATION_ENABLED
    assert on_standstill(S.QUICK_STOP_ACTIVE, 2) == S.SWITCH_ON_DISABLED
    assert on_standstill(S.QUICK_STOP_ACTIVE, 6) == S.QUICK_STOP_ACTIVE
    assert on_standstill(S.FAULT_REACTION_ACTIVE, 2) == S.FAULT


def test_statusword_round_trips_every_state_and_flags() -> None:
    for st in DriveState:
        word = statusword(st, following=True, following_error=True)
        assert state_from_statusword(word) == st
        assert word & (1 << 12) and word & (1 << 13)
    assert statusword(S.SWITCH_ON_DISABLED) & 0x4F == 0x40
    assert statusword(S.OPERATION_ENABLED) & 0x6F == 0x27
    assert statusword(S.FAULT) & 0x4F == 0x08
    assert statusword(S.QUICK_STOP_ACTIVE) & 0x6F == 0x07


def test_enable_sequence_by_sdo_reaches_operation_enabled(bus, master) -> None:
    with SimCell(bus, [joint(1)], EDS) as cell:
        node = master.node(1)
        seen = [state_from_statusword(node.sdo[0x6041].raw)]
        node.sdo[0x6060].raw = 8
        assert node.sdo[0x6061].raw == 8  # display mirrors
        for cw in (0x06, 0x07, 0x0F):
            node.sdo[0x6040].raw = cw
            seen.append(state_from_statusword(node.sdo[0x6041].raw))
        assert seen == [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON,
                        S.OPERATION_ENABLED]  # fmt: skip
        assert cell.drive(1).state == S.OPERATION_ENABLED
        assert node.sdo[0x6041].raw & (1 << 12)  # CSP: following the target


def test_fault_then_reset_only_on_a_rising_edge_of_bit_7(bus, master) -> None:
    with SimCell(bus, [joint(1)], EDS) as cell:
        node = master.node(1)
        enable(node)
        node.sdo[0x6040].raw = 0x80  # bit 7 high before the fault
        cell.drive(1).fault(0x7305)
        master.log.wait_count(0x81, 1)
        assert master.log.of(0x81)[-1][1][:3] == bytes([0x05, 0x73, 0x01])
        assert state_from_statusword(node.sdo[0x6041].raw) == S.FAULT
        assert node.sdo[0x603F].raw == 0x7305
        assert node.sdo[0x1001].raw & 0x01
        node.sdo[0x6040].raw = 0x80  # still high: no edge
        assert cell.drive(1).state == S.FAULT
        node.sdo[0x6040].raw = 0x00
        node.sdo[0x6040].raw = 0x80  # rising edge
        assert cell.drive(1).state == S.SWITCH_ON_DISABLED
        assert node.sdo[0x603F].raw == 0
        master.log.wait_count(0x81, 2)
        assert master.log.of(0x81)[-1][1][:2] == b"\x00\x00"  # EMCY "error reset"


@pytest.mark.parametrize(("option", "final"), [(2, S.SWITCH_ON_DISABLED), (6, S.QUICK_STOP_ACTIVE)])
def test_quick_stop_decelerates_to_rest_then_follows_0x605a(bus, master, option, final) -> None:
    with SimCell(bus, [joint(1)], EDS) as cell:
        node = master.node(1)
        node.sdo[0x1006].raw = 2000  # 2 ms SYNC period
        node.sdo[0x605A].raw = option
        node.sdo[0x6085].raw = round(3.0 * 12 * 131072 / (2 * np.pi))  # 3 rad/s^2 joint side
        enable(node)
        node.nmt.state = "OPERATIONAL"
        drive = cell.drive(1)
        for k in range(1, 301):  # 0.6 s at 1 rad/s^2 up: 0.6 rad/s
            node.sdo[0x607A].raw = drive.counts_from_q(0.5 * 1.0 * (0.002 * k) ** 2)
            master.sync(1, wait_ids=(0x181,))
        v0 = cell.state.dq[0]
        assert v0 > 0.4
        node.sdo[0x6040].raw = 0x02  # quick stop
        assert drive.state == S.QUICK_STOP_ACTIVE
        n_stop = 0
        while drive.state == S.QUICK_STOP_ACTIVE and n_stop < 400:
            node.sdo[0x607A].raw = drive.counts_from_q(5.0)  # ignored in quick stop
            master.sync(1, wait_ids=(0x181,))
            n_stop += 1
            if option == 6 and drive.statusword & (1 << 10):
                break
        t_stop = n_stop * 0.002
        assert v0 / 3.0 * 0.8 < t_stop < v0 / 3.0 * 1.5 + 0.05
        master.sync(20, wait_ids=(0x181,))
        assert abs(cell.state.dq[0]) < 1e-3
        assert drive.state == final
        assert cell.state.q[0] < 1.0  # never went for the 5 rad target
