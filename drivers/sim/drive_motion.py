"""The simulated drive's CiA 402 side: state changes, motion on SYNC, fault reactions.

:class:`MotionSide` (a layer of :class:`drivers.sim.drive.SimDrive`, see
:mod:`drivers.sim.drive_core`) holds the statusword, the cyclic part the cell drives on
SYNC (:meth:`setpoint` before the physics step, :meth:`update` after it: following
error, current and torque actual, quick-stop and fault-reaction ramps), the state
entry :meth:`_enter` and the reaction to a lost master (EMCY, then 0x6007). The pure
state machine is :mod:`drivers.sim.statemachine`. Every method marked "cell" expects
the cell's lock to be held.
"""

from __future__ import annotations

import logging
import time

from drivers.sim.drive_core import (
    FE_WINDOW_OFF,
    NMT_OPERATIONAL,
    NMT_PRE_OPERATIONAL,
    NMT_STOPPED,
    DriveCore,
)
from drivers.sim.statemachine import CSP, DriveState, on_standstill, statusword

__all__ = ["MotionSide"]

#: one log name for the whole drive, as before its layers had modules of their own
logger = logging.getLogger("drivers.sim.drive")

EMCY_HEARTBEAT = 0x8130  #: life guard or heartbeat error
EMCY_RPDO_TIMEOUT = 0x8250  #: RPDO timeout
ABORT_OPTION_DEFAULT = 1  #: CiA 402 default of 0x6007 (fault) when the dictionary has none
_POWERED = frozenset(
    (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE)
)


