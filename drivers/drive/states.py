"""The CiA 402 power state machine's vocabulary: states, modes of operation,
controlwords, and the state a statusword shows (:func:`state_from_statusword`).

Shared by the master's drive (:mod:`drivers.drive.cia402`, which re-exports these names) and
what checks its samples (:mod:`drivers.cycle.checks`).
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["SW_FOLLOWING_ERROR", "Controlword", "OpMode", "State", "state_from_statusword"]


class State(IntEnum):
    """CiA 402 power drive system states."""

    NOT_READY = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


class OpMode(IntEnum):
    """Modes of operation (0x6060 / 0x6061)."""

    PROFILE_POSITION = 1
    VELOCITY = 2
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    HOMING = 6
    INTERPOLATED_POSITION = 7
    CSP = 8
    CSV = 9
    CST = 10


class Controlword(IntEnum):
    """Device control commands (0x6040)."""

    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    SHUTDOWN = 0x06
    SWITCH_ON = 0x07  # also "disable operation"
    ENABLE_OPERATION = 0x0F
    FAULT_RESET = 0x80


SW_FOLLOWING_ERROR = 1 << 13  #: statusword bit 13 in CSP: following error


def state_from_statusword(sw: int) -> State:
    """Decode the CiA 402 state from statusword bits 0-3, 5, 6."""
    if sw & 0x4F == 0x00:
        return State.NOT_READY
    if sw & 0x4F == 0x40:
        return State.SWITCH_ON_DISABLED
    if sw & 0x4F == 0x0F:
        return State.FAULT_REACTION_ACTIVE
    if sw & 0x4F == 0x08:
        return State.FAULT
    low = sw & 0x6F
    return {
        0x21: State.READY_TO_SWITCH_ON,
        0x23: State.SWITCHED_ON,
        0x27: State.OPERATION_ENABLED,
        0x07: State.QUICK_STOP_ACTIVE,
    }.get(low, State.NOT_READY)
