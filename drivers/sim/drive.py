"""One simulated CiA 402 servo drive: a real CANopen peer built from ANY CiA 402 EDS.

:class:`SimDrive` wraps a :class:`canopen.LocalNode`: canopen serves SDO and NMT, this
module adds the boot-up message, the heartbeat producer (0x1017), the EMCY producer,
the CiA 402 state machine driven by controlword writes (SDO or RPDO), RPDO decoding
and TPDO packing per the mapping the master wrote. The cyclic part (latch the target,
report actual values, send TPDOs) is driven by :class:`drivers.sim.cell.SimCell` on
SYNC; every method marked "cell" expects the cell's lock to be held.

Units: joint side SI inside; on the bus encoder counts (position), counts/s
(velocity), thousandths of 0x6075 / 0x6076 (current / torque actual).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import random
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import canopen
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from drivers.sim.errors import SimError
from drivers.sim.heartbeat import HeartbeatProducer
from drivers.sim.lss import LssSlave
from drivers.sim.od import SimNode, load_od, seed_values
from drivers.sim.pdo import PdoChannel, check_mapping, read_channels
from drivers.sim.statemachine import (
    CSP,
    DriveState,
    on_controlword,
    on_standstill,
    statusword,
)
from drivers.sim.supervision import ConnectionWatch
from drivers.spec import JointSpec

__all__ = ["NMT_OPERATIONAL", "NMT_PRE_OPERATIONAL", "NMT_STOPPED", "SimDrive", "load_od"]

logger = logging.getLogger(__name__)

NMT_STOPPED, NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 4, 5, 127
ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_VALUE_RANGE = 0x06090030
ABORT_PARAMETER_INCOMPATIBLE = 0x06040043
ABORT_DEVICE_STATE = 0x08000022
EMCY_PDO_LENGTH = 0x8210  #: PDO not processed due to length error
EMCY_HEARTBEAT = 0x8130  #: life guard or heartbeat error
EMCY_RPDO_TIMEOUT = 0x8250  #: RPDO timeout
ABORT_OPTION_DEFAULT = 1  #: CiA 402 default of 0x6007 (fault) when the dictionary has none
FE_WINDOW_OFF = 0xFFFFFFFF
_POWERED = frozenset(
    (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE)
)
DEFAULT_QUICK_STOP_DECEL = 5.0  # rad/s^2, joint side, when neither 0x6085 nor ddq_max is known


class SimDrive:
    """A simulated CiA 402 drive on ``network`` (see module docstring).

    :param network: a connected :class:`canopen.Network` (the drive sends on it).
    :param node_id: CANopen node id 1..127.
    :param eds: EDS path (or an imported dictionary) of any CiA 402 drive.
    :param spec: the joint's gear, encoder and torque constants.
    :param lock: the cell's lock guarding every state change (one per cell).
    """

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        eds: Path | str | canopen.ObjectDictionary,
        spec: JointSpec,
        *,
        lock: threading.RLock | None = None,
        on_sync_cobid: Callable[[], None] | None = None,
        seed: int = 0,
        bitrate: int = 1_000_000,
    ) -> None:
        self.spec = spec
        self.node_id = node_id
        self._network = network
        self._lock = lock if lock is not None else threading.RLock()
        self._on_sync_cobid = on_sync_cobid
        self._rng = random.Random(seed * 1000 + node_id)
        od = load_od(eds, node_id)
        self.od = od
        self.has_current = 0x6078 in od
        self.has_torque = 0x6077 in od
        self._counts_per_rad = spec.gear_ratio * spec.counts_per_rev / (2.0 * math.pi)
        # cyclic state (joint side, SI)
        self._state = DriveState.NOT_READY_TO_SWITCH_ON
        self._cw = 0
        self._mode = 0
        self._target_counts = 0
        self._pos_counts = spec.offset_counts
        self._vel_counts = 0
        self._current_pm = 0
        self._torque_pm = 0
        self._error_code = 0
        self._error_register = 0
        self._following_error = False
        self._fe_for = 0.0  # s beyond the following error window so far
        self._dt = 0.0  # the last SYNC period
        self._q = 0.0
        self._dq = 0.0
        self._hold_q = 0.0
        self._ramp_v = 0.0
        # fault injection
        self._frozen = False
        self._drift = 0.0
        self._drop_cycles = 0
        self._drop_p = 0.0
        self._corrupt = 0
        self._sdo_delay_s = 0.0
        self._timers: set[threading.Timer] = set()
        # PDO configuration
        self._pdo_dirty = True
        self._tpdos: list[tuple[PdoChannel, list[Callable[[], int | float]]]] = []
        self._rpdo_subs: list[tuple[int, Callable]] = []
        self._sync_count = 0
        self._last_sent: dict[int, bytes] = {}
        self.tpdo_sent = 0  #: TPDO frames sent so far
        #: 0x1013 high resolution time stamp (µs, wraps at 2**32): the drive's own clock at
        #: the last SYNC, when it latched the actual values its TPDOs carry (set by the cell)
        self.latch_us = 0
        self._dynamic: dict[tuple[int, int], Callable[[], int]] = {
            (0x6041, 0): lambda: self.statusword,
            (0x6061, 0): lambda: self._mode,
            (0x6064, 0): lambda: self._pos_counts,
            (0x606C, 0): lambda: self._vel_counts,
            (0x6077, 0): lambda: self._torque_pm,
            (0x6078, 0): lambda: self._current_pm,
            (0x603F, 0): lambda: self._error_code,
            (0x1001, 0): lambda: self._error_register,
            (0x1013, 0): lambda: self.latch_us,
        }
        self._closed = False
        self.node = SimNode(node_id, od, self._after_write)
        self._serve_sdo = self.node.sdo.on_request
        self.node.sdo.on_request = self._sdo_gate  # type: ignore[method-assign]
        # this module produces the heartbeat itself (stoppable), not canopen's periodic task
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self._seeds = seed_values(od, spec, node_id, self._counts_per_rad)
        self._restore(range(0x0000, 0x10000))
        self.heartbeat = HeartbeatProducer(network, node_id, lambda: self.node.nmt._state)
        #: (wall time, "heartbeat" | "rpdo", producer id or COB-ID, state it was in): every
        #: lost-master event, in order
        self.connection_events: list[tuple[float, str, int, str]] = []
        self.watch = ConnectionWatch(network, str(node_id), self._on_connection_lost)
        self._refresh_consumers()
        #: CiA 305 LSS slave, where the EDS declares LSS_Supported (else None)
        self.lss = (LssSlave(network, node_id, bitrate, self._identity)
                    if od.device_information.LSS_supported else None)
        self._refresh_cache()
        self._mode = self._read(0x6060, 0) if 0x6060 in od else 0  # the EDS default
        network.add_node(self.node)
        network.subscribe(0, self._on_nmt)

    # ------------------------------------------------------------------ life cycle
    def boot(self) -> None:
        """Power-on: boot-up message, PRE-OPERATIONAL, SWITCH ON DISABLED, heartbeat per 0x1017."""
        with self._lock:
            self.node.nmt._state = 0
            self._network.send_message(0x700 + self.node_id, b"\x00")
            self.node.nmt._state = NMT_PRE_OPERATIONAL
            self._state = DriveState.SWITCH_ON_DISABLED
            self._hold_q = self._q
            self._pdo_dirty = True
            self.heartbeat.set_period(self._read(0x1017, 0) / 1000.0 if 0x1017 in self.od else 0.0)

    def __enter__(self) -> SimDrive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    def shutdown(self) -> None:
        """Stop the heartbeat, pending delayed SDO answers and every subscription; idempotent."""
        if self._closed:
            return
        self._closed = True
        self.heartbeat.close()
        self.watch.close()
        if self.lss is not None:
            self.lss.close()
        for timer in list(self._timers):
            timer.cancel()
        with self._lock:
            self._unsubscribe_rpdos()
            with contextlib.suppress(KeyError, ValueError):
                self._network.unsubscribe(0, self._on_nmt)
            if self._network.nodes.get(self.node_id) is self.node:
                del self._network[self.node_id]

    # ------------------------------------------------------------------ read-only views
    @property
    def state(self) -> DriveState:
        return self._state

    @property
    def nmt_state(self) -> int:
        return int(self.node.nmt._state)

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

    @property
    def mode(self) -> int:
        return self._mode

    @property
    def target_counts(self) -> int:
        return self._target_counts

    @property
    def position_counts(self) -> int:
        return self._pos_counts

    @property
    def error_code(self) -> int:
        return self._error_code

    def q_from_counts(self, counts: int) -> float:
        """Joint angle (rad) of an encoder count (JointSpec convention)."""
        return self.spec.direction * (counts - self.spec.offset_counts) / self._counts_per_rad

    def counts_from_q(self, q: float) -> int:
        """Encoder count of a joint angle (rad), rounded and wrapped to INTEGER32."""
        raw = round(self.spec.offset_counts + self.spec.direction * q * self._counts_per_rad)
        return (raw + 2**31) % 2**32 - 2**31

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

    def on_sync(self) -> None:
        """Cell, on SYNC before :meth:`send_tpdos`: apply a changed PDO configuration."""
        if self._pdo_dirty:
            self._rebuild_pdos()
        self._sync_count += 1

    def send_tpdos(self, wire_time: float = 0.0, frame_s: float = 0.0,
                   out: list[tuple[int, bytes]] | None = None) -> int:
        """Cell, on SYNC: send every due TPDO from the current mapping; returns frames sent.

        With ``wire_time`` (s, wall clock) the frames carry it as their time stamp, the
        i-th one ``wire_time + i * frame_s``: when a hardware drive's answer would be on
        the wire, however late this simulator's thread got to run (a bus that keeps
        sender stamps passes it on; see :mod:`drivers.interfaces.virtual`).
        """
        if self.node.nmt._state != NMT_OPERATIONAL:
            return 0
        if self._drop_cycles > 0:
            self._drop_cycles -= 1
            return 0
        if self._drop_p > 0.0 and self._rng.random() < self._drop_p:
            return 0
        sent = 0
        for channel, getters in self._tpdos:
            tt = channel.trans_type
            if tt <= 240:
                if tt > 1 and self._sync_count % tt:
                    continue
                data = channel.pack([g() for g in getters])
            else:  # event driven: on change (checked on SYNC)
                data = channel.pack([g() for g in getters])
                if self._last_sent.get(channel.number) == data:
                    continue
            self._last_sent[channel.number] = data
            if self._corrupt > 0:
                self._corrupt -= 1
                data = data[:-1] if len(data) > 1 else data + b"\xff"
            if out is not None:  # the cell puts them on the wire (in arbitration order)
                out.append((channel.cob_id, bytes(data)))
            elif wire_time:
                self._send_stamped(channel.cob_id, data, wire_time + sent * frame_s)
            else:
                self._network.send_message(channel.cob_id, data)
            sent += 1
        self.tpdo_sent += sent
        return sent

    def send_stamped(self, cob_id: int, data: bytes, stamp: float) -> None:
        """Send one frame carrying ``stamp`` (s) as its time stamp (see :meth:`send_tpdos`)."""
        self._send_stamped(cob_id, data, stamp)

    def _send_stamped(self, cob_id: int, data: bytes, stamp: float) -> None:
        bus = self._network.bus
        if bus is None:
            raise SimError(f"simulated drive {self.node_id}: its network is not connected")
        frame = can.Message(timestamp=stamp, arbitration_id=cob_id, data=data,
                            is_extended_id=False)
        with self._network.send_lock:
            bus.send(frame)

    # ------------------------------------------------------------------ fault injection
    def fault(self, code: int = 0x1000) -> None:
        """Go to FAULT REACTION ACTIVE (then FAULT) with ``code`` in 0x603F and an EMCY."""
        with self._lock:
            self._error_code = code & 0xFFFF
            self._error_register |= _register_bits(code)
            self.node.emcy.send(self._error_code, self._error_register)
            if self._state not in (DriveState.FAULT, DriveState.NOT_READY_TO_SWITCH_ON):
                self._ramp_v = self._dq
                self._hold_q = self._q
                moving = (
                    self._state
                    in (
                        DriveState.OPERATION_ENABLED,
                        DriveState.QUICK_STOP_ACTIVE,
                    )
                    and self._dq != 0.0
                )
                self._state = DriveState.FAULT_REACTION_ACTIVE if moving else DriveState.FAULT

    def send_emcy(self, code: int, register: int | None = None, data: bytes = b"") -> None:
        """Send one EMCY frame (the drive's state does not change)."""
        reg = self._error_register | _register_bits(code) if register is None else register
        self.node.emcy.send(code & 0xFFFF, reg & 0xFF, data)

    def freeze(self, drift_rad_s: float = 0.0) -> None:
        """Stop following setpoints: the joint holds (or drifts at ``drift_rad_s``)."""
        with self._lock:
            self._frozen, self._drift, self._hold_q = True, drift_rad_s, self._q

    def drop_tpdos(self, cycles: int = 0, probability: float = 0.0) -> None:
        """Skip the TPDOs of the next ``cycles`` SYNCs, and/or each SYNC with ``probability``."""
        with self._lock:
            self._drop_cycles, self._drop_p = max(0, cycles), probability

    def corrupt_tpdos(self, count: int = 1) -> None:
        """Send the next ``count`` TPDO frames one byte short (a length error)."""
        with self._lock:
            self._corrupt = max(0, count)

    def set_sdo_delay(self, seconds: float) -> None:
        """Answer every SDO request ``seconds`` late (0: at once)."""
        self._sdo_delay_s = max(0.0, seconds)

    # ------------------------------------------------------------------ bus callbacks
    def _sdo_gate(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt._state == NMT_STOPPED or self._closed:
            return
        if self._sdo_delay_s <= 0.0:
            with self._lock:
                self._serve_sdo(can_id, data, timestamp)
            return
        timer = threading.Timer(self._sdo_delay_s, self._late_sdo, (can_id, bytes(data), timestamp))
        timer.daemon = True
        self._timers.add(timer)
        timer.start()

    def _late_sdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        self._timers = {
            t for t in self._timers if t.is_alive() and t is not threading.current_thread()
        }
        if self._closed:
            return
        with self._lock:
            self._serve_sdo(can_id, bytearray(data), timestamp)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2 or data[1] not in (0, self.node_id):
            return
        cmd = data[0]
        with self._lock:
            if cmd == 129:  # reset node: application and communication parameters
                self._restore(range(0x0000, 0x10000))
                self._refresh_consumers()
                self._state = DriveState.NOT_READY_TO_SWITCH_ON
                self._error_code, self._error_register = 0, 0
                self._mode = self._read(0x6060, 0) if 0x6060 in self.od else 0
                self._refresh_cache()
                self.boot()
            elif cmd == 130:  # reset communication
                self._restore(range(0x1000, 0x2000))
                self._refresh_consumers()
                self._refresh_cache()
                self.boot()
            elif cmd == 1:
                self._rebuild_pdos()
                self._sync_count = 0
            if cmd != 1:
                self.watch.stop_rpdo_monitoring()

    def _on_rpdo(self, channel: PdoChannel, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt._state != NMT_OPERATIONAL:
            return
        self.watch.rpdo_received(channel.cob_id)
        if len(data) < channel.size:
            self.node.emcy.send(EMCY_PDO_LENGTH, self._error_register | 0x10)
            return
        with self._lock:
            for obj, a, b in channel.slices():
                try:
                    self.node.set_data(obj.index, obj.subindex, bytes(data[a:b]))
                except SdoAbortedError as exc:
                    logger.debug(
                        "node %d: RPDO value for 0x%04X refused: %s", self.node_id, obj.index, exc
                    )

    def _on_read(self, index: int, subindex: int, od: ODVariable) -> int | None:
        getter = self._dynamic.get((index, subindex))
        return getter() if getter is not None else None

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        """Before a write is stored: validate it and react (state machine, mode, target)."""
        if index == 0x6040:
            cw = int(od.decode_raw(data))
            self._enter(on_controlword(self._state, cw, self._cw, self._qs_option))
            self._cw = cw
        elif index == 0x607A:
            self._target_counts = int(od.decode_raw(data))
        elif index == 0x6060:
            mode = int(od.decode_raw(data))
            supported = self._read(0x6502, 0) if 0x6502 in self.od else 1 << (CSP - 1)
            if mode != 0 and not (1 <= mode <= 32 and supported >> (mode - 1) & 1):
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            self._mode = mode
        elif index == 0x1017:
            self.heartbeat.set_period(int(od.decode_raw(data)) / 1000.0)
        elif index == 0x1016 and subindex > 0:
            self._check_consumer_write(subindex, int(od.decode_raw(data)))
        elif index == 0x1019 and 0x1006 in self.od and self._read(0x1006, 0) != 0:
            raise SdoAbortedError(ABORT_DEVICE_STATE)  # CiA 301: only while 0x1006 is 0
        elif 0x1600 <= index < 0x1800 or 0x1A00 <= index < 0x1C00:
            self._check_mapping_write(index, subindex, int(od.decode_raw(data)))
        elif (0x1400 <= index < 0x1600 or 0x1800 <= index < 0x1A00) and subindex == 1:
            old = self._read(index, 1)
            new = int(od.decode_raw(data))
            if not old & 1 << 31 and (old ^ new) & 0x1FFFFFFF:
                # CiA 301: the COB-ID of a valid PDO cannot change, not even in the write
                # that sets bit 31: first make it invalid, then change it
                raise SdoAbortedError(ABORT_VALUE_RANGE)

    def _check_mapping_write(self, index: int, subindex: int, value: int) -> None:
        comm = index - 0x200
        if comm in self.od and not self._read(comm, 1) & 1 << 31:
            raise SdoAbortedError(ABORT_UNSUPPORTED_ACCESS)  # PDO valid: mapping frozen
        if subindex == 0:
            if value:
                check_mapping(self.od, [self._read(index, s) for s in range(1, value + 1)])
        elif self._read(index, 0) != 0:
            raise SdoAbortedError(ABORT_UNSUPPORTED_ACCESS)  # entries only while sub 0 == 0
        else:
            check_mapping(self.od, [value] if value else [])

    def _identity(self) -> tuple[int, int, int, int]:
        get = [self._read(0x1018, s) if self.od.get_variable(0x1018, s) is not None else 0
               for s in (1, 2, 3, 4)]
        return get[0], get[1], get[2], get[3]

    def _check_consumer_write(self, subindex: int, value: int) -> None:
        """CiA 301: two 0x1016 entries may not watch the same producer (time > 0 both)."""
        producer, ms = (value >> 16) & 0xFF, value & 0xFFFF
        if not producer or not ms:
            return
        for s in getattr(self.od[0x1016], "subindices", {}):
            if s and s != subindex:
                other = self._read(0x1016, s)
                if (other >> 16) & 0xFF == producer and other & 0xFFFF:
                    raise SdoAbortedError(ABORT_PARAMETER_INCOMPATIBLE)

    def _refresh_consumers(self) -> None:
        entries: dict[int, float] = {}
        if 0x1016 in self.od:
            for s in getattr(self.od[0x1016], "subindices", {}):
                if s:
                    value = self._read(0x1016, s)
                    if (value >> 16) & 0xFF and value & 0xFFFF:
                        entries[(value >> 16) & 0xFF] = (value & 0xFFFF) / 1000.0
        self.watch.set_consumers(entries)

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

    def _after_write(self, index: int, subindex: int) -> None:
        if index == 0x1016:
            self._refresh_consumers()
        if 0x1400 <= index < 0x1C00:
            self._pdo_dirty = True
        elif index == 0x1005 and self._on_sync_cobid is not None:
            self._on_sync_cobid()
        if index in (0x6065, 0x6066, 0x6072, 0x6075, 0x6076, 0x605A, 0x6084, 0x6085):
            self._refresh_cache()

    # ------------------------------------------------------------------ helpers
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

    def _read(self, index: int, subindex: int) -> int:
        """Current value of an object (decoded), via the node (stored, callback or default)."""
        obj = self.node._find_object(index, subindex)
        return int(obj.decode_raw(self.node.get_data(index, subindex)))

    def _refresh_cache(self) -> None:
        spec, od = self.spec, self.od
        self._fe_window = self._read(0x6065, 0) if 0x6065 in od else FE_WINDOW_OFF
        self._fe_timeout_ms = self._read(0x6066, 0) if 0x6066 in od else 0
        self._qs_option = self._read(0x605A, 0) if 0x605A in od else 2
        self._rated_current_a = self._read(0x6075, 0) / 1000.0 if 0x6075 in od else 0.0
        self._rated_torque_nm = self._read(0x6076, 0) / 1000.0 if 0x6076 in od else 0.0
        max_pm = self._read(0x6072, 0) if 0x6072 in od else 0
        self._max_torque_nm = max_pm / 1000.0 * self._rated_torque_nm
        decel = self._read(0x6085, 0) / self._counts_per_rad if 0x6085 in od else 0.0
        if decel <= 0.0:
            decel = spec.ddq_max or DEFAULT_QUICK_STOP_DECEL
        self._decel = decel  # quick-stop ramp 0x6085 (also the fault reaction's)
        # CiA 402 0x605A: options 1 and 5 stop on the slow-down ramp (profile deceleration
        # 0x6084), 2 and 6 on the quick-stop ramp; 3/4/7/8 (current / voltage limit) are
        # simulated with the quick-stop ramp too, having no torque limit to brake at
        slow = self._read(0x6084, 0) / self._counts_per_rad if 0x6084 in od else 0.0
        self._qs_decel = slow if self._qs_option in (1, 5) and slow > 0.0 else decel

    def _restore(self, indices: range) -> None:
        for index in [i for i in self.node.data_store if i in indices]:
            del self.node.data_store[index]
        for (index, sub), raw in self._seeds.items():
            if index in indices:
                self.node.data_store.setdefault(index, {})[sub] = raw
        self._pdo_dirty = True

    def _rebuild_pdos(self) -> None:
        self._pdo_dirty = False
        self._unsubscribe_rpdos()
        tpdos = read_channels(self.od, self._read, 0x1800, 0x1A00)
        self._tpdos = [
            (ch, [self._getter(o.index, o.subindex) for o in ch.objects if o.od])
            for ch in tpdos
            if ch.valid
        ]
        self._last_sent.clear()
        deadlines: dict[int, float] = {}
        for ch in read_channels(self.od, self._read, 0x1400, 0x1600):
            if ch.valid:
                cb = functools.partial(self._on_rpdo, ch)
                self._network.subscribe(ch.cob_id, cb)
                self._rpdo_subs.append((ch.cob_id, cb))
                if ch.event_timer_ms > 0:
                    deadlines[ch.cob_id] = ch.event_timer_ms / 1000.0
        self.watch.set_rpdo_deadlines(deadlines)

    def _unsubscribe_rpdos(self) -> None:
        for cob, cb in self._rpdo_subs:
            with contextlib.suppress(KeyError, ValueError):
                self._network.unsubscribe(cob, cb)
        self._rpdo_subs.clear()

    def _getter(self, index: int, subindex: int) -> Callable[[], int | float]:
        dyn = self._dynamic.get((index, subindex))
        if dyn is not None:
            return dyn
        return lambda: self._read(index, subindex)


def _int16(x: float) -> int:
    return max(-32768, min(32767, round(x)))


def _register_bits(code: int) -> int:
    """CiA 301 error register (0x1001) bits for an EMCY code: generic + the code's class."""
    bits = 0x01 if code else 0x00
    cls = code >> 12
    bits |= {2: 0x02, 3: 0x04, 4: 0x08, 8: 0x10}.get(cls, 0)
    return bits
