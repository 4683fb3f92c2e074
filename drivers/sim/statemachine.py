"""The CiA 402 drive state machine as pure functions (no bus, no clock).

A drive's state changes on controlword writes (:func:`on_controlword`) and, for the
two stopping states, when the motion has come to rest (:func:`on_standstill`).
:func:`statusword` encodes a state and the mode-specific bits per CiA 402.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = [
    "CSP",
    "DriveState",
    "on_controlword",
    "on_standstill",
    "state_from_statusword",
    "statusword",
]

CSP = 8  #: modes of operation value of cyclic synchronous position


class DriveState(IntEnum):
    """CiA 402 power drive system states."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


# statusword bits 0-3, 5, 6 of each state (CiA 402 table "state coding")
_STATE_BITS: dict[DriveState, int] = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x0000,
    DriveState.SWITCH_ON_DISABLED: 0x0040,
    DriveState.READY_TO_SWITCH_ON: 0x0021,
    DriveState.SWITCHED_ON: 0x0023,
    DriveState.OPERATION_ENABLED: 0x0027,
    DriveState.QUICK_STOP_ACTIVE: 0x0007,
    DriveState.FAULT_REACTION_ACTIVE: 0x000F,
    DriveState.FAULT: 0x0008,
}

SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_SETPOINT_FOLLOWED = 1 << 12  # CSP: the drive follows the target position
SW_FOLLOWING_ERROR = 1 << 13  # CSP


def statusword(
    state: DriveState,
    *,
    following: bool = False,
    following_error: bool = False,
    target_reached: bool = False,
    warning: bool = False,
) -> int:
    """The 16-bit statusword (0x6041) of ``state`` plus the given flag bits.

    Bit 4 (voltage enabled) is set in every state past NOT READY TO SWITCH ON, bit 9
    (remote) always.
    """
    word = _STATE_BITS[state] | SW_REMOTE
    if state != DriveState.NOT_READY_TO_SWITCH_ON:
        word |= SW_VOLTAGE_ENABLED
    if following:
        word |= SW_SETPOINT_FOLLOWED
    if following_error:
        word |= SW_FOLLOWING_ERROR
    if target_reached:
        word |= SW_TARGET_REACHED
    if warning:
        word |= SW_WARNING
    return word


def state_from_statusword(word: int) -> DriveState:
    """Decode the state from a statusword (inverse of :func:`statusword`'s state bits)."""
    if word & 0x4F == 0x00:
        return DriveState.NOT_READY_TO_SWITCH_ON
    if word & 0x4F == 0x40:
        return DriveState.SWITCH_ON_DISABLED
    if word & 0x4F == 0x0F:
        return DriveState.FAULT_REACTION_ACTIVE
    if word & 0x4F == 0x08:
        return DriveState.FAULT
    low = word & 0x6F
    for state in (
        DriveState.READY_TO_SWITCH_ON,
        DriveState.SWITCHED_ON,
        DriveState.OPERATION_ENABLED,
        DriveState.QUICK_STOP_ACTIVE,
    ):
        if low == _STATE_BITS[state]:
            return state
    raise ValueError(f"statusword 0x{word:04X} encodes no CiA 402 state")


def _is_shutdown(cw: int) -> bool:
    return cw & 0x87 == 0x06


def _is_switch_on(cw: int) -> bool:  # also "disable operation"
    return cw & 0x8F == 0x07


def _is_enable_operation(cw: int) -> bool:
    return cw & 0x8F == 0x0F


def _is_disable_voltage(cw: int) -> bool:
    return cw & 0x82 == 0x00


def _is_quick_stop(cw: int) -> bool:
    return cw & 0x86 == 0x02


def on_controlword(
    state: DriveState, cw: int, previous_cw: int, quick_stop_option: int = 2
) -> DriveState:
    """The state after the controlword ``cw`` is written (``previous_cw`` was the last one).

    Fault reset (transition 15) needs a RISING edge of bit 7. Commands that have no
    transition from ``state`` leave it unchanged. ``quick_stop_option`` (0x605A) decides
    whether QUICK STOP ACTIVE may go back to OPERATION ENABLED (options 5..8).
    """
    S = DriveState
    if state == S.FAULT:
        if cw & 0x80 and not previous_cw & 0x80:
            return S.SWITCH_ON_DISABLED
        return state
    if state in (S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE):
        return state
    if cw & 0x80:  # fault reset bit outside FAULT: no state command
        return state
    if state == S.SWITCH_ON_DISABLED:
        return S.READY_TO_SWITCH_ON if _is_shutdown(cw) else state
    if state == S.READY_TO_SWITCH_ON:
        if _is_disable_voltage(cw) or _is_quick_stop(cw):
            return S.SWITCH_ON_DISABLED
        if _is_switch_on(cw):
            return S.SWITCHED_ON
        if _is_enable_operation(cw):  # transitions 3 + 4 at once, accepted by most drives
            return S.OPERATION_ENABLED
        return state
    if state == S.SWITCHED_ON:
        if _is_disable_voltage(cw) or _is_quick_stop(cw):
            return S.SWITCH_ON_DISABLED
        if _is_shutdown(cw):
            return S.READY_TO_SWITCH_ON
        if _is_enable_operation(cw):
            return S.OPERATION_ENABLED
        return state
    if state == S.OPERATION_ENABLED:
        if _is_disable_voltage(cw):
            return S.SWITCH_ON_DISABLED
        if _is_quick_stop(cw):
            return S.QUICK_STOP_ACTIVE
        if _is_shutdown(cw):
            return S.READY_TO_SWITCH_ON
        if _is_switch_on(cw):
            return S.SWITCHED_ON
        return state
    # QUICK_STOP_ACTIVE
    if _is_disable_voltage(cw):
        return S.SWITCH_ON_DISABLED
    if _is_enable_operation(cw) and 5 <= quick_stop_option <= 8:
        return S.OPERATION_ENABLED
    return state


def on_standstill(state: DriveState, quick_stop_option: int = 2) -> DriveState:
    """The state once a stopping ramp has come to rest.

    FAULT REACTION ACTIVE ends in FAULT; QUICK STOP ACTIVE ends in SWITCH ON DISABLED
    unless ``quick_stop_option`` is 5..8 (stay in QUICK STOP ACTIVE).
    """
    if state == DriveState.FAULT_REACTION_ACTIVE:
        return DriveState.FAULT
    if state == DriveState.QUICK_STOP_ACTIVE and not 5 <= quick_stop_option <= 8:
        return DriveState.SWITCH_ON_DISABLED
    return state
