"""The n CiA 402 drives of one robot on one CAN bus, and the SYNC master loop.

:class:`DriveCell` opens the bus, boots and configures every drive in cyclic
synchronous position mode (:meth:`DriveCell.start`) and runs the cycle
(:meth:`DriveCell.run`): for cycle k it checks the setpoint with the
:class:`~drivers.guard.SetpointGuard`, writes every RPDO (target + controlword 0x0F)
one cycle ahead, sends SYNC at the cycle's time and collects the TPDOs that answer it
into one :class:`CycleSample`, handed out as soon as every drive answered; answers sent
before the next SYNC still count when they arrive a little after it
(:mod:`drivers.answers`, :attr:`DriveCell.EARLY_FRACTION`, :attr:`DriveCell.LATE_FRACTION`).
canopen's notifier thread only stores frames and sets events; ``on_sample`` runs in the
caller's thread. Any fault ends in a quick stop of every drive and the matching
:class:`~drivers.errors.DriveError`, after the samples received so far were handed out.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from types import TracebackType

import can
import numpy as np

from drivers.answers import AnswerBook, CycleAnswers, StampMode
from drivers.bushealth import BusHealth, silent_bus_message
from drivers.cia402 import (
    Cia402Drive,
    Controlword,
    State,
    state_from_statusword,
)
from drivers.commissioning import commission, prepare_drive
from drivers.emcy import decode
from drivers.errors import (
    BusError,
    BusSilent,
    ConfigurationError,
    DriveError,
    DriveFaulted,
    EmergencyReceived,
    SdoError,
    StopRequested,
    TorqueClipped,
    UnsafeSetpoint,
)
from drivers.guard import SetpointGuard
from drivers.heartbeat import HeartbeatWatchdog
from drivers.interfaces import backend_class, open_bus
from drivers.interfaces.candump import CandumpListener, LoggedNetwork
from drivers.pdo import TpdoValues, has_latch_time
from drivers.realtime import realtime_interpreter
from drivers.rtprio import check_permitted, fifo_priority
from drivers.spec import BusSpec, JointSpec
from drivers.supervision import (
    EmcyClass,
    EmcyPolicy,
    MasterWatch,
    SupervisionSpec,
    configure_supervision,
    decode_register,
    describe_emcy,
    release_consumer,
    stop_settled,
)

__all__ = ["CycleSample", "DriveCell", "RunSummary"]


def ids_of(joints: Sequence[JointSpec]) -> list[int]:
    return [j.node_id for j in joints]

log = logging.getLogger(__name__)

SYNC_COB_ID = 0x80


@dataclass(frozen=True)
class CycleSample:
    """What the master knows after SYNC cycle ``cycle`` (shapes (n,), SI, joint side)."""

    cycle: int  # SYNC cycle counter (0 at the first cycle of run())
    t: float  # s, master monotonic clock at this cycle's SYNC, relative to run()'s first SYNC
    q_cmd: np.ndarray  # (n,) rad commanded for this cycle
    q: np.ndarray  # (n,) rad, NaN where the drive's TPDO is missing
    enc: np.ndarray  # (n,) int64 unwrapped motor counts (last known where missing)
    cur: np.ndarray  # (n,) A, NaN where missing or not measured
    tau: np.ndarray  # (n,) N·m from the torque model, NaN where missing
    status: np.ndarray  # (n,) uint16 statusword (last known where missing)
    valid: bool  # every drive answered in this cycle
    #: s, the reference drive's own clock (0x1013) when it latched this sample, relative to
    #: run()'s first latch; NaN when the cell has no latch clock or its TPDO2 is missing
    t_latch: float = math.nan
    #: s, this cycle's SYNC stamp on the bus (its own echo, adapter clock), relative to
    #: run()'s first; NaN without echoes
    t_bus: float = math.nan
    #: an answer of this cycle could also belong to the next or previous SYNC (arrival
    #: stamps): it is not used, and the sample is not valid
    stale: bool = False
    #: a drive's current / torque reading sat at its clipping limit in this cycle
    clipped: bool = False


@dataclass(frozen=True)
class RunSummary:
    """Statistics of one :meth:`DriveCell.run` (jitter: actual minus scheduled SYNC time, s)."""

    cycles: int
    lost_cycles: int  # SYNC slots skipped because the loop was late by a whole period
    invalid_rows: int  # samples with valid=False
    sync_jitter_mean_s: float
    sync_jitter_std_s: float
    sync_jitter_max_s: float


class DriveCell:
    """The drives of one robot (see module docstring). A context manager.

    :param bus: the CAN interface.
    :param joints: one :class:`JointSpec` per drive, in joint order.
    :param eds: default EDS of every drive (a JointSpec's own ``eds`` wins).
    :param guard: checks every setpoint before it is sent; its ``dt`` must be the cycle time.
    :param heartbeat_period_ms: producer heartbeat time written to every drive (0x1017).
    :param candump: record every frame to this ``.log`` / ``.blf`` / ``.asc`` file.
    :param sync_counter: 0: SYNC without data; 2..240: CiA 301 counter byte with this
        overflow value (written to 0x1019 of every drive).
    :param supervision: the master heartbeat, what the drives do when it stops, the quick
        stop, the EMCY policy (:mod:`drivers.supervision`; default :class:`SupervisionSpec`).

    Drive warnings (EMCY classed as warnings, what a drive cannot supervise) are kept in
    :attr:`warnings`, one dict each, for the session's metadata.
    """

    HEARTBEAT_TIMEOUT_S: float = 0.2  #: a drive silent longer than this is lost
    STATE_TIMEOUT_S: float = 1.0  #: each CiA 402 transition must complete within this
    BOOT_TIMEOUT_S: float = 0.5  #: wait for boot-up after NMT reset communication
    SDO_TIMEOUT_S: float = 0.3  #: SDO response timeout
    #: A TPDO stamped earlier than the newest SYNC by less than this (s) is attributed by
    #: its stamp; stamps further off are taken as not wall-clock (device clocks) and fall
    #: back to arrival order (see :mod:`drivers.answers`).
    STAMP_PLAUSIBLE_S: float = 10.0
    #: ARRIVAL stamps (slcan): no answer arrives later than this many periods after its
    #: SYNC; an answer later than that would be filed to a newer cycle. Generous: after a
    #: lost answer, frames stay ambiguous (rows invalid) until it has expired
    ARRIVAL_LATENCY_PERIODS: float = 3.0
    #: of the period after SYNC: a cycle complete by then is handed out at once, before
    #: the next setpoint is written; one that is not stays open for late answers
    EARLY_FRACTION: float = 0.5
    #: of the period after the NEXT SYNC: a late cycle's answers (stamped before that
    #: SYNC) are waited for this long before the cycle is handed out with what it has
    LATE_FRACTION: float = 0.5
    MAX_MISSING_CYCLES: int = 10  #: consecutive cycles without a drive's TPDO before stopping
    #: consecutive cycles a drive's current / torque may sit at its clipping limit before
    #: the run stops with TorqueClipped (each such row is flagged ``clipped`` anyway)
    MAX_CLIPPED_CYCLES: int = 20
    NOTIFIER_CYCLE_S: float = 0.1  #: canopen notifier poll (bounds shutdown time)
    QUICK_STOP_TIMEOUT_S: float = 2.0  #: shutdown waits this long for the quick-stop ramps
    #: GIL switch interval (s) while :meth:`run` runs (None: the interpreter's, 5 ms): a
    #: thread woken by a TPDO or the cycle timer then waits at most this long for the GIL.
    SWITCH_INTERVAL_S: float | None = 0.001
    #: freeze and disable the garbage collector while :meth:`run` runs (a full collection
    #: pauses every thread for tens of ms); see :mod:`drivers.realtime`.
    FREEZE_GC: bool = True
    #: SCHED_FIFO priority of the loop and the receive thread while :meth:`run` runs (0:
    #: unchanged; :mod:`drivers.rtprio`); checked by :meth:`start` before enabling
    RT_PRIORITY: int = 0

    def __init__(
        self,
        bus: BusSpec,
        joints: Sequence[JointSpec],
        eds: Path,
        *,
        guard: SetpointGuard,
        heartbeat_period_ms: int = 50,
        candump: Path | None = None,
        sync_counter: int = 0,
        supervision: SupervisionSpec | None = None,
    ) -> None:
        self.bus_spec = bus
        self.joints = tuple(joints)
        if not self.joints:
            raise ConfigurationError("a drive cell needs at least one joint")
        ids = [j.node_id for j in self.joints]
        if len(set(ids)) != len(ids) or not all(1 <= i <= 127 for i in ids):
            raise ConfigurationError(f"node ids must be distinct and in 1..127, got {ids}")
        if guard.n != len(self.joints):
            raise ConfigurationError(
                f"the setpoint guard has {guard.n} joints, the cell {len(self.joints)}"
            )
        if sync_counter and not 2 <= sync_counter <= 240:
            raise ConfigurationError(f"SYNC counter overflow must be 2..240, got {sync_counter}")
        self.supervision = supervision if supervision is not None else SupervisionSpec()
        if self.supervision.master_node_id in ids:
            raise ConfigurationError(
                f"the master's heartbeat node id {self.supervision.master_node_id} is also a "
                "drive's node id")
        self.emcy_policy = EmcyPolicy(self.supervision.emcy_stop_mask)
        #: warnings kept for the session: {"node_id", "kind", "text", ...}
        self.warnings: list[dict[str, object]] = []
        self._master: MasterWatch | None = None  # drivers.supervision
        self._consumer_subs: dict[int, int] = {}  # node id -> 0x1016 sub-index written
        self._health: BusHealth | None = None
        self.eds = Path(eds)
        self.guard = guard
        self.heartbeat_period_ms = int(heartbeat_period_ms)
        self.candump_path = None if candump is None else Path(candump)
        self.sync_counter = int(sync_counter)
        self.network: LoggedNetwork | None = None
        self.drives: list[Cia402Drive] = []
        self._watchdog: HeartbeatWatchdog | None = None
        self._candump: CandumpListener | None = None
        self._rate_hz: float | None = None
        self._enabled = False
        self._closed = False
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._fault: DriveError | None = None
        self._emcy: dict[int, EmergencyReceived] = {}
        self._stop_reason: str | None = None
        self._stamp_mode = self._mode_of(bus)
        self._answers = AnswerBook(len(self.joints), self.STAMP_PLAUSIBLE_S, self._stamp_mode)
        self._sync_value = 0
        self._targets: list[int] = []
        self._ramps_done = False
        self._latch_drive: int | None = None  # index of the drive that sends 0x1013
        self._latch_raw: int | None = None  # last latch time seen (µs, wrapping)
        self._latch_acc = 0  # unwrapped latch time (µs)
        #: master-stall fault (tests, ``--inject master_stall``): seconds the SYNC loop
        #: sleeps before cycle k (0-based), or None for none
        self.master_stall: Callable[[int], float] | None = None

    # ------------------------------------------------------------------ life cycle
    def __enter__(self) -> DriveCell:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.shutdown()

    @staticmethod
    def _mode_of(bus: BusSpec) -> StampMode:
        """How TPDOs are filed on this bus: by the SYNC's own echo where the backend
        gives one, by arrival rules where stamps are arrival times, else by host time."""
        try:
            cls = backend_class(bus.interface)
        except ConfigurationError:
            return StampMode.HOST  # connect() will say what is wrong with the name
        if cls.STAMPS == "arrival":
            return StampMode.ARRIVAL
        if cls.OWN_ECHO and bus.options.get("receive_own_messages", True):
            return StampMode.BUS
        return StampMode.HOST

    @property
    def stamp_mode(self) -> StampMode:
        """How this cell files TPDOs to SYNC cycles (:class:`drivers.answers.StampMode`)."""
        return self._stamp_mode

    @property
    def ambiguous_answers(self) -> int:
        """Answers of the last run that could belong to two cycles (used in neither)."""
        return self._answers.ambiguous

    def adapter_clock(self) -> dict[str, float] | None:
        """The adapter clock's offset and drift against the host's, from the SYNC echoes
        of the last run (:meth:`AnswerBook.adapter_clock`); None without echoes."""
        return self._answers.adapter_clock()

    @property
    def n(self) -> int:
        return len(self.joints)

    def connect(self) -> None:
        """Open the bus, add the drives, NMT reset communication and wait for their boot-up."""
        if self.network is not None:
            return
        if self._closed:
            raise DriveError("this drive cell was shut down; create a new one")
        spec = self.bus_spec
        if self._stamp_mode == StampMode.BUS:  # the SYNC's own stamp comes back as an echo
            spec = dataclasses.replace(spec, options={**spec.options,
                                                      "receive_own_messages": True})
        bus = open_bus(spec)
        network = LoggedNetwork(bus)
        if self.candump_path is not None:
            try:
                self._candump = CandumpListener(self.candump_path, self.bus_spec.channel)
            except DriveError:
                bus.shutdown()
                raise
        network.NOTIFIER_CYCLE = self.NOTIFIER_CYCLE_S
        spec = self.bus_spec
        self._health = BusHealth(bus, self._set_fault,
                                 f"the CAN bus ({spec.interface} {spec.channel!r})")
        network.listeners.append(self._health)  # type: ignore[arg-type]
        if self._candump is not None:
            self._candump.skip_echoes = self._stamp_mode == StampMode.BUS
            network.candump = self._candump
            network.listeners.append(self._candump)  # type: ignore[arg-type]
        network.connect()
        self.network = network
        if self._stamp_mode == StampMode.BUS:
            network.subscribe(SYNC_COB_ID, self._on_sync_echo)
        for j in self.joints:
            drive = Cia402Drive(
                network, j, j.eds if j.eds is not None else self.eds,
                state_timeout_s=self.STATE_TIMEOUT_S, sdo_timeout_s=self.SDO_TIMEOUT_S,
            )
            # our own EMCY decoding: canopen's drops frames shorter than 8 bytes
            network.unsubscribe(0x80 + j.node_id, drive.node.emcy.on_emcy)
            network.subscribe(0x80 + j.node_id, partial(self._on_emcy_frame, j.node_id))
            self.drives.append(drive)
        self._watchdog = HeartbeatWatchdog(
            [d.node for d in self.drives], self._set_fault, self.HEARTBEAT_TIMEOUT_S
        )
        self._watchdog.clear_bootup()
        self._health.mark()
        t0 = time.perf_counter()
        for d in self.drives:
            d.node.nmt.send_command(0x82)  # reset communication
        silent = self._watchdog.wait_bootup(self.BOOT_TIMEOUT_S)
        unanswered: list[int] = []
        for d in self.drives:
            if d.node_id in silent:  # no boot-up (heartbeat off?): it must answer SDO at least
                log.info("drive %d sent no boot-up; probing it by SDO", d.node_id)
                try:
                    d.sdo_read(0x1000)
                except SdoError as exc:
                    if exc.abort_code is not None:
                        raise
                    unanswered.append(d.node_id)
        if unanswered:
            heard = self._health.heard()
            raise BusSilent(
                silent_bus_message(self.bus_spec, unanswered, ids_of(self.joints), heard,
                                   time.perf_counter() - t0),
                node_id=unanswered[0] if len(unanswered) == 1 else None,
                heard=heard.describe())
        self._health.stop_counting()
        self._raise_pending()  # bus-off / error-passive seen while booting

    @property
    def t_source(self) -> str:
        """Where :attr:`CycleSample.t_latch` comes from (SESSION_FORMAT ``timing.t_source``):
        ``"drive_latch"`` when a drive can send its 0x1013 latch time (known after
        :meth:`connect`), else ``"master_clock"`` (only :attr:`CycleSample.t`)."""
        if any(has_latch_time(d.od) for d in self.drives):
            return "drive_latch"
        return "master_clock"

    def start(self, rate_hz: float) -> None:
        """Configure every drive for CSP at ``rate_hz`` and enable operation.

        Targets are set to the actual positions before enabling, and the guard is reset
        to them. On any error every drive is quick-stopped before the error is raised.
        """
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ConfigurationError(f"the SYNC rate must be a positive number, got {rate_hz!r}")
        period = 1.0 / rate_hz
        if abs(self.guard.dt - period) > 1e-9 * max(period, 1.0):
            raise ConfigurationError(
                f"the setpoint guard checks steps of {self.guard.dt:g} s but the cell would "
                f"run at {period:g} s"
            )
        check_permitted(self.RT_PRIORITY)
        self.connect()
        assert self.network is not None and self._watchdog is not None
        # the cell's clock: the first drive that can send its latch time sends it (TPDO2);
        # one drive only, as every extra frame per SYNC costs bus time
        self._latch_drive = next(
            (i for i, d in enumerate(self.drives) if has_latch_time(d.od)), None)
        self._latch_raw = None
        extra = 0 if self._latch_drive is None else 1
        rank = [0x180 + d.node_id for d in self.drives]  # the answers' order on the wire
        if self._latch_drive is not None:
            rank.append(0x280 + self.drives[self._latch_drive].node_id)
        self._answers = AnswerBook(  # nothing left open
            self.n + extra, self.STAMP_PLAUSIBLE_S, self._stamp_mode,
            max_latency_s=self.ARRIVAL_LATENCY_PERIODS * period, rank=rank)
        self._ramps_done = False
        try:
            # every identity checked before anything is written, then each DCF downloaded
            plans = [prepare_drive(d) for d in self.drives]
            for d, plan in zip(self.drives, plans, strict=True):
                commission(d, plan)
            for i, d in enumerate(self.drives):
                d.configure(period, self.heartbeat_period_ms, sync_counter=self.sync_counter,
                            latch_time=i == self._latch_drive)
                for text in d.notes:
                    self._keep_warning(d.node_id, "units", text)
                for text in configure_supervision(
                        d, self.supervision, period,
                        quick_stop_decel_rad_s2=d.joint.quick_stop_decel or d.joint.ddq_max,
                        counts_per_unit=d.units.counts_per_unit, consumer=self._consumer_subs):
                    self._keep_warning(d.node_id, "supervision", text)
                d.tpdo_listener = partial(self._on_tpdo, i)
                if i == self._latch_drive:
                    d.latch_listener = self._on_latch
            for d in self.drives:
                d.node.nmt.state = "OPERATIONAL"
            self._watchdog.arm()
            with self._lock:
                self._fault, self._emcy = None, {}
            self._master = MasterWatch(
                self._send, self.supervision, period,
                heartbeat_watched=bool(self._consumer_subs),
                rpdo_watched=any(d.writable(0x1400, 5) for d in self.drives))
            q0 = np.zeros(self.n)
            self._targets = []
            for i, d in enumerate(self.drives):
                raw, q0[i] = d.hold_position()
                self._targets.append(raw)
            self._enabled = True
            for d in self.drives:
                d.enable_operation()
            self.guard.reset(q0)
            self._rate_hz = float(rate_hz)
            self._raise_pending()
        except BaseException:
            self.quick_stop_all()
            raise
        log.info("drive cell started at %g Hz, torque sources %s", rate_hz, self.torque_sources())

    def positions(self) -> np.ndarray:
        """(n,) rad: joint positions from the latest TPDOs once running, else read by SDO."""
        self.connect()
        q = np.empty(self.n)
        for i, d in enumerate(self.drives):
            tp = d.last_tpdo if self._rate_hz is not None else None
            counts = d.encoder.update(tp.position if tp is not None else d.sdo_read(0x6064))
            q[i] = d.encoder.to_joint(counts)
        return q

    def torque_chains(self) -> list[dict[str, object]]:
        """Per drive, after :meth:`start`: its torque model and where each value came from
        (:meth:`Cia402Drive.torque_chain`)."""
        return [d.torque_chain() for d in self.drives]

    def torque_sources(self) -> tuple[str, ...]:
        """Per drive: ``"current"`` | ``"torque"`` | ``"none"`` (after :meth:`start`)."""
        return tuple(d.layout.torque_source if d.layout else "none" for d in self.drives)

    # ------------------------------------------------------------- notifier side
    def _set_fault(self, error: DriveError) -> None:
        with self._lock:
            if self._fault is None:
                self._fault = error
        self._wake.set()

    def _keep_warning(self, node_id: int, kind: str, text: str, **extra: object) -> None:
        with self._lock:
            self.warnings.append({"node_id": node_id, "kind": kind, "text": text,
                                  "time": time.time(), **extra})

    def _on_emcy_frame(self, node_id: int, can_id: int, data: bytearray, stamp: float) -> None:
        """Notifier thread: any EMCY of 0..8 bytes (short ones zero-padded), classed by
        :attr:`emcy_policy`: warnings are logged and kept, errors stop an enabled cell."""
        frame = decode(bytes(data))
        cls = self.emcy_policy.classify(frame)
        if cls == EmcyClass.RESET:
            return
        sentence = describe_emcy(node_id, frame)
        if cls == EmcyClass.WARNING:
            log.warning("%s: a warning, the run goes on", sentence)
            self._keep_warning(node_id, "emcy", sentence, code=frame.code,
                               register=frame.register,
                               register_bits=list(decode_register(frame.register)),
                               data=frame.data.hex())
            return
        err = EmergencyReceived(
            sentence, node_id=node_id, code=frame.code, register=frame.register,
            data=frame.data, explanation=frame.explanation,
        )
        with self._lock:
            self._emcy.setdefault(node_id, err)
        if self._enabled:
            self._set_fault(err)

    def _on_tpdo(self, index: int, values: TpdoValues, stamp: float) -> None:
        self._answers.offer(index, values, stamp)

    def _on_sync_echo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._answers.echo(timestamp)  # only this master sends SYNC on this bus

    def _on_latch(self, us: int, stamp: float) -> None:
        self._answers.offer(self.n, us, stamp)  # the book's extra slot after the drives

    def _unwrap_latch(self, raw: int) -> int:
        """Latch time ``raw`` (µs, 32-bit wrapping) -> unwrapped µs (cycles in order)."""
        if self._latch_raw is None:
            self._latch_acc = raw
        else:
            delta = (raw - self._latch_raw) & 0xFFFFFFFF
            self._latch_acc += delta - (1 << 32) if delta >= 1 << 31 else delta
        self._latch_raw = raw
        return self._latch_acc

    # -------------------------------------------------------------------- sending
    def _send(self, can_id: int, data: bytes) -> None:
        assert self.network is not None
        try:
            self.network.send_message(can_id, data)
        except (can.CanError, OSError) as exc:
            raise BusError(f"cannot send frame 0x{can_id:03X} on the CAN bus: {exc}") from exc

    def _send_sync(self) -> None:
        if self.sync_counter:
            self._sync_value = self._sync_value % self.sync_counter + 1
            self._send(SYNC_COB_ID, bytes([self._sync_value]))
        else:
            self._send(SYNC_COB_ID, b"")

    def _send_rpdos(self, controlword: int) -> None:
        for d, target in zip(self.drives, self._targets, strict=True):
            assert d.layout is not None
            self._send(d.layout.rpdo_cob_id, d.layout.encode_rpdo(target, controlword))
        if self._master is not None:
            self._master.rpdos_sent()

    # ---------------------------------------------------------------------- cycle
    def request_stop(self, reason: str) -> None:
        """Thread-safe: make :meth:`run` stop at the next cycle with :class:`StopRequested`."""
        with self._lock:
            if self._stop_reason is None:
                self._stop_reason = reason
        self._wake.set()

    def _raise_pending(self) -> None:
        with self._lock:
            fault, reason = self._fault, self._stop_reason
        if fault is not None:
            raise fault
        if reason is not None:
            raise StopRequested(f"stop requested: {reason}")

    def run(
        self,
        setpoints: Callable[[int], np.ndarray],
        n_cycles: int,
        on_sample: Callable[[CycleSample], None],
        rate_hz: float,
        progress: Callable[[int, int], None] | None = None,
    ) -> RunSummary:
        """The SYNC master loop over ``n_cycles`` cycles (see module docstring).

        :raises UnsafeSetpoint: the guard refused ``setpoints(k)`` (it was not sent).
        :raises DriveError: heartbeat lost, EMCY, FAULT, following error, bus error;
            :class:`StopRequested` on Ctrl-C or :meth:`request_stop`. Every drive is
            quick-stopped first.

        While it runs, the process's garbage collector is frozen and disabled and the GIL
        switch interval is :attr:`SWITCH_INTERVAL_S` (:attr:`FREEZE_GC`,
        :mod:`drivers.realtime`); both are restored when it returns or raises.
        """
        if self._rate_hz is None or not self._enabled:
            raise DriveError("the drive cell is not started (call start() first)")
        if abs(rate_hz - self._rate_hz) > 1e-9 * self._rate_hz:
            raise ConfigurationError(
                f"run() at {rate_hz:g} Hz but the drives were configured for {self._rate_hz:g} Hz"
            )
        period = 1.0 / rate_hz
        with realtime_interpreter(self.SWITCH_INTERVAL_S, self.FREEZE_GC), \
                fifo_priority(self.RT_PRIORITY, self._receive_threads()):
            return self._loop(setpoints, n_cycles, on_sample, period, progress)

    def _receive_threads(self) -> list[threading.Thread]:
        notifier = getattr(self.network, "notifier", None)
        readers = getattr(notifier, "_readers", [])  # python-can keeps them there
        return [t for t in readers if isinstance(t, threading.Thread)]

    def _check_alive(self) -> None:
        """:raises MasterStalled: see :meth:`drivers.supervision.MasterWatch.check`."""
        if self._master is not None:
            self._master.check()

    def _command(self, setpoints: Callable[[int], np.ndarray], k: int) -> np.ndarray:
        """Setpoint ``k``: checked by the guard, then written to every RPDO (the drives
        apply it at the next SYNC, transmission type 1). Returns it, (n,) rad.

        :raises MasterStalled: see :meth:`_check_alive`.
        """
        self._check_alive()
        q_cmd = np.array(setpoints(k), dtype=np.float64, ndmin=1)
        self.guard.check(q_cmd)
        self._targets = [d.encoder.target_raw(float(q))
                         for d, q in zip(self.drives, q_cmd, strict=True)]
        self._send_rpdos(Controlword.ENABLE_OPERATION)
        return q_cmd

    def _loop(
        self,
        setpoints: Callable[[int], np.ndarray],
        n_cycles: int,
        on_sample: Callable[[CycleSample], None],
        period: float,
        progress: Callable[[int, int], None] | None,
    ) -> RunSummary:
        # Cycle k: SYNC at its slot; the sample is handed out (and checked) as soon as
        # every drive answered, normally a fraction of the period later; then setpoint
        # k+1 is written. A cycle not complete by EARLY_FRACTION of the period stays
        # open: setpoint k+1 still goes out in time, answers stamped before SYNC k+1 are
        # waited for until LATE_FRACTION past it, and the cycle is handed out then. A
        # drive, adapter or receive thread late by a fraction of the period on a loaded
        # machine so costs no row, and the master holds no lock or GIL meanwhile.
        assert self._watchdog is not None
        n = self.n
        book = self._answers
        jitter: list[float] = []
        lost = invalid = done = 0
        missing = np.zeros(n, dtype=int)
        clipping = np.zeros(n, dtype=int)
        prev_cmd = self.guard.last
        t_first = 0.0
        bus_first: float | None = None
        latch_first: int | None = None
        next_t = time.perf_counter() + period
        handing_out = False  # an exception from in there must not hand out again
        stall = self.master_stall

        def hand_out(c: CycleAnswers) -> None:
            nonlocal done, invalid, missing, clipping, prev_cmd, handing_out
            nonlocal latch_first, bus_first
            got = book.close(c)
            handing_out = True
            q_cmd = c.q_cmd
            assert q_cmd is not None
            t_latch = math.nan
            if self._latch_drive is not None:
                raw = got.pop()
                if raw is not None:
                    us = self._unwrap_latch(int(raw))
                    if latch_first is None:
                        latch_first = us
                    t_latch = (us - latch_first) * 1e-6
            t_bus = math.nan
            if c.bus_t is not None:
                if bus_first is None:
                    bus_first = c.bus_t
                t_bus = c.bus_t - bus_first
            sample = self._sample(c.k, c.t_sync - t_first, q_cmd, got, t_latch, t_bus,
                                  c.any_stale)
            done += 1
            invalid += not sample.valid
            missing = np.where([g is None for g in got], missing + 1, 0)
            clipping = np.where([g is not None and d.clipped(g)
                                 for d, g in zip(self.drives, got, strict=True)],
                                clipping + 1, 0)
            if clipping.any():
                sample = dataclasses.replace(sample, clipped=True)
            on_sample(sample)
            self._check_alive()  # a hook that blocked past the drives' patience ends it
            self._watchdog.check()  # type: ignore[union-attr]
            self._check(sample, prev_cmd, missing)
            self._check_clipping(clipping)
            prev_cmd = q_cmd
            if progress is not None:
                progress(c.k + 1, n_cycles)
            handing_out = False

        def flush(until: float) -> None:
            """Hand out every open cycle, waiting for its answers until ``until``."""
            for c in book.open_cycles():
                book.wait(c, until - time.perf_counter())
                hand_out(c)

        def stop_if_pending() -> None:
            """A fault or stop came in: first the open cycles (_check may find the fault
            in their status words and raise it more precisely), then raise."""
            with self._lock:
                pending = self._fault is not None or self._stop_reason is not None
            if pending:
                flush(0.0)
                self._raise_pending()

        try:
            stop_if_pending()
            q_next: np.ndarray | None = self._command(setpoints, 0) if n_cycles > 0 else None
            next_t = time.perf_counter() + period
            for k in range(n_cycles):
                if stall is not None and (pause := stall(k)) > 0:
                    time.sleep(pause)  # the injected fault: the master is late
                now = time.perf_counter()
                if now < next_t:
                    self._wake.wait(next_t - now)
                elif now - next_t >= period:
                    skipped = int((now - next_t) // period)
                    lost += skipped
                    next_t += skipped * period
                stop_if_pending()
                cycle, late = book.open(k)
                t_sync = time.perf_counter()
                self._send_sync()
                self._master.tick(t_sync)  # type: ignore[union-attr]
                self._health.poll(t_sync)  # type: ignore[union-attr]
                jitter.append(t_sync - next_t)
                if k == 0:
                    t_first = t_sync
                cycle.q_cmd, cycle.t_sync = q_next, t_sync
                q_next = None
                if late is not None:
                    book.wait(late, t_sync + self.LATE_FRACTION * period - time.perf_counter())
                    hand_out(late)
                if book.wait(cycle, t_sync + self.EARLY_FRACTION * period - time.perf_counter()):
                    hand_out(cycle)
                next_t += period
                if k + 1 < n_cycles:
                    q_next = self._command(setpoints, k + 1)
            # the last cycle: as if a next SYNC had gone out at its slot
            flush(next_t + self.LATE_FRACTION * period)
            # the loop ends, and with it the master heartbeat: stop the drives now, in order,
            # before their consumer heartbeat runs out
            self.quick_stop_all(fault=False)
            self._let_ramps_finish()
        except BaseException as exc:
            # Ctrl-C or a stop outside the hand-out: the open cycles' answers are kept too
            if isinstance(exc, KeyboardInterrupt | StopRequested) and not handing_out:
                try:
                    flush(next_t)
                except Exception as late_exc:  # stopping anyway: the first cause is raised
                    log.error("the last cycle could not be handed out: %s", late_exc)
            book.close_all()
            if isinstance(exc, KeyboardInterrupt):
                self.quick_stop_all()
                raise StopRequested("stopped by Ctrl-C") from exc
            # a refused setpoint never reached the bus: stop by SDO, not by the RPDO stream
            self.quick_stop_all(by_rpdo=not isinstance(exc, UnsafeSetpoint))
            raise
        j = np.asarray(jitter) if jitter else np.zeros(1)
        return RunSummary(done, lost, invalid, float(j.mean()), float(j.std()),
                          float(np.abs(j).max()))

    def _sample(self, k: int, t: float, q_cmd: np.ndarray, got: list[TpdoValues | None],
                t_latch: float = math.nan, t_bus: float = math.nan,
                stale: bool = False) -> CycleSample:
        n = self.n
        q = np.full(n, np.nan)
        enc = np.zeros(n, dtype=np.int64)
        cur = np.full(n, np.nan)
        tau = np.full(n, np.nan)
        status = np.zeros(n, dtype=np.uint16)
        for i, (d, v) in enumerate(zip(self.drives, got, strict=True)):
            if v is None:
                enc[i], status[i] = d.encoder.last or 0, d.statusword or 0
            else:
                enc[i], q[i], cur[i], tau[i] = d.convert(v)
                status[i] = v.statusword
        for a in (q, enc, cur, tau, status):
            a.setflags(write=False)
        qc = q_cmd.copy()
        qc.setflags(write=False)
        valid = all(v is not None for v in got) and not stale
        return CycleSample(k, t, qc, q, enc, cur, tau, status, valid, t_latch, t_bus, stale)

    def _check(self, s: CycleSample, prev_cmd: np.ndarray | None, missing: np.ndarray) -> None:
        """After a sample was handed out: FAULT, pending faults, following error."""
        for i, d in enumerate(self.drives):
            if np.isnan(s.q[i]):
                continue
            state = state_from_statusword(int(s.status[i]))
            if state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                with self._lock:
                    emcy = self._emcy.get(d.node_id)
                why = f" after EMCY 0x{emcy.code:04X} ({emcy.explanation})" if emcy else ""
                raise DriveFaulted(
                    f"drive {d.node_id} ({d.joint.name}) is in {state.name}{why}",
                    node_id=d.node_id, statusword=int(s.status[i]),
                ) from emcy
        self._raise_pending()
        for i, d in enumerate(self.drives):
            state = state_from_statusword(int(s.status[i]))
            if not np.isnan(s.q[i]) and state != State.OPERATION_ENABLED:
                raise DriveError(f"drive {d.node_id} ({d.joint.name}) left OPERATION_ENABLED "
                                 f"(statusword 0x{int(s.status[i]):04X}: {state.name})",
                                 node_id=d.node_id)
        for i, d in enumerate(self.drives):
            if np.isnan(s.q[i]):
                if missing[i] >= self.MAX_MISSING_CYCLES:
                    raise DriveError(f"drive {d.node_id} ({d.joint.name}) sent no TPDO for "
                                     f"{missing[i]} cycles", node_id=d.node_id)
                continue
            prev = None if prev_cmd is None else float(prev_cmd[i])
            err = d.following_error(float(s.q[i]), float(s.q_cmd[i]), prev, int(s.status[i]))
            if err is not None:
                raise err

    def _check_clipping(self, clipping: np.ndarray) -> None:
        for i, d in enumerate(self.drives):
            if clipping[i] > self.MAX_CLIPPED_CYCLES:
                what = "torque" if d.layout and d.layout.torque_source == "torque" else "current"
                raise TorqueClipped(
                    f"drive {d.node_id} ({d.joint.name}): its {what} reading sat at the "
                    f"clipping limit ({d.clip_raw / 10:g} % of rated) for {clipping[i]} "
                    "cycles; the torques would be false",
                    node_id=d.node_id, cycles=int(clipping[i]))

    # ----------------------------------------------------------------- stopping
    def quick_stop_all(self, *, by_rpdo: bool = True, fault: bool = True) -> None:
        """Quick stop EVERY drive: RPDO with controlword 0x02 (last target kept) + SYNC, then
        0x6040 = 0x02 by SDO (``by_rpdo=False``: SDO only). ``fault=False`` is the orderly
        stop at the end of a run (logged at INFO, not as a warning).

        Never raises; failures are logged (a lost drive cannot be reached anyway).
        """
        if self.network is None or not self._enabled:
            return
        self._enabled = False
        try:
            if by_rpdo and all(d.layout is not None for d in self.drives) and self._targets:
                self._send_rpdos(Controlword.QUICK_STOP)
                self._send_sync()
        except DriveError as exc:
            log.error("quick stop by RPDO failed: %s", exc)
        for d in self.drives:
            try:
                d.quick_stop()
            except DriveError as exc:
                log.error("quick stop of drive %d by SDO failed: %s", d.node_id, exc)
        log.log(logging.WARNING if fault else logging.INFO, "all drives quick-stopped")

    def shutdown(self) -> None:
        """Idempotent: quick stop if enabled, disable voltage, NMT pre-operational, close."""
        if self._closed:
            return
        self._closed = True
        network = self.network
        try:
            if network is not None:
                self.quick_stop_all(fault=False)
                self._let_ramps_finish()
                for d in self.drives:
                    try:
                        if self._master is not None:  # still here until released
                            self._master.tick()
                        d.disable()
                        sub = self._consumer_subs.pop(d.node_id, None)
                        if sub is not None:  # leaving on purpose: no heartbeat error
                            release_consumer(d, sub)
                        d.node.nmt.state = "PRE-OPERATIONAL"
                    except (DriveError, can.CanError, OSError) as exc:
                        log.warning("drive %d: disabling failed: %s", d.node_id, exc)
        finally:
            if self._watchdog is not None:
                self._watchdog.close()
            if network is not None:
                try:
                    network.disconnect()
                except (can.CanError, OSError) as exc:
                    log.warning("closing the CAN bus failed: %s", exc)
            self.network = None
            self._rate_hz = None
            self._stop_candump()

    def _let_ramps_finish(self) -> None:
        """Keep SYNC, the quick-stop RPDOs and the master heartbeat going until every drive's
        stop is done by its own word (:func:`drivers.supervision.stop_settled`: left QUICK
        STOP ACTIVE, or "target reached" in it), at most :attr:`QUICK_STOP_TIMEOUT_S`:
        disabling voltage earlier would cut the ramp."""
        if self._rate_hz is None or self._ramps_done:
            return
        period = 1.0 / self._rate_hz
        pace = threading.Event()  # never set: only paces the SYNC frames
        t0 = time.perf_counter()
        deadline = t0 + self.QUICK_STOP_TIMEOUT_S
        rpdo = all(d.layout is not None for d in self.drives) and bool(self._targets)
        while time.perf_counter() < deadline:
            if all(stop_settled(d.statusword) for d in self.drives):
                self._ramps_done = True
                log.info("every drive stopped after %.3f s", time.perf_counter() - t0)
                return
            try:
                if rpdo:
                    self._send_rpdos(Controlword.QUICK_STOP)
                self._send_sync()
                if self._master is not None:
                    self._master.tick()
            except DriveError as exc:
                log.error("cannot pace the quick stop with SYNC: %s", exc)
                return
            pace.wait(period)
        self._ramps_done = True
        stuck = [d.node_id for d in self.drives if not stop_settled(d.statusword)]
        log.warning("drives %s did not report their stop done after %g s; disabling them "
                    "anyway", stuck, self.QUICK_STOP_TIMEOUT_S)

    def _stop_candump(self) -> None:
        if self._candump is not None:
            self._candump.stop()
