"""One CiA 402 servo drive over canopen: configuration and the power state machine.

:class:`Cia402Drive` wraps a plain :class:`canopen.RemoteNode` (not canopen's
``BaseNode402``, which swallows mode timeouts and sends the controlword only for
non-periodic RPDOs). Every state transition writes a real controlword and waits for the
statusword to show the wanted state, woken by the TPDO callback (or re-read by SDO),
and raises :class:`StateTransitionTimeout` when the state does not come in
:attr:`Cia402Drive.STATE_TIMEOUT_S`.
"""

from __future__ import annotations

import configparser
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import can
import canopen
from canopen.objectdictionary import ODArray, ODRecord
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.drive.encoder import EncoderUnwrapper
from drivers.drive.pdo import PdoLayout, TpdoValues, apply_layout, choose_layout
from drivers.drive.states import (
    Controlword,
    OpMode,
    State,
    state_from_statusword,
)
from drivers.drive.torque import (
    clip_limit,
    current_raw_to_amps,
    current_to_torque,
    reconcile_rated,
    torque_chain,
    torque_raw_to_torque,
)
from drivers.drive.units import DriveUnits, read_units
from drivers.errors import (
    BusError,
    ConfigurationError,
    SdoError,
    StateTransitionTimeout,
)
from drivers.spec import JointSpec

__all__ = [
    "Cia402Drive",
    "Controlword",
    "OpMode",
    "State",
    "interpolation_period",
    "state_from_statusword",
]

log = logging.getLogger(__name__)


def interpolation_period(period_s: float) -> tuple[int, int]:
    """0x60C2 (value UNSIGNED8, index INTEGER8): value * 10**index closest to period_s."""
    best: tuple[float, int, int] | None = None
    for index in (-3, -4, -5, -6, -2, -1, 0):
        value = round(period_s / 10.0**index)
        if 1 <= value <= 255:
            err = abs(value * 10.0**index - period_s)
            if best is None or err < best[0] - 1e-15:
                best = (err, value, index)
            if err <= 1e-12 * max(period_s, 1e-9):
                return value, index
    if best is None:
        raise ConfigurationError(f"cycle period {period_s} s cannot be written to 0x60C2")
    return best[1], best[2]


