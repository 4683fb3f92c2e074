"""The simulated drive's state: its attributes, constants, unit conversions, dictionary reads.

:class:`DriveCore` is the bottom layer of :class:`drivers.sim.drive.SimDrive` (the
layers, each a module: this one, :mod:`drivers.sim.drive_motion` (CiA 402 state and
motion), :mod:`drivers.sim.drive_pdo` (RPDO / TPDO), :mod:`drivers.sim.drive_sdo`
(object dictionary writes and SDO answers), :mod:`drivers.sim.drive` (life cycle, NMT,
fault injection)). It declares every attribute ``SimDrive.__init__`` sets, holds the
read-only views, the count <-> radian conversions, the reads of the dictionary and the
values cached from it (:meth:`_refresh_cache`).

Units: joint side SI inside; on the bus encoder counts (position), counts/s
(velocity), thousandths of 0x6075 / 0x6076 (current / torque actual).
"""

from __future__ import annotations

import random
import threading
from collections.abc import Callable

import canopen

from drivers.sim.heartbeat import HeartbeatProducer
from drivers.sim.lss import LssSlave
from drivers.sim.od import SimNode
from drivers.sim.pdo import PdoChannel
from drivers.sim.statemachine import DriveState
from drivers.sim.supervision import ConnectionWatch
from drivers.spec import JointSpec

__all__ = [
    "DEFAULT_QUICK_STOP_DECEL",
    "FE_WINDOW_OFF",
    "NMT_OPERATIONAL",
    "NMT_PRE_OPERATIONAL",
    "NMT_STOPPED",
    "DriveCore",
]

NMT_STOPPED, NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 4, 5, 127
FE_WINDOW_OFF = 0xFFFFFFFF
DEFAULT_QUICK_STOP_DECEL = 5.0  # rad/s^2, joint side, when neither 0x6085 nor ddq_max is known


class DriveCore:
    """State, views and dictionary reads of a simulated drive (see module docstring).

    Every attribute is set by :meth:`drivers.sim.drive.SimDrive.__init__` (the
    annotations here only declare them for the layers above) or by :meth:`_refresh_cache`.
    """

    spec: JointSpec
    node_id: int
    od: canopen.ObjectDictionary
    node: SimNode
    heartbeat: HeartbeatProducer
    watch: ConnectionWatch
    lss: LssSlave | None
    has_current: bool
    has_torque: bool
    tpdo_sent: int
    latch_us: int
    connection_events: list[tuple[float, str, int, str]]
    _network: canopen.Network
    _lock: threading.RLock
    _on_sync_cobid: Callable[[], None] | None
    _rng: random.Random
    _counts_per_rad: float
    _state: DriveState
    _cw: int
    _mode: int
    _target_counts: int
    _pos_counts: int
    _vel_counts: int
    _current_pm: int
    _torque_pm: int
    _error_code: int
    _error_register: int
    _following_error: bool
    _fe_for: float
    _dt: float
    _q: float
    _dq: float
    _hold_q: float
    _ramp_v: float
    _vel_offset_counts: int
    _torque_offset_pm: int
    _frozen: bool
    _drift: float
    _drop_cycles: int
    _drop_p: float
    _corrupt: int
    _sdo_delay_s: float
    _timers: set[threading.Timer]
    _pdo_dirty: bool
    _tpdos: list[tuple[PdoChannel, list[Callable[[], int | float]]]]
    _rpdo_subs: list[tuple[int, Callable]]
    _sync_count: int
    _last_sent: dict[int, bytes]
    _dynamic: dict[tuple[int, int], Callable[[], int]]
    _closed: bool
    _serve_sdo: Callable[[int, bytearray, float], None]
    _seeds: dict[tuple[int, int], bytes]

    # ------------------------------------------------------------------ read-only views
    @property
    def state(self) -> DriveState:
        return self._state

    @property
    def nmt_state(self) -> int:
        return int(self.node.nmt._state)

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

    # ------------------------------------------------------------------ dictionary reads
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
        # CSP offsets (CiA 402): velocity offset 0x60B1 (velocity units), torque offset
        # 0x60B2 (thousandths of 0x6076); kept here, updated by every write (SDO or RPDO)
        self._vel_offset_counts = self._read(0x60B1, 0) if 0x60B1 in od else 0
        self._torque_offset_pm = self._read(0x60B2, 0) if 0x60B2 in od else 0

    def _restore(self, indices: range) -> None:
        for index in [i for i in self.node.data_store if i in indices]:
            del self.node.data_store[index]
        for (index, sub), raw in self._seeds.items():
            if index in indices:
                self.node.data_store.setdefault(index, {})[sub] = raw
        self._pdo_dirty = True
