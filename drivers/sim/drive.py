"""One simulated CiA 402 servo drive: a real CANopen peer built from ANY CiA 402 EDS.

:class:`SimDrive` wraps a :class:`canopen.LocalNode`: canopen serves SDO and NMT, this
module adds the boot-up message, the heartbeat producer (0x1017), the EMCY producer,
the CiA 402 state machine driven by controlword writes (SDO or RPDO), RPDO decoding
and TPDO packing per the mapping the master wrote. The cyclic part (latch the target,
report actual values, send TPDOs) is driven by :class:`drivers.sim.cell.SimCell` on
SYNC; every method marked "cell" expects the cell's lock to be held.

The class is built in layers, one module each, a newcomer finds by name:
:mod:`drivers.sim.drive_core` (attributes, constants, unit conversions, dictionary
reads), :mod:`drivers.sim.drive_motion` (CiA 402 state and motion, fault reactions),
:mod:`drivers.sim.drive_pdo` (RPDO / TPDO), :mod:`drivers.sim.drive_sdo` (SDO answers,
what a write does); this module holds construction, life cycle, NMT commands and fault
injection, and re-exports the NMT states and :func:`load_od`.

Units: joint side SI inside; on the bus encoder counts (position), counts/s
(velocity), thousandths of 0x6075 / 0x6076 (current / torque actual).
"""

from __future__ import annotations

import contextlib
import math
import random
import threading
from collections.abc import Callable
from pathlib import Path

import canopen

from drivers.sim.drive_core import NMT_OPERATIONAL, NMT_PRE_OPERATIONAL, NMT_STOPPED
from drivers.sim.drive_sdo import SdoSide
from drivers.sim.heartbeat import HeartbeatProducer
from drivers.sim.lss import LssSlave
from drivers.sim.od import SimNode, load_od, seed_values
from drivers.sim.pdo import PdoChannel
from drivers.sim.statemachine import DriveState
from drivers.sim.supervision import ConnectionWatch
from drivers.spec import JointSpec

__all__ = ["NMT_OPERATIONAL", "NMT_PRE_OPERATIONAL", "NMT_STOPPED", "SimDrive", "load_od"]


class SimDrive(SdoSide):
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
        self._vel_offset_counts = 0  # 0x60B1, velocity units (counts/s)
        self._torque_offset_pm = 0  # 0x60B2, thousandths of the rated torque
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

    # ------------------------------------------------------------------ NMT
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


def _register_bits(code: int) -> int:
    """CiA 301 error register (0x1001) bits for an EMCY code: generic + the code's class."""
    bits = 0x01 if code else 0x00
    cls = code >> 12
    bits |= {2: 0x02, 3: 0x04, 4: 0x08, 8: 0x10}.get(cls, 0)
    return bits