class Cia402Drive:
    """One drive: SDO configuration, PDO layout, CiA 402 state machine.

    :param network: the connected :class:`canopen.Network`.
    :param joint: the joint's :class:`JointSpec` (node id, encoder, torque model).
    :param eds: the drive's EDS file (or a prepared :class:`canopen.ObjectDictionary`).
    :param state_timeout_s, sdo_timeout_s: override :attr:`STATE_TIMEOUT_S` / :attr:`SDO_TIMEOUT_S`.
    """

    STATE_TIMEOUT_S: float = 1.0  #: each CiA 402 transition must complete within this
    STATUS_WAIT_S: float = 0.02  #: wait for a TPDO statusword before asking by SDO again
    SDO_TIMEOUT_S: float = 0.3  #: SDO response timeout (canopen's default)
    #: following error time out (0x6066) in cycles: beyond the window this long = an error
    FOLLOWING_ERROR_TIME_CYCLES: int = 2

    def __init__(
        self,
        network: canopen.Network,
        joint: JointSpec,
        eds: Path | str | canopen.ObjectDictionary,
        *,
        state_timeout_s: float | None = None,
        sdo_timeout_s: float | None = None,
    ) -> None:
        if state_timeout_s is not None:
            self.STATE_TIMEOUT_S = state_timeout_s
        if sdo_timeout_s is not None:
            self.SDO_TIMEOUT_S = sdo_timeout_s
        self.joint = joint
        self.node_id = joint.node_id
        self.eds_name = str(eds) if not isinstance(eds, canopen.ObjectDictionary) else "EDS"
        od = eds if isinstance(eds, canopen.ObjectDictionary) else str(eds)
        try:
            self.node = canopen.RemoteNode(joint.node_id, od)
        except (OSError, ValueError, KeyError, configparser.Error) as exc:
            raise ConfigurationError(
                f"{self.eds_name}: cannot read the EDS of drive {joint.node_id} ({exc})",
                node_id=joint.node_id,
            ) from exc
        self.node.sdo.RESPONSE_TIMEOUT = self.SDO_TIMEOUT_S
        network.add_node(self.node)
        self.encoder = EncoderUnwrapper(
            joint.counts_per_rev, joint.gear_ratio, joint.direction, joint.offset_counts
        )
        self.layout: PdoLayout | None = None
        self.units = DriveUnits(None, None, None)  #: factor group, read by configure()
        self.notes: list[str] = []  #: what configure() changed beyond the usual
        #: where configure() found the rated values: "config", "drive:0x6075" / "drive:0x6076"
        self.rated_from: dict[str, str | None] = {}
        #: |0x6078 / 0x6077 reading| (thousandths) at which the drive clips it (configure())
        self.clip_raw = 32767
        self._cond = threading.Condition()
        self._statusword: int | None = None
        self._status_seq = 0
        self._last_tpdo: TpdoValues | None = None
        #: called from canopen's notifier thread with (values, frame timestamp): the bus's own
        #: time stamp of the frame (wall-clock seconds, as python-can gives it); must not block
        self.tpdo_listener: Callable[[TpdoValues, float], None] | None = None
        #: like :attr:`tpdo_listener`, with the drive's 0x1013 latch time (µs) from TPDO2
        self.latch_listener: Callable[[int, float], None] | None = None

    # ----------------------------------------------------------------- SDO access
    @property
    def od(self) -> canopen.ObjectDictionary:
        return self.node.object_dictionary

    def has(self, index: int, subindex: int | None = None) -> bool:
        """Whether the EDS lists the object (and sub-index)."""
        if index not in self.od:
            return False
        if subindex is None:
            return True
        obj = self.od[index]
        return isinstance(obj, (ODRecord, ODArray)) and subindex in obj

    def writable(self, index: int, subindex: int | None = None) -> bool:
        """Whether the EDS lists the object (optional ones are skipped when absent or ro)."""
        if not self.has(index, subindex):
            return False
        obj = self.od[index]
        var = obj if subindex is None else obj[subindex]  # type: ignore[index]
        return bool(getattr(var, "writable", False))

    def _var(self, index: int, subindex: int | None) -> canopen.sdo.base.Variable:
        obj = self.node.sdo[index]
        return obj if subindex is None else obj[subindex]

    @contextlib.contextmanager
    def _sdo_errors(self, action: str, index: int, subindex: int | None) -> Iterator[None]:
        """Map canopen's and python-can's failures of one SDO transfer onto our tree,
        keeping the drive's abort code and its explanation."""
        where = f"0x{index:04X}" + ("" if subindex is None else f":{subindex}")
        try:
            yield
        except SdoAbortedError as exc:
            raise SdoError(
                f"drive {self.node_id} aborted {action} {where}: {exc}",
                node_id=self.node_id, abort_code=exc.code,
                explanation=SdoAbortedError.CODES.get(exc.code, ""),
                index=index, subindex=subindex,
            ) from exc
        except SdoCommunicationError as exc:
            raise SdoError(
                f"drive {self.node_id} did not answer {action} {where}: {exc}",
                node_id=self.node_id, explanation=str(exc), index=index, subindex=subindex,
            ) from exc
        except KeyError as exc:
            raise ConfigurationError(
                f"{self.eds_name}: drive {self.node_id} has no object {where}",
                node_id=self.node_id,
            ) from exc
        except can.CanError as exc:
            raise BusError(f"CAN bus error during an SDO transfer with drive {self.node_id} "
                           f"({where}): {exc}", node_id=self.node_id) from exc

    def sdo_read(self, index: int, subindex: int | None = None) -> int:
        """Upload one object's raw value."""
        with self._sdo_errors("reading", index, subindex):
            return int(self._var(index, subindex).raw)

    def sdo_write(self, index: int, subindex: int | None, value: int | str) -> None:
        """Download one object's raw value (a string for the string types)."""
        with self._sdo_errors(f"writing {value} to", index, subindex):
            self._var(index, subindex).raw = value

    # ------------------------------------------------------------ configuration
    def configure(
        self, period_s: float, heartbeat_period_ms: int, *, sync_counter: int = 0,
        latch_time: bool = False,
    ) -> PdoLayout:
        """PRE-OPERATIONAL, then CSP mode, heartbeat, cycle period, rated values, PDO mapping.

        ``sync_counter`` > 0 is written to 0x1019 (SYNC counter overflow; the drive must have it).
        ``latch_time``: the drive also sends its 0x1013 latch time in TPDO2 (where it can).

        :raises ConfigurationError: not a CiA 402 drive, no CSP, a needed object missing,
            rated values disagree with the configuration by more than 5 %.
        :raises SdoError: the drive refused or did not answer a write.
        :raises StateTransitionTimeout: 0x6061 did not show CSP in time.
        """
        nid = self.node_id
        self.node.nmt.state = "PRE-OPERATIONAL"
        device_type = self.sdo_read(0x1000)
        if device_type & 0xFFFF != 402:
            raise ConfigurationError(
                f"drive {nid} reports device type 0x{device_type:08X}, not a CiA 402 drive",
                node_id=nid,
            )
        if self.has(0x6502):
            modes = self.sdo_read(0x6502)
            if not modes & (1 << (OpMode.CSP - 1)):
                raise ConfigurationError(
                    f"drive {nid} does not support cyclic synchronous position mode "
                    f"(0x6502 = 0x{modes:08X})",
                    node_id=nid,
                )
        self.set_mode(OpMode.CSP)
        self.sdo_write(0x1017, None, int(heartbeat_period_ms))
        if self.writable(0x1005):  # the master produces SYNC on 0x80; the drive must not
            cob = self.sdo_read(0x1005)
            if cob != 0x80:
                self.sdo_write(0x1005, None, 0x80)
        if sync_counter:  # CiA 301: 0x1019 only while 0x1006 is 0, so before the period
            if not self.has(0x1019):
                raise ConfigurationError(
                    f"{self.eds_name}: drive {nid} has no 0x1019 synchronous counter overflow",
                    node_id=nid,
                )
            if self.writable(0x1006) and self.sdo_read(0x1006) != 0:
                self.sdo_write(0x1006, None, 0)
            self.sdo_write(0x1019, None, sync_counter)
        if self.writable(0x1006):
            self.sdo_write(0x1006, None, round(period_s * 1e6))
        if self.writable(0x60C2, 1) and self.writable(0x60C2, 2):
            value, index = interpolation_period(period_s)
            self.sdo_write(0x60C2, 1, value)
            self.sdo_write(0x60C2, 2, index)
        self.units = read_units(self, self.notes)
        if self.writable(0x6065):  # in position units (drivers.drive.units)
            window = math.ceil(self.joint.following_error_rad * self.encoder.counts_per_rad
                               / self.units.counts_per_unit)
            self.sdo_write(0x6065, None, min(window, 0xFFFFFFFE))
        if self.writable(0x6066):  # ms the error may last before the drive reports it
            self.sdo_write(0x6066, None, max(1, math.ceil(
                self.FOLLOWING_ERROR_TIME_CYCLES * period_s * 1e3)))
        rated_current = self.sdo_read(0x6075) if self.has(0x6075) else None
        rated_torque = self.sdo_read(0x6076) if self.has(0x6076) else None
        configured = self.joint
        self.joint = reconcile_rated(self.joint, rated_current, rated_torque)
        self.rated_from = {
            "rated_current_a": "config" if configured.rated_current_a is not None
            else ("drive:0x6075" if self.joint.rated_current_a is not None else None),
            "rated_torque_nm": "config" if configured.rated_torque_nm is not None
            else ("drive:0x6076" if self.joint.rated_torque_nm is not None else None),
        }
        layout = choose_layout(self.od, nid, self.joint.torque_source, source=self.eds_name,
                               latch_time=latch_time)
        if layout.torque_source == "current" and not self.joint.kt_nm_per_a > 0:
            raise ConfigurationError(
                f"drive {nid} ({self.joint.name}): the current path needs a torque constant "
                f"kt_nm_per_a > 0 in the configuration, got {self.joint.kt_nm_per_a!r}",
                node_id=nid,
            )
        if layout.torque_source == "current" and self.joint.rated_current_a is None:
            raise ConfigurationError(
                f"drive {nid}: 0x6078 current actual needs the motor rated current, but neither "
                "the drive (0x6075) nor the configuration gives it",
                node_id=nid,
            )
        if layout.torque_source == "torque" and self.joint.rated_torque_nm is None:
            raise ConfigurationError(
                f"drive {nid}: 0x6077 torque actual needs the motor rated torque, but neither "
                "the drive (0x6076) nor the configuration gives it",
                node_id=nid,
            )
        self.clip_raw = self._clip_limit(layout.torque_source)
        apply_layout(self.node, layout)
        self.node.network.subscribe(layout.tpdo_cob_id, self._on_tpdo)
        if layout.latch is not None:
            self.node.network.subscribe(layout.latch_cob_id, self._on_latch)
        self.layout = layout
        log.info("drive %d configured: CSP, %s, torque source %s", nid,
                 [hex(e.index) for e in layout.tpdo], layout.torque_source)
        return layout

    def torque_chain(self) -> dict[str, object]:
        """The joint's torque model after :meth:`configure` (SESSION_FORMAT ``joints[*]``;
        :func:`drivers.drive.torque.torque_chain`)."""
        source = self.layout.torque_source if self.layout is not None else "none"
        return torque_chain(self.joint, source, self.rated_from)

    def _clip_limit(self, source: str) -> int:
        """|raw| at which the reading of ``source`` clips
        (:func:`drivers.drive.torque.clip_limit`)."""
        max_torque = self.sdo_read(0x6072) if self.has(0x6072) else 0
        max_current = (self.sdo_read(0x6073) if source == "current" and self.has(0x6073)
                       else 0)
        return clip_limit(self.joint, source, max_torque, max_current)

    def clipped(self, values: TpdoValues) -> bool:
        """Whether this TPDO's current / torque reading sits at the clipping limit."""
        return values.actual is not None and abs(values.actual) >= self.clip_raw - 1

    def set_mode(self, mode: OpMode) -> None:
        """Write 0x6060 and wait until 0x6061 shows it (raises StateTransitionTimeout)."""
        self.sdo_write(0x6060, None, int(mode))
        if not self.has(0x6061):
            return
        deadline = time.monotonic() + self.STATE_TIMEOUT_S
        while True:
            shown = self.sdo_read(0x6061)
            if shown == int(mode):
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise StateTransitionTimeout(
                    f"drive {self.node_id} did not enter mode {mode.name} within "
                    f"{self.STATE_TIMEOUT_S:g} s (0x6061 shows {shown})",
                    node_id=self.node_id, wanted=mode.name, seen=str(shown),
                )
            with self._cond:
                self._cond.wait(min(remaining, self.STATUS_WAIT_S))

    # --------------------------------------------------------------- process data
    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """canopen notifier thread: decode, store, wake waiters. Never blocks."""
        layout = self.layout
        if layout is None:
            return
        try:
            values = layout.decode_tpdo(data)
        except Exception:  # a malformed frame must not stop the notifier
            log.warning("drive %d: TPDO of %d bytes does not match its mapping",
                        self.node_id, len(data))
            return
        with self._cond:
            self._last_tpdo = values
            self._statusword = values.statusword
            self._status_seq += 1
            self._cond.notify_all()
        listener = self.tpdo_listener
        if listener is not None:
            listener(values, timestamp)

    def _on_latch(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """canopen notifier thread: TPDO2, the drive's latch time. Never blocks."""
        layout = self.layout
        listener = self.latch_listener
        if layout is None or layout.latch is None or listener is None:
            return
        try:
            us = layout.decode_latch(data)
        except Exception:  # a malformed frame must not stop the notifier
            log.warning("drive %d: TPDO2 of %d bytes is not a latch time", self.node_id,
                        len(data))
            return
        listener(us, timestamp)

    @property
    def last_tpdo(self) -> TpdoValues | None:
        return self._last_tpdo

    def convert(self, values: TpdoValues) -> tuple[int, float, float, float]:
        """One TPDO in SI: (unwrapped counts, q rad, current A or NaN, joint torque N·m or NaN).

        Feeds the encoder unwrapper, so call it once per TPDO, in order.
        """
        counts = self.encoder.update(values.position)
        q = float(self.encoder.to_joint(counts))
        source = self.layout.torque_source if self.layout is not None else "none"
        cur = tau = math.nan
        if values.actual is not None and source == "current":
            cur = float(current_raw_to_amps(values.actual, self.joint.rated_current_a or 0.0))
            tau = float(current_to_torque(cur, self.joint))
        elif values.actual is not None and source == "torque":
            tau = float(torque_raw_to_torque(values.actual, self.joint))
        return counts, q, cur, tau

    def hold_position(self) -> tuple[int, float]:
        """Read 0x6064 and write it to 0x607A (no jump on enable): (raw counts, q rad)."""
        raw = self.sdo_read(0x6064)
        q = float(self.encoder.to_joint(self.encoder.update(raw)))
        self.sdo_write(0x607A, None, raw)
        return raw, q

    def read_position(self) -> tuple[int, float]:
        """SDO read of 0x6064: (unwrapped counts, joint rad)."""
        counts = self.encoder.update(self.sdo_read(0x6064))
        return counts, float(self.encoder.to_joint(counts))

    # -------------------------------------------------------------- state machine
    def read_statusword(self) -> int:
        sw = self.sdo_read(0x6041)
        with self._cond:
            self._statusword = sw
        return sw

    @property
    def statusword(self) -> int | None:
        """Last statusword seen (TPDO or SDO), ``None`` before any."""
        return self._statusword

    def state(self) -> State:
        """The current state, read by SDO."""
        return state_from_statusword(self.read_statusword())

    def write_controlword(self, cw: int) -> None:
        self.sdo_write(0x6040, None, int(cw))

    def wait_state(self, wanted: State | Iterable[State], timeout: float | None = None) -> State:
        """Wait until the statusword shows one of ``wanted``.

        :raises StateTransitionTimeout: not reached within ``timeout`` (default
            :attr:`STATE_TIMEOUT_S`); carries the state wanted and the last state seen.
        """
        wanted_set = {wanted} if isinstance(wanted, State) else set(wanted)
        limit = self.STATE_TIMEOUT_S if timeout is None else timeout
        deadline = time.monotonic() + limit
        seen: State | None = None
        while True:
            try:
                seen = state_from_statusword(self.read_statusword())
            except SdoError as exc:
                if exc.abort_code is not None:
                    raise
            if seen in wanted_set:
                return seen
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                names = "/".join(sorted(s.name for s in wanted_set))
                seen_name = "no answer" if seen is None else seen.name
                raise StateTransitionTimeout(
                    f"drive {self.node_id} did not reach {names} within {limit:g} s "
                    f"(still {seen_name})",
                    node_id=self.node_id, wanted=names, seen=seen_name,
                )
            with self._cond:
                seq = self._status_seq
                self._cond.wait_for(lambda s=seq: self._status_seq != s,  # type: ignore[misc]
                                    timeout=min(remaining, self.STATUS_WAIT_S))

    def fault_reset(self) -> State:
        """Fault reset with a real rising edge of bit 7 (0x00 then 0x80)."""
        self.write_controlword(Controlword.DISABLE_VOLTAGE)
        self.write_controlword(Controlword.FAULT_RESET)
        return self.wait_state(State.SWITCH_ON_DISABLED)

    def enable_operation(self) -> None:
        """Walk the CiA 402 state machine to OPERATION ENABLED (resetting a fault first)."""
        state = self.state()
        for _ in range(12):
            if state == State.OPERATION_ENABLED:
                return
            if state == State.FAULT:
                log.warning("drive %d is in FAULT, resetting it", self.node_id)
                state = self.fault_reset()
            elif state == State.FAULT_REACTION_ACTIVE:
                state = self.wait_state(State.FAULT)
            elif state == State.NOT_READY:
                state = self.wait_state(State.SWITCH_ON_DISABLED)
            elif state == State.QUICK_STOP_ACTIVE:
                self.write_controlword(Controlword.DISABLE_VOLTAGE)
                state = self.wait_state(State.SWITCH_ON_DISABLED)
            elif state == State.SWITCH_ON_DISABLED:
                self.write_controlword(Controlword.SHUTDOWN)
                state = self.wait_state(State.READY_TO_SWITCH_ON)
            elif state == State.READY_TO_SWITCH_ON:
                self.write_controlword(Controlword.SWITCH_ON)
                state = self.wait_state(State.SWITCHED_ON)
            elif state == State.SWITCHED_ON:
                self.write_controlword(Controlword.ENABLE_OPERATION)
                state = self.wait_state(State.OPERATION_ENABLED)
        raise StateTransitionTimeout(
            f"drive {self.node_id} did not settle in OPERATION_ENABLED (last {state.name})",
            node_id=self.node_id, wanted=State.OPERATION_ENABLED.name, seen=state.name,
        )

    def quick_stop(self) -> None:
        """Controlword 0x02 (quick stop) by SDO."""
        self.write_controlword(Controlword.QUICK_STOP)

    def disable(self) -> None:
        """Controlword 0x00 (disable voltage) by SDO."""
        self.write_controlword(Controlword.DISABLE_VOLTAGE)
