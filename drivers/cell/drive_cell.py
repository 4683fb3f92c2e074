"""The n CiA 402 drives of one robot on one CAN bus: :class:`DriveCell`.

:class:`DriveCell` opens the bus, boots and configures every drive in cyclic synchronous
position mode (:meth:`DriveCell.connect`, :meth:`DriveCell.start`; the steps are in
:mod:`drivers.cell.bringup`).

It owns its SYNC master loop (:attr:`DriveCell.loop`, a :class:`drivers.cycle.loop.SyncLoop`;
:meth:`DriveCell.run` runs it), takes the notifier side's frames (EMCY, TPDOs, SYNC echoes)
into the loop's answer book and its fault inbox, and stops every drive on a fault and at the
end (:meth:`DriveCell.quick_stop_all`, :meth:`DriveCell.shutdown`; :mod:`drivers.cell.stopping`).

Where the rest is: the samples, :mod:`drivers.cycle.sample` (:class:`CycleSample`,
:class:`RunSummary`, both importable from here too); which SYNC a TPDO answers,
:mod:`drivers.cycle.answers`; the checks of each sample, :mod:`drivers.cycle.checks`; the master's
heartbeat and the drives' side of supervision, :mod:`drivers.cell.supervision`; error frames and
bus state, :mod:`drivers.bus.health`; identity and DCF, :mod:`drivers.drive.commissioning`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from types import TracebackType

import can
import numpy as np

from drivers.bus import open_bus
from drivers.bus.candump import CandumpListener, LoggedNetwork
from drivers.bus.health import BusHealth
from drivers.cell.bringup import (
    answer_rank,
    commission_drives,
    echo_capable,
    latch_drive_of,
    stamp_mode_of,
    wait_for_boot,
)
from drivers.cell.heartbeat import HeartbeatWatchdog
from drivers.cell.stopping import disable_drives, pace_stop_ramps, quick_stop_drives
from drivers.cell.supervision import (
    EmcyClass,
    EmcyPolicy,
    MasterWatch,
    SupervisionSpec,
    decode_register,
    describe_emcy,
)
from drivers.cycle.answers import StampMode
from drivers.cycle.frames import MasterFrames
from drivers.cycle.guard import SetpointGuard
from drivers.cycle.inbox import FaultInbox
from drivers.cycle.loop import SYNC_COB_ID, SyncLoop
from drivers.cycle.parts import CellParts
from drivers.cycle.producer import SyncProducer, check_echo
from drivers.cycle.sample import CycleSample, RunSummary
from drivers.drive.cia402 import Cia402Drive, Controlword
from drivers.drive.emcy import decode
from drivers.drive.pdo import TpdoValues, has_latch_time
from drivers.errors import (
    ConfigurationError,
    DriveError,
    EmergencyReceived,
)
from drivers.realtime.cpu_latency import check_permitted as check_latency_permitted
from drivers.realtime.rtprio import check_permitted
from drivers.spec import BusSpec, JointSpec

__all__ = ["SYNC_COB_ID", "CycleSample", "DriveCell", "RunSummary"]

log = logging.getLogger(__name__)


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
        stop, the EMCY policy (:mod:`drivers.cell.supervision`; default :class:`SupervisionSpec`).
    :param sync_producer: ``"loop"`` (default: :meth:`run` sends each SYNC) or ``"bus"`` (the
        bus's periodic sender does, :meth:`run` follows the echoes; refused with
        :class:`ConfigurationError` on a bus that does not echo; :mod:`drivers.cycle.echo_loop`).

    Drive warnings (EMCY classed as warnings, what a drive cannot supervise) are kept in
    :attr:`warnings`, one dict each, for the session's metadata. The loop's own settings
    (``EARLY_FRACTION``, ``MAX_MISSING_CYCLES``, ``RT_PRIORITY``, ...) are class attributes
    of :class:`drivers.cycle.loop.SyncLoop`, set per cell on :attr:`loop`.
    """

    HEARTBEAT_TIMEOUT_S: float = 0.2  #: a drive silent longer than this is lost
    STATE_TIMEOUT_S: float = 1.0  #: each CiA 402 transition must complete within this
    BOOT_TIMEOUT_S: float = 0.5  #: wait for boot-up after NMT reset communication
    SDO_TIMEOUT_S: float = 0.3  #: SDO response timeout
    #: A TPDO stamped earlier than the newest SYNC by less than this (s) is attributed by
    #: its stamp; stamps further off are taken as not wall-clock (device clocks) and fall
    #: back to arrival order (see :mod:`drivers.cycle.answers`).
    STAMP_PLAUSIBLE_S: float = 10.0
    #: ARRIVAL stamps (slcan): no answer arrives later than this many periods after its
    #: SYNC; an answer later than that would be filed to a newer cycle. Generous: after a
    #: lost answer, frames stay ambiguous (rows invalid) until it has expired
    ARRIVAL_LATENCY_PERIODS: float = 3.0
    NOTIFIER_CYCLE_S: float = 0.1  #: canopen notifier poll (bounds shutdown time)
    QUICK_STOP_TIMEOUT_S: float = 2.0  #: shutdown waits this long for the quick-stop ramps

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
        sync_producer: str | SyncProducer = SyncProducer.LOOP,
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
        self._warnings_lock = threading.Lock()
        self._master: MasterWatch | None = None  # drivers.cell.supervision
        self._consumer_subs: dict[int, int] = {}  # node id -> 0x1016 sub-index written
        self._health: BusHealth | None = None
        self.eds = Path(eds)
        self.guard = guard
        self.heartbeat_period_ms = int(heartbeat_period_ms)
        self.candump_path = None if candump is None else Path(candump)
        self.network: LoggedNetwork | None = None
        self.drives: list[Cia402Drive] = []
        self._watchdog: HeartbeatWatchdog | None = None
        self._candump: CandumpListener | None = None
        self._rate_hz: float | None = None
        self._enabled = False
        self._closed = False
        #: faults and stop requests from other threads (:mod:`drivers.cycle.inbox`)
        self.inbox = FaultInbox()
        #: the SYNC and RPDO frames, of the loop and of the stop path (:mod:`drivers.cycle.frames`)
        self.frames = MasterFrames(sync_counter)
        #: who sends the SYNC frames (:mod:`drivers.cycle.producer`)
        self.sync_producer = SyncProducer.parse(sync_producer)
        echo = self.sync_producer == SyncProducer.BUS
        self._stamp_mode = stamp_mode_of(bus, echo=echo)
        if echo:  # before any frame: the loop could not follow the SYNCs
            check_echo(self.sync_producer, self._stamp_mode, bus, echo_capable(bus))
        self._ramps_done = False
        #: the cell's SYNC master loop (:mod:`drivers.cycle.loop`); started by :meth:`start`
        self.loop = SyncLoop(len(self.joints), guard, self.frames, self.inbox,
                             stamp_mode=self._stamp_mode, sync_producer=self.sync_producer,
                             stamp_plausible_s=self.STAMP_PLAUSIBLE_S)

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

    #: how TPDOs are filed on a bus (:func:`drivers.cell.bringup.stamp_mode_of`)
    _mode_of = staticmethod(stamp_mode_of)

    @property
    def stamp_mode(self) -> StampMode:
        """How this cell files TPDOs to SYNC cycles (:class:`drivers.cycle.answers.StampMode`)."""
        return self._stamp_mode

    @property
    def sync_counter(self) -> int:
        """0: SYNC without data; else the SYNC counter's overflow value."""
        return self.frames.sync_counter

    @property
    def ambiguous_answers(self) -> int:
        """Answers of the last run that could belong to two cycles (used in neither)."""
        return self.loop.book.ambiguous

    def adapter_clock(self) -> dict[str, float] | None:
        """The adapter clock's offset and drift against the host's, from the SYNC echoes
        of the last run (:meth:`AnswerBook.adapter_clock`); None without echoes."""
        return self.loop.book.adapter_clock()

    @property
    def held_setpoints(self) -> int:
        """SYNCs of the last run at which some drive held its previous setpoint."""
        return self.loop.held_setpoints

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
        self._health = BusHealth(bus, self.inbox.set_fault,
                                 f"the CAN bus ({spec.interface} {spec.channel!r})")
        network.listeners.append(self._health)  # type: ignore[arg-type]
        if self._candump is not None:
            self._candump.skip_echoes = self._stamp_mode == StampMode.BUS
            if self.sync_producer == SyncProducer.BUS:  # its SYNCs pass no send of ours
                self._candump.echoed_ids = frozenset({SYNC_COB_ID})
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
            [d.node for d in self.drives], self.inbox.set_fault, self.HEARTBEAT_TIMEOUT_S
        )
        self.frames.attach(network, self.drives)
        wait_for_boot(self.drives, self._watchdog, self._health, self.bus_spec,
                      self.BOOT_TIMEOUT_S)
        self.inbox.raise_pending()  # bus-off / error-passive seen while booting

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
        check_permitted(self.loop.RT_PRIORITY)
        check_latency_permitted(self.loop.CPU_LATENCY_US)
        self.connect()
        assert self.network is not None and self._watchdog is not None
        assert self._health is not None
        # the cell's clock: the first drive that can send its latch time sends it (TPDO2)
        latch = latch_drive_of(self.drives)
        self._ramps_done = False
        try:
            commission_drives(
                self.drives, period, heartbeat_period_ms=self.heartbeat_period_ms,
                sync_counter=self.sync_counter, latch_drive=latch,
                supervision=self.supervision, consumer_subs=self._consumer_subs,
                keep_warning=self._keep_warning)
            self._master = master = MasterWatch(
                self.frames.send, self.supervision, period,
                heartbeat_watched=bool(self._consumer_subs),
                rpdo_watched=any(d.writable(0x1400, 5) for d in self.drives))
            self.frames.rpdos_sent = master.rpdos_sent
            self.loop.bind(  # a fresh answer book: nothing left open
                CellParts(self.drives, self.network, self._watchdog, master, self._health,
                          quick_stop=self.quick_stop_all, finish_ramps=self._let_ramps_finish),
                period, latch, answer_rank(self.drives, latch),
                self.ARRIVAL_LATENCY_PERIODS * period)
            for i, d in enumerate(self.drives):  # PRE-OPERATIONAL still: no TPDO yet
                d.tpdo_listener = partial(self._on_tpdo, i)
                if i == latch:
                    d.latch_listener = self._on_latch
            for d in self.drives:
                d.node.nmt.state = "OPERATIONAL"
            self._watchdog.arm()
            self.inbox.clear_faults()
            q0 = np.zeros(self.n)
            targets = []
            for i, d in enumerate(self.drives):
                raw, q0[i] = d.hold_position()
                targets.append(raw)
            self.frames.targets = targets
            self._enabled = True
            for d in self.drives:
                d.enable_operation()
            self.guard.reset(q0)
            self._rate_hz = float(rate_hz)
            self.inbox.raise_pending()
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

    # ----------------------------------------------------------------------- run
    def run(
        self,
        setpoints: Callable[[int], np.ndarray],
        n_cycles: int,
        on_sample: Callable[[CycleSample], None],
        rate_hz: float,
        progress: Callable[[int, int], None] | None = None,
    ) -> RunSummary:
        """The SYNC master loop over ``n_cycles`` cycles at ``rate_hz``
        (:meth:`drivers.cycle.loop.SyncLoop.run`): ``setpoints(k)`` (n,) rad is checked and
        sent one cycle ahead, ``on_sample`` gets each cycle's :class:`CycleSample`.

        :raises DriveError: not started, or any fault of the run (every drive is
            quick-stopped first); :class:`ConfigurationError`: another rate than
            :meth:`start`'s.
        """
        if self._rate_hz is None or not self._enabled:
            raise DriveError("the drive cell is not started (call start() first)")
        if abs(rate_hz - self._rate_hz) > 1e-9 * self._rate_hz:
            raise ConfigurationError(
                f"run() at {rate_hz:g} Hz but the drives were configured for {self._rate_hz:g} Hz"
            )
        return self.loop.run(setpoints, n_cycles, on_sample, 1.0 / rate_hz, progress)

    def request_stop(self, reason: str) -> None:
        """Thread-safe: make :meth:`run` stop at the next cycle with :class:`StopRequested`."""
        self.inbox.request_stop(reason)

    # ------------------------------------------------------------- notifier side
    def _keep_warning(self, node_id: int, kind: str, text: str, **extra: object) -> None:
        with self._warnings_lock:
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
        self.inbox.note_emcy(node_id, err)
        if self._enabled:
            self.inbox.set_fault(err)

    def _on_tpdo(self, index: int, values: TpdoValues, stamp: float) -> None:
        self.loop.book.offer(index, values, stamp)

    def _on_sync_echo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.loop.book.echo(timestamp)  # only this master sends SYNC on this bus

    def _on_latch(self, us: int, stamp: float) -> None:
        self.loop.book.offer(self.n, us, stamp)  # the book's extra slot after the drives

    # ----------------------------------------------------------------- stopping
    def quick_stop_all(self, *, by_rpdo: bool = True, fault: bool = True) -> None:
        """Quick stop EVERY drive: RPDO with controlword 0x02 (last target kept) + SYNC, then
        0x6040 = 0x02 by SDO (``by_rpdo=False``: SDO only). ``fault=False`` is the orderly
        stop at the end of a run (logged at INFO, not as a warning).

        Never raises; failures are logged (a lost drive cannot be reached anyway;
        :func:`drivers.cell.stopping.quick_stop_drives`).
        """
        if self.network is None or not self._enabled:
            return
        self._enabled = False
        rpdo = (by_rpdo and all(d.layout is not None for d in self.drives)
                and bool(self.frames.targets))
        quick_stop_drives(self.drives, self._stop_frames if rpdo else None, fault=fault)

    def _stop_frames(self) -> None:
        """Quick-stop RPDOs (the last targets kept) and a SYNC that applies them."""
        self.frames.rpdos(Controlword.QUICK_STOP)
        self.frames.sync()

    def shutdown(self) -> None:
        """Idempotent: quick stop if enabled, disable voltage, NMT pre-operational, close."""
        if self._closed:
            return
        self._closed = True
        network = self.network
        try:
            self.loop.stop_periodic_sync()  # a loop hung in a hook: no SYNC from the bus
            if network is not None:
                self.quick_stop_all(fault=False)
                self._let_ramps_finish()
                disable_drives(self.drives, None if self._master is None else self._master.tick,
                               self._consumer_subs)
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
        stop is done by its own word (:func:`drivers.cell.stopping.pace_stop_ramps`), at most
        :attr:`QUICK_STOP_TIMEOUT_S`: disabling voltage earlier would cut the ramp."""
        if self._rate_hz is None or self._ramps_done:
            return
        rpdo = all(d.layout is not None for d in self.drives) and bool(self.frames.targets)

        def pace() -> None:
            if rpdo:
                self.frames.rpdos(Controlword.QUICK_STOP)
            self.frames.sync()
            if self._master is not None:
                self._master.tick()

        self._ramps_done = pace_stop_ramps(self.drives, 1.0 / self._rate_hz,
                                           self.QUICK_STOP_TIMEOUT_S, pace)

    def _stop_candump(self) -> None:
        if self._candump is not None:
            self._candump.stop()
