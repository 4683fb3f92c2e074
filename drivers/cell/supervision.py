"""Supervision both ways: the drives watch the master, the master watches the drives.

The master's side of CiA 301 life supervision and the CiA 402 stop behaviour, in one place:

- :class:`MasterHeartbeat` is the master's heartbeat producer (inside :class:`MasterWatch`,
  which also knows when a stalled master must not resume).
  :class:`drivers.cell.drive_cell.DriveCell`
  calls :meth:`MasterHeartbeat.tick` from its cycle loop (and from its stop ramp), never from
  a thread of its own: when the loop stops (a hang, a crash, a kill) the heartbeat stops, and
  every drive's consumer heartbeat (0x1016) runs out.
- :func:`configure_supervision` writes, where the drive's dictionary has them, the consumer
  heartbeat time (0x1016), the error behaviour (0x1029:1 = 0, to PRE-OPERATIONAL on a
  communication error), the abort connection option code (0x6007), a non-zero RPDO event
  timer (0x14xx sub 5: the drive's own deadline on the setpoint stream), the quick-stop option
  code (0x605A) and the quick-stop deceleration (0x6085, in the drive's units). A drive that
  can watch the master neither by heartbeat nor by RPDO deadline is refused (or, with
  ``allow_unwatched``, named in a warning); what else it lacks is returned as warnings.
- :class:`EmcyPolicy` classes an EMCY by its error register (0x1001): a frame whose register
  has a bit of ``stop_mask`` (by default bit 0, "generic error", which CiA 301 sets for every
  error) is an error and stops the cell; any other is a warning, logged and kept.
- :func:`stop_settled`: a stopping drive is done when it has left QUICK STOP ACTIVE, or shows
  "target reached" (statusword bit 10) in it (quick-stop option codes 5..8 stay there).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

from drivers.drive.emcy import EmcyFrame
from drivers.errors import ConfigurationError, MasterStalled

if TYPE_CHECKING:
    from drivers.drive.cia402 import Cia402Drive

__all__ = [
    "ABORT_OPTIONS",
    "QUICK_STOP_OPTIONS",
    "REGISTER_BITS",
    "EmcyClass",
    "EmcyPolicy",
    "MasterHeartbeat",
    "MasterWatch",
    "SupervisionSpec",
    "configure_supervision",
    "decode_register",
    "describe_emcy",
    "release_consumer",
    "rpdo_deadline_ms",
    "stop_settled",
]

log = logging.getLogger(__name__)

NMT_OPERATIONAL = 0x05
SW_TARGET_REACHED = 1 << 10

#: CiA 301 0x1029:1 written where the drive has it: on a communication error (heartbeat
#: consumer event), change from OPERATIONAL to PRE-OPERATIONAL
COMMUNICATION_ERROR_BEHAVIOUR = 0
#: CiA 402 0x6007 abort connection option codes (negative values are vendor specific)
ABORT_OPTIONS = {0: "no action", 1: "fault", 2: "disable voltage", 3: "quick stop"}
#: CiA 402 0x605A quick stop option codes
QUICK_STOP_OPTIONS = {
    0: "disable drive function (the axis coasts or the brake falls in)",
    1: "slow down on the slow-down ramp, then switch on disabled",
    2: "slow down on the quick-stop ramp, then switch on disabled",
    3: "slow down on the current limit, then switch on disabled",
    4: "slow down on the voltage limit, then switch on disabled",
    5: "slow down on the slow-down ramp and stay in quick stop active",
    6: "slow down on the quick-stop ramp and stay in quick stop active",
    7: "slow down on the current limit and stay in quick stop active",
    8: "slow down on the voltage limit and stay in quick stop active",
}
#: CiA 301 error register (0x1001) bits
REGISTER_BITS: tuple[tuple[int, str], ...] = (
    (0x01, "generic"),
    (0x02, "current"),
    (0x04, "voltage"),
    (0x08, "temperature"),
    (0x10, "communication"),
    (0x20, "device profile"),
    (0x40, "reserved"),
    (0x80, "manufacturer"),
)


def decode_register(register: int) -> tuple[str, ...]:
    """Names of the bits set in a CiA 301 error register, e.g. ``("generic", "current")``."""
    return tuple(name for bit, name in REGISTER_BITS if register & bit)


@dataclass(frozen=True)
class SupervisionSpec:
    """How the master and the drives watch each other (times in ms).

    ``master_node_id``: the node id the master's heartbeat carries (0x700 + id); no drive may
    use it. ``master_heartbeat_ms``: its period. ``consumer_time_ms``: written to each drive's
    0x1016 (must exceed the period; twice it or more is the usual choice).
    ``abort_connection_option``: 0x6007 (:data:`ABORT_OPTIONS`). ``quick_stop_option``: 0x605A
    (:data:`QUICK_STOP_OPTIONS`). ``rpdo_timeout_ms``: RPDO event timer (0: derived from the
    consumer time and the cycle period, :func:`rpdo_deadline_ms`). ``allow_unwatched``:
    bring up a drive that can notice a lost master neither by heartbeat nor by RPDO
    deadline (with a warning) instead of refusing it. ``emcy_stop_mask``: error-register
    bits that make an EMCY an error.
    """

    master_node_id: int = 127
    master_heartbeat_ms: int = 20
    #: 250 ms: long enough for a loaded cell PC's worst stall (a stall beyond it stops
    #: every drive), short enough that a hung master leaves the arm held only briefly
    consumer_time_ms: int = 250
    abort_connection_option: int = 3
    quick_stop_option: int = 6
    rpdo_timeout_ms: int = 0
    allow_unwatched: bool = False
    emcy_stop_mask: int = 0x01

    def __post_init__(self) -> None:
        if not 1 <= self.master_node_id <= 127:
            raise ConfigurationError(
                f"the master's node id must be 1..127, not {self.master_node_id}")
        if not 1 <= self.master_heartbeat_ms <= 0xFFFF:
            raise ConfigurationError(
                f"the master heartbeat period must be 1..65535 ms, not {self.master_heartbeat_ms}")
        if not self.master_heartbeat_ms < self.consumer_time_ms <= 0xFFFF:
            raise ConfigurationError(
                f"the drives' consumer heartbeat time ({self.consumer_time_ms} ms) must be longer "
                f"than the master heartbeat period ({self.master_heartbeat_ms} ms) and at most "
                "65535 ms")
        if not -0x8000 <= self.abort_connection_option <= 3:
            raise ConfigurationError(
                f"abort connection option 0x6007 must be -32768..3, not "
                f"{self.abort_connection_option}")
        if not -0x8000 <= self.quick_stop_option <= 8:
            raise ConfigurationError(
                f"quick stop option 0x605A must be -32768..8, not {self.quick_stop_option}")
        if not 0 <= self.rpdo_timeout_ms <= 0xFFFF:
            raise ConfigurationError(
                f"the RPDO timeout must be 0..65535 ms, not {self.rpdo_timeout_ms}")
        if not 0 <= self.emcy_stop_mask <= 0xFF:
            raise ConfigurationError(
                f"the EMCY stop mask is an 8-bit error-register mask, not {self.emcy_stop_mask}")


#: RPDO deadline derived from the cycle period: at least this many periods
RPDO_TIMEOUT_CYCLES = 10


def rpdo_deadline_ms(spec: SupervisionSpec, period_s: float) -> int:
    """The RPDO event timer (ms) to write: the spec's, else the consumer heartbeat time (the
    same patience either way), at least 10 cycle periods."""
    if spec.rpdo_timeout_ms:
        return spec.rpdo_timeout_ms
    cycles = math.ceil(RPDO_TIMEOUT_CYCLES * period_s * 1e3)
    return min(0xFFFF, max(spec.consumer_time_ms, cycles))


class MasterHeartbeat:
    """The master's heartbeat producer, paced by whoever calls :meth:`tick` (the cycle loop).

    :param send: sends one frame ``(can_id, data)``; may raise (the caller's error).
    :param node_id: the master's node id.
    :param period_s: heartbeat period.
    """

    def __init__(self, send: Callable[[int, bytes], None], node_id: int, period_s: float) -> None:
        self._send = send
        self.cob_id = 0x700 + node_id
        self.period_s = float(period_s)
        self._due: float | None = None
        self.last_sent: float | None = None  #: perf_counter time of the last frame
        self.sent = 0  #: heartbeat frames sent

    def silent_for(self, now: float | None = None) -> float:
        """Seconds since the last heartbeat (0 before the first: nobody watches yet)."""
        if self.last_sent is None:
            return 0.0
        return (time.perf_counter() if now is None else now) - self.last_sent

    def tick(self, now: float | None = None) -> bool:
        """Send the heartbeat if it is due (the first call sends at once); True if sent."""
        t = time.perf_counter() if now is None else now
        if self._due is not None and t < self._due:
            return False
        self._send(self.cob_id, bytes([NMT_OPERATIONAL]))
        self.sent += 1
        self.last_sent = t
        due = t if self._due is None else self._due
        self._due = due + self.period_s if due + self.period_s > t else t + self.period_s
        return True


class MasterWatch:
    """The master's side as its drives see it: its heartbeat (ticked by the cycle loop) and
    when it last sent setpoints, and whether it was silent long enough that the drives stop
    on their own (:meth:`check`).

    :param heartbeat_watched: some drive got a consumer heartbeat entry (0x1016).
    :param rpdo_watched: some drive got an RPDO event timer.
    """

    #: :meth:`check` raises once a silence reached this fraction of the drives' patience
    STALL_FRACTION: float = 0.8

    def __init__(self, send: Callable[[int, bytes], None], spec: SupervisionSpec,
                 period_s: float, *, heartbeat_watched: bool, rpdo_watched: bool) -> None:
        self.heartbeat = MasterHeartbeat(send, spec.master_node_id,
                                         spec.master_heartbeat_ms / 1000.0)
        self._consumer_s = spec.consumer_time_ms / 1000.0 if heartbeat_watched else None
        self._rpdo_s = rpdo_deadline_ms(spec, period_s) / 1000.0 if rpdo_watched else None
        self._last_rpdo: float | None = None

    def tick(self, now: float | None = None) -> bool:
        return self.heartbeat.tick(now)

    def rpdos_sent(self, now: float | None = None) -> None:
        self._last_rpdo = time.perf_counter() if now is None else now

    def check(self, now: float | None = None) -> None:
        """:raises MasterStalled: the heartbeat or the setpoints stopped for
        :attr:`STALL_FRACTION` of what the drives were told to tolerate: they stop (or
        stopped) on their own, and must not be sent "enable operation" again (with quick
        stop options 5..8 that would take them out of QUICK STOP ACTIVE toward a stale
        setpoint)."""
        t = time.perf_counter() if now is None else now
        checks = []
        if self._consumer_s is not None:
            checks.append((self.heartbeat.silent_for(t), self._consumer_s, "heartbeat"))
        if self._rpdo_s is not None and self._last_rpdo is not None:
            checks.append((t - self._last_rpdo, self._rpdo_s, "setpoints"))
        for silent, limit, what in checks:
            if silent > self.STALL_FRACTION * limit:
                raise MasterStalled(
                    f"the master's {what} stopped for {silent * 1000:.0f} ms, close to or past "
                    f"what the drives tolerate ({limit * 1000:.0f} ms): they stop on their "
                    "own, so the run is not resumed", silent_s=silent)


def describe_emcy(node_id: int, frame: EmcyFrame) -> str:
    """One sentence for an EMCY: code and meaning, error register and its bits."""
    bits = decode_register(frame.register)
    return (f"drive {node_id} sent EMCY 0x{frame.code:04X} ({frame.explanation}), error "
            f"register 0x{frame.register:02X} ({', '.join(bits) or 'no error bits'})")


class EmcyClass(IntEnum):
    """What an EMCY frame means to the cell."""

    RESET = 0  #: error reset / no error (code 0x00xx)
    WARNING = 1  #: logged and kept in the session; the recording goes on
    ERROR = 2  #: every drive is stopped


@dataclass(frozen=True)
class EmcyPolicy:
    """Classes EMCY frames by their error register (see module docstring)."""

    stop_mask: int = 0x01

    def classify(self, frame: EmcyFrame) -> EmcyClass:
        if frame.is_reset:
            return EmcyClass.RESET
        if frame.register & self.stop_mask:
            return EmcyClass.ERROR
        return EmcyClass.WARNING


def stop_settled(statusword: int | None) -> bool:
    """Whether a quick-stopped drive is done: it left QUICK STOP ACTIVE (option codes 0..4:
    SWITCH ON DISABLED) or reports "target reached" in it (option codes 5..8), and it is not
    in FAULT REACTION ACTIVE. ``None`` (nothing heard) counts as settled: nothing to wait for."""
    if statusword is None:
        return True
    low = statusword & 0x6F
    if statusword & 0x4F == 0x0F:  # fault reaction active: still braking
        return False
    if low == 0x07:  # quick stop active
        return bool(statusword & SW_TARGET_REACHED)
    return True


def _consumer_subindex(drive: Cia402Drive, master_id: int) -> int:
    """The 0x1016 sub-index to use: the one already watching ``master_id``, else the first
    unused one (node id 0 or time 0), else sub-index 1."""
    od = drive.od[0x1016]
    subs = sorted(s for s in getattr(od, "subindices", {}) if s)
    free = None
    for s in subs:
        value = drive.sdo_read(0x1016, s)
        if (value >> 16) & 0xFF == master_id:
            return s
        if free is None and (value & 0xFFFF == 0 or (value >> 16) & 0xFF == 0):
            free = s
    return free if free is not None else 1


def configure_supervision(
    drive: Cia402Drive,
    spec: SupervisionSpec,
    period_s: float,
    *,
    rpdo_comm_index: int = 0x1400,
    quick_stop_decel_rad_s2: float | None = None,
    counts_per_unit: float = 1.0,
    consumer: dict[int, int] | None = None,
) -> list[str]:
    """Write the drive's side of the supervision (PRE-OPERATIONAL, after its PDO layout).

    ``quick_stop_decel_rad_s2``: joint-side deceleration for 0x6085 (None: not written);
    converted to the drive's acceleration units with its encoder and ``counts_per_unit``
    (encoder increments per position unit of its factor group).

    Returns the warnings (one sentence each) for what the drive cannot do. The 0x1016
    sub-index written is put in ``consumer[node_id]`` (for :func:`release_consumer`).

    :raises ConfigurationError: the drive can notice a lost master neither by heartbeat
        (0x1016) nor by RPDO deadline (event timer), and ``spec.allow_unwatched`` is False.
    :raises SdoError: the drive refused a write (its abort code is kept).
    """
    nid = drive.node_id
    warnings: list[str] = []
    watched: list[str] = []
    if drive.has(0x1016) and any(drive.writable(0x1016, s)
                                 for s in getattr(drive.od[0x1016], "subindices", {}) if s):
        sub = _consumer_subindex(drive, spec.master_node_id)
        drive.sdo_write(0x1016, sub, (spec.master_node_id << 16) | spec.consumer_time_ms)
        if consumer is not None:
            consumer[nid] = sub
        watched.append(f"consumer heartbeat {spec.consumer_time_ms} ms (0x1016:{sub})")
    if drive.writable(rpdo_comm_index, 5):
        deadline = rpdo_deadline_ms(spec, period_s)
        drive.sdo_write(rpdo_comm_index, 5, deadline)
        watched.append(f"RPDO deadline {deadline} ms (0x{rpdo_comm_index:04X}:5)")
    if not watched:
        text = (f"drive {nid} cannot notice a lost master: its dictionary has neither a "
                f"writable consumer heartbeat time (0x1016) nor an RPDO event timer "
                f"(0x{rpdo_comm_index:04X} sub 5), so a hung master would leave it holding the "
                "last setpoint")
        if not spec.allow_unwatched:
            raise ConfigurationError(
                text + "; set supervision.allow_unwatched = true to accept that", node_id=nid)
        warnings.append(text)
    if drive.writable(0x1029, 1):  # communication error: leave OPERATIONAL, so a master
        # that comes back after a stall finds its PDOs refused (CiA 301 0x1029:1 = 0)
        drive.sdo_write(0x1029, 1, COMMUNICATION_ERROR_BEHAVIOUR)
    if drive.writable(0x6007):
        drive.sdo_write(0x6007, None, spec.abort_connection_option)
    elif watched:
        warnings.append(f"drive {nid} has no writable 0x6007 abort connection option: what it "
                        "does on a lost master is its vendor default")
    if drive.writable(0x605A):
        drive.sdo_write(0x605A, None, spec.quick_stop_option)
    elif drive.has(0x605A):
        option = drive.sdo_read(0x605A)
        if option != spec.quick_stop_option:
            warnings.append(f"drive {nid} keeps quick stop option {option} (0x605A is read-only)"
                            f": {QUICK_STOP_OPTIONS.get(option, 'vendor specific')}")
    else:
        warnings.append(f"drive {nid} has no 0x605A quick stop option code: make sure its "
                        "default does not let the axis coast (option 0)")
    if quick_stop_decel_rad_s2 is not None:
        if drive.writable(0x6085):
            units = quick_stop_decel_rad_s2 * drive.encoder.counts_per_rad / counts_per_unit
            drive.sdo_write(0x6085, None, min(0xFFFFFFFF, max(1, math.ceil(units))))
        else:
            warnings.append(f"drive {nid} has no writable 0x6085 quick stop deceleration: its "
                            "own ramp applies")
    for w in warnings:
        log.warning("%s", w)
    log.info("drive %d watches the master by %s; quick stop option %d", nid,
             " and ".join(watched) or "nothing", spec.quick_stop_option)
    return warnings


def release_consumer(drive: Cia402Drive, subindex: int) -> None:
    """Switch the drive's consumer heartbeat entry off (time 0) before the master goes
    silent on purpose, so an orderly end leaves no heartbeat error in the drive."""
    value = drive.sdo_read(0x1016, subindex)
    drive.sdo_write(0x1016, subindex, value & 0xFFFF0000)