class MotionSide(DriveCore):
    """CiA 402 state and motion of a simulated drive (see module docstring)."""

    # ------------------------------------------------------------------ state
    @property
    def statusword(self) -> int:
        st = self._state
        following = st == DriveState.OPERATION_ENABLED and self._mode == CSP and not self._frozen
        at_rest = st == DriveState.QUICK_STOP_ACTIVE and self._ramp_v == 0.0
        return statusword(
            st,
            following=following,
            following_error=self._following_error,
            target_reached=at_rest,
            warning=bool(self._error_register) and st != DriveState.FAULT,
        )

    # ------------------------------------------------------------------ cyclic part (cell)
    def set_initial(self, q: float) -> None:
        """Cell: the joint starts at ``q`` (rad) at rest."""
        self._q, self._dq, self._hold_q, self._ramp_v = q, 0.0, q, 0.0
        self._pos_counts = self.counts_from_q(q)
        self._target_counts = self._pos_counts

    def setpoint(self, dt: float) -> float:
        """Cell, on SYNC: the joint position (rad) the servo tracks during the next ``dt`` s."""
        self._dt = dt
        st = self._state
        if st == DriveState.OPERATION_ENABLED:
            if self._frozen:
                self._hold_q += self._drift * dt
            elif self._mode == CSP:
                self._hold_q = self.q_from_counts(self._target_counts)
        elif st in (DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE):
            decel = self._qs_decel if st == DriveState.QUICK_STOP_ACTIVE else self._decel
            v, dv = self._ramp_v, decel * dt
            nv = v - dv if v > dv else (v + dv if v < -dv else 0.0)
            self._hold_q += 0.5 * (v + nv) * dt
            self._ramp_v = nv
        return self._hold_q

    def drive_inputs(self) -> tuple[float, float, bool, float]:
        """Cell, on SYNC after :meth:`setpoint`: what the drive's cascade adds and may do.

        Returns the velocity offset (rad/s) and torque offset (N·m), both joint side and
        only while OPERATION ENABLED in CSP (0x60B1 in velocity units, 0x60B2 in
        thousandths of the rated torque 0x6076, CiA 402); whether the power stage is on
        (else the brake holds the joint); the joint torque limit from 0x6072 (N·m,
        ``inf`` without one).
        """
        spec = self.spec
        st = self._state
        powered = st in _POWERED
        v_off = tau_off = 0.0
        if st == DriveState.OPERATION_ENABLED and self._mode == CSP and not self._frozen:
            if self._vel_offset_counts:
                v_off = spec.direction * self._vel_offset_counts / self._counts_per_rad
            if self._torque_offset_pm:
                tau_off = (spec.direction * spec.gear_ratio * spec.efficiency
                           * self._torque_offset_pm / 1000.0 * self._rated_torque_nm)
        limit = (self._max_torque_nm * spec.gear_ratio * spec.efficiency
                 if self._max_torque_nm > 0.0 else float("inf"))
        return v_off, tau_off, powered, limit

    def update(self, q: float, dq: float, tau: float) -> None:
        """Cell, after the physics step: actual ``q`` (rad), ``dq`` (rad/s), joint torque (N·m).

        Without power (any state but OPERATION ENABLED, QUICK STOP ACTIVE and FAULT
        REACTION ACTIVE) the brake holds the joint: current and torque actual read 0.
        """
        spec = self.spec
        self._q, self._dq = q, dq
        self._pos_counts = self.counts_from_q(q)
        self._vel_counts = round(spec.direction * dq * self._counts_per_rad)
        st = self._state
        powered = st in _POWERED
        tau_motor = tau / (spec.direction * spec.gear_ratio * spec.efficiency) if powered else 0.0
        if self._max_torque_nm > 0.0:  # the drive limits its torque (0x6072): readings clip
            tau_motor = max(-self._max_torque_nm, min(self._max_torque_nm, tau_motor))
        if self._rated_current_a > 0.0:
            amps = tau_motor / spec.kt_nm_per_a
            self._current_pm = _int16(1000.0 * amps / self._rated_current_a)
        if self._rated_torque_nm > 0.0:
            self._torque_pm = _int16(1000.0 * tau_motor / self._rated_torque_nm)
        if st == DriveState.OPERATION_ENABLED and self._mode == CSP:
            err = abs(self._target_counts - self._pos_counts)
            beyond = self._fe_window != FE_WINDOW_OFF and err > self._fe_window
            # CiA 402: reported once beyond the window for longer than 0x6066 (ms)
            self._fe_for = self._fe_for + self._dt if beyond else 0.0
            self._following_error = beyond and self._fe_for * 1000.0 > self._fe_timeout_ms
        else:
            self._following_error = False
            self._fe_for = 0.0
        stopping = (DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE)
        if st in stopping and self._ramp_v == 0.0:
            self._state = on_standstill(st, self._qs_option)

    # ------------------------------------------------------------------ state changes
    def _enter(self, new: DriveState) -> None:
        old = self._state
        if new == old:
            return
        if new == DriveState.OPERATION_ENABLED:
            # take the actual position as the target: enabling never makes the joint jump
            self._target_counts = self._pos_counts
            target = self.od.get_variable(0x607A, 0)
            if target is not None:
                self.node.data_store.setdefault(0x607A, {})[0] = target.encode_raw(self._pos_counts)
            self._hold_q = self._q
        elif new == DriveState.QUICK_STOP_ACTIVE:
            self._ramp_v = self._dq if old == DriveState.OPERATION_ENABLED else 0.0
            self._hold_q = self._q
            if self._qs_option == 0:
                new = DriveState.SWITCH_ON_DISABLED
        elif old == DriveState.OPERATION_ENABLED:
            self._hold_q = self._q
        if old == DriveState.FAULT and new == DriveState.SWITCH_ON_DISABLED:
            self._error_code, self._error_register = 0, 0
            self.node.emcy.reset()
        logger.debug("node %d: %s -> %s", self.node_id, old.name, new.name)
        self._state = new

    def _on_connection_lost(self, kind: str, ident: int) -> None:
        """The master went silent (heartbeat) or its setpoints stopped (RPDO deadline):
        EMCY 0x8130 / 0x8250, then the 0x6007 reaction if OPERATION ENABLED (CiA 402)."""
        with self._lock:
            if self._closed:
                return
            if kind == "rpdo" and self.node.nmt._state != NMT_OPERATIONAL:
                return
            state = self._state
            self.connection_events.append((time.time(), kind, ident, state.name))
            code = EMCY_HEARTBEAT if kind == "heartbeat" else EMCY_RPDO_TIMEOUT
            self._error_register |= 0x11  # generic + communication
            self.node.emcy.send(code, self._error_register)
            if kind == "heartbeat" and self.od.get_variable(0x1029, 1) is not None:
                # CiA 301 0x1029:1, communication error: 0 to PRE-OPERATIONAL (from
                # OPERATIONAL), 1 no change, 2 STOPPED
                behaviour = self._read(0x1029, 1)
                if behaviour == 0 and self.node.nmt._state == NMT_OPERATIONAL:
                    self.node.nmt._state = NMT_PRE_OPERATIONAL
                elif behaviour == 2:
                    self.node.nmt._state = NMT_STOPPED
            if state != DriveState.OPERATION_ENABLED:
                return
            option = self._read(0x6007, 0) if 0x6007 in self.od else ABORT_OPTION_DEFAULT
            logger.info("node %d: lost the master (%s %d), abort option %d", self.node_id, kind,
                        ident, option)
            if option == 1:
                self._error_code = code
                self._ramp_v, self._hold_q = self._dq, self._q
                self._state = (DriveState.FAULT_REACTION_ACTIVE if self._dq != 0.0
                               else DriveState.FAULT)
            elif option == 2:
                self._enter(DriveState.SWITCH_ON_DISABLED)
            elif option == 3 or option < 0:  # vendor specific: this simulation quick-stops
                self._enter(DriveState.QUICK_STOP_ACTIVE)


def _int16(x: float) -> int:
    return max(-32768, min(32767, round(x)))
