"""The simulated drive's dictionary side: SDO answers and what a write to an object does.

:class:`SdoSide` (a layer of :class:`drivers.sim.drive.SimDrive`, see
:mod:`drivers.sim.drive_core`) gates canopen's SDO server (no answer while STOPPED,
answers delayed on request), serves the live objects (statusword, actual values, error
code, 0x1013) on read, and checks and reacts to every write before it is stored:
controlword (state machine), modes of operation, target, heartbeat and consumer
heartbeat times, PDO communication and mapping parameters (CiA 301 rules, SDO aborts).
"""

from __future__ import annotations

import threading

from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from drivers.sim.drive_core import NMT_STOPPED
from drivers.sim.drive_pdo import PdoSide
from drivers.sim.pdo import check_mapping
from drivers.sim.statemachine import CSP, on_controlword

__all__ = ["SdoSide"]

ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_VALUE_RANGE = 0x06090030
ABORT_PARAMETER_INCOMPATIBLE = 0x06040043
ABORT_DEVICE_STATE = 0x08000022


class SdoSide(PdoSide):
    """Object dictionary access of a simulated drive (see module docstring)."""

    # ------------------------------------------------------------------ SDO
    def set_sdo_delay(self, seconds: float) -> None:
        """Answer every SDO request ``seconds`` late (0: at once)."""
        self._sdo_delay_s = max(0.0, seconds)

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

    def _on_read(self, index: int, subindex: int, od: ODVariable) -> int | None:
        getter = self._dynamic.get((index, subindex))
        return getter() if getter is not None else None

    # ------------------------------------------------------------------ writes
    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        """Before a write is stored: validate it and react (state machine, mode, target)."""
        if index == 0x6040:
            cw = int(od.decode_raw(data))
            self._enter(on_controlword(self._state, cw, self._cw, self._qs_option))
            self._cw = cw
        elif index == 0x607A:
            self._target_counts = int(od.decode_raw(data))
        elif index == 0x60B1:
            self._vel_offset_counts = int(od.decode_raw(data))
        elif index == 0x60B2:
            self._torque_offset_pm = int(od.decode_raw(data))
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

    def _after_write(self, index: int, subindex: int) -> None:
        if index == 0x1016:
            self._refresh_consumers()
        if 0x1400 <= index < 0x1C00:
            self._pdo_dirty = True
        elif index == 0x1005 and self._on_sync_cobid is not None:
            self._on_sync_cobid()
        if index in (0x6065, 0x6066, 0x6072, 0x6075, 0x6076, 0x605A, 0x6084, 0x6085):
            self._refresh_cache()

    def _identity(self) -> tuple[int, int, int, int]:
        get = [self._read(0x1018, s) if self.od.get_variable(0x1018, s) is not None else 0
               for s in (1, 2, 3, 4)]
        return get[0], get[1], get[2], get[3]
