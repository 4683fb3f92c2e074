"""The SYNC master loop of :class:`drivers.cell.DriveCell`: :class:`SyncMaster`.

For cycle k: the setpoint is checked by the :class:`~drivers.guard.SetpointGuard` and written
to every RPDO (target + controlword 0x0F) one cycle ahead, SYNC goes out at the cycle's slot
(and with it the master heartbeat, :class:`drivers.supervision.MasterWatch`; with
``sync_producer = "bus"`` the bus sends the SYNC and the loop follows its echoes instead,
:mod:`drivers.sync_echo_loop`, which leaves the bus to canopen's notifier thread), and the TPDOs
that answer it, filed by :class:`drivers.answers.AnswerBook`, become one
:class:`~drivers.cycle_sample.CycleSample` (:func:`drivers.cycle_sample.assemble_sample`),
handed out as soon as every drive answered; answers sent before the next SYNC still count
when they arrive a little after it (:attr:`SyncMaster.EARLY_FRACTION`,
:attr:`SyncMaster.LATE_FRACTION`), both counted from when the SYNC's send returned: a
send held up (the interpreter lock, a slowed CPU) leaves the SYNC late, and the next one,
due at once then, must not go out before its answers are in, or they would be on the wire
after it and be filed to it. Each sample handed out is checked
(:mod:`drivers.cycle_checks`); any fault ends in a quick stop of every drive
(:mod:`drivers.stopping`) and the matching :class:`~drivers.errors.DriveError`, after the
samples received so far were handed out. During the cycles the loop thread itself reads
the bus whenever it waits (:mod:`drivers.loop_receive`, :attr:`SyncMaster.RECEIVE_IN_LOOP`):
no receive thread competes with it for the interpreter lock; canopen's notifier thread
reads it again for the controlled stop at the end. ``on_sample`` runs in the caller's
thread.

:class:`SyncMaster` is a base class of :class:`drivers.cell.DriveCell` and works on its
state (declared below for the type checker); it is not used on its own.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, NoReturn

import can
import numpy as np

from drivers.answers import AnswerBook, CycleAnswers, StampMode
from drivers.bushealth import BusHealth
from drivers.cia402 import Cia402Drive, Controlword
from drivers.cpu_latency import cpu_latency
from drivers.cycle_checks import check_clipping, check_sample, drive_faulted
from drivers.cycle_handout import HandOut
from drivers.cycle_sample import CycleSample, LatchClock, RunSummary
from drivers.errors import (
    BusError,
    ConfigurationError,
    DriveError,
    DriveFaulted,
    EmergencyReceived,
    StopRequested,
    UnsafeSetpoint,
)
from drivers.guard import SetpointGuard
from drivers.heartbeat import HeartbeatWatchdog
from drivers.interfaces.candump import LoggedNetwork
from drivers.loop_receive import LoopReceiver
from drivers.realtime import quiet_windows, realtime_interpreter
from drivers.rtprio import fifo_priority
from drivers.supervision import MasterWatch
from drivers.sync_echo_loop import EchoLockedLoop
from drivers.sync_producer import SYNC_COB_ID, SyncProducer

__all__ = ["SYNC_COB_ID", "SyncMaster"]

log = logging.getLogger(__name__)

class SyncMaster(EchoLockedLoop):
    """The cycle loop, the frames it sends, and how a run is stopped from outside
    (:meth:`request_stop`); see the module docstring."""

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
    #: GIL switch interval (s) while :meth:`run` runs (None: the interpreter's, 5 ms): a
    #: thread woken by a TPDO or the cycle timer then waits at most this long for the GIL.
    SWITCH_INTERVAL_S: float | None = 0.001
    #: freeze and disable the garbage collector while :meth:`run` runs (a full collection
    #: pauses every thread for tens of ms); see :mod:`drivers.realtime`.
    FREEZE_GC: bool = True
    #: SCHED_FIFO priority of the loop and the receive thread while :meth:`run` runs (0:
    #: unchanged; :mod:`drivers.rtprio`); checked by :meth:`start` before enabling
    RT_PRIORITY: int = 0
    #: the most any CPU may take to wake while :meth:`run` runs (us; None: no request;
    #: :mod:`drivers.cpu_latency`); checked by :meth:`start` before enabling
    CPU_LATENCY_US: int | None = None
    #: the loop thread reads the bus itself during the cycles instead of canopen's notifier
    #: thread (:mod:`drivers.loop_receive`: no interpreter-lock hand-offs on every frame sent).
    #: Not on a bus whose stamps are arrival times (slcan): there a frame's stamp is when it
    #: was read, and only a thread that always waits on the bus reads it on arrival
    RECEIVE_IN_LOOP: bool = True

    if TYPE_CHECKING:  # DriveCell's state and methods the loop works with
        drives: list[Cia402Drive]
        guard: SetpointGuard
        network: LoggedNetwork | None
        sync_counter: int
        sync_producer: SyncProducer
        master_stall: Callable[[int], float] | None
        _answers: AnswerBook
        _stamp_mode: StampMode
        _watchdog: HeartbeatWatchdog | None
        _master: MasterWatch | None
        _health: BusHealth | None
        _latch_drive: int | None
        _latch_clock: LatchClock
        _lock: threading.Lock
        _wake: threading.Event
        _fault: DriveError | None
        _stop_reason: str | None
        _emcy: dict[int, EmergencyReceived]
        _rate_hz: float | None
        _enabled: bool
        _targets: list[int]
        _offsets: list[int]
        _voffsets: list[int]
        torque_offsets: np.ndarray | None
        velocity_offsets: np.ndarray | None
        _sync_value: int

        @property
        def n(self) -> int: ...

        def quick_stop_all(self, *, by_rpdo: bool = True, fault: bool = True) -> None: ...

        def _let_ramps_finish(self) -> None: ...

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
        # the torque offset (feed-forward) of the last setpoint; a layout without 0x60B2
        # packs the 6 bytes of before and ignores it
        for d, target, offset in zip(self.drives, self._targets, self._offsets, strict=True):
            assert d.layout is not None
            self._send(d.layout.rpdo_cob_id, d.layout.encode_rpdo(target, controlword, offset))
        # the velocity offset (RPDO2, where a drive maps 0x60B1): 0 in a quick stop, whose
        # ramp is the drive's own and must not be pushed along
        moving = controlword == Controlword.ENABLE_OPERATION
        for d, v in zip(self.drives, self._voffsets, strict=True):
            assert d.layout is not None
            if d.layout.velocity_offset is not None:
                self._send(d.layout.rpdo2_cob_id, d.layout.encode_rpdo2(v if moving else 0))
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

    def _pending(self) -> bool:
        """A fault or a stop request came in (from any thread)."""
        with self._lock:
            return self._fault is not None or self._stop_reason is not None

    def _stop_if_pending(self, flush: Callable[[float], None]) -> None:
        """A fault or stop came in (from any thread): first the open cycles are handed out
        (``flush(0.0)``: their checks may find the fault in the status words and raise it
        more precisely), then it is raised."""
        if self._pending():
            flush(0.0)
            self._raise_pending()

    @staticmethod
    def _keep_open_cycles(exc: BaseException, hand_out: HandOut,
                          flush: Callable[[float], None], until: float) -> None:
        """Ctrl-C or a stop outside the hand-out ended a loop: the open cycles' answers are
        kept too (``flush(until)``); a failure there is logged, ``exc`` stays the cause."""
        if isinstance(exc, KeyboardInterrupt | StopRequested) and not hand_out.active:
            try:
                flush(until)
            except Exception as late_exc:  # stopping anyway: the first cause is raised
                log.error("the last cycle could not be handed out: %s", late_exc)

    def _stop_all_and_raise(self, exc: BaseException) -> NoReturn:
        """The end of every run that did not complete: every drive quick-stopped, then
        ``exc`` raised (Ctrl-C as :class:`StopRequested`). A refused setpoint never reached
        the bus: the stop then goes by SDO, not by the RPDO stream."""
        if isinstance(exc, KeyboardInterrupt):
            self.quick_stop_all()
            raise StopRequested("stopped by Ctrl-C") from exc
        self.quick_stop_all(by_rpdo=not isinstance(exc, UnsafeSetpoint))
        if isinstance(exc, EmergencyReceived):
            fault = self._fault_behind(exc)
            if fault is not None:
                raise fault from exc
        raise exc

    def _fault_behind(self, emcy: EmergencyReceived) -> DriveFaulted | None:
        """After the stop: the FAULT the drive that sent ``emcy`` went to, if it did.

        A drive that faults sends its EMCY first and shows FAULT in the statusword of the
        next TPDO; which of the two ends the run would otherwise depend on how the frames
        fell on the cycles (both are handled the moment they are filed). So the drive's
        statusword is read once by SDO, after every drive was told to stop: a drive in
        FAULT makes the run end as :class:`DriveFaulted` naming the EMCY, as when the
        TPDO came first."""
        drive = next((d for d in self.drives if d.node_id == emcy.node_id), None)
        if drive is None:
            return None
        try:
            statusword = drive.read_statusword()
        except DriveError as exc:  # SdoError, a lost drive: the EMCY stays the reason
            log.warning("drive %s: statusword not readable after its EMCY: %s",
                        emcy.node_id, exc)
            return None
        return drive_faulted(drive, statusword, emcy)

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
        :mod:`drivers.realtime`), the threads are under SCHED_FIFO (:attr:`RT_PRIORITY`) and
        the CPUs kept awake (:attr:`CPU_LATENCY_US`); all is restored when it returns or
        raises.
        """
        if self._rate_hz is None or not self._enabled:
            raise DriveError("the drive cell is not started (call start() first)")
        if abs(rate_hz - self._rate_hz) > 1e-9 * self._rate_hz:
            raise ConfigurationError(
                f"run() at {rate_hz:g} Hz but the drives were configured for {self._rate_hz:g} Hz"
            )
        period = 1.0 / rate_hz
        with realtime_interpreter(self.SWITCH_INTERVAL_S, self.FREEZE_GC), \
                cpu_latency(self.CPU_LATENCY_US), \
                fifo_priority(self.RT_PRIORITY, self._receive_threads()):
            if self.sync_producer == SyncProducer.BUS:  # drivers.sync_echo_loop
                return self._echo_loop(setpoints, n_cycles, on_sample, period, progress)
            with quiet_windows.offers():  # its waits for the next slot: drivers.realtime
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
        apply it at the next SYNC, transmission type 1), with row ``k`` of
        :attr:`torque_offsets` where the RPDOs carry 0x60B2. Returns it, (n,) rad.

        :raises MasterStalled: see :meth:`_check_alive`.
        """
        self._check_alive()
        q_cmd = np.array(setpoints(k), dtype=np.float64, ndmin=1)
        self.guard.check(q_cmd)
        self._targets = [d.encoder.target_raw(float(q))
                         for d, q in zip(self.drives, q_cmd, strict=True)]
        table = self.torque_offsets
        if table is not None:  # planned with the setpoints (daq.feedforward): a row look-up
            self._offsets = [int(v) for v in table[min(k, len(table) - 1)]]
        table = self.velocity_offsets
        if table is not None:
            self._voffsets = [int(v) for v in table[min(k, len(table) - 1)]]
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
        # machine so costs no row, and the master holds no lock or GIL meanwhile. Both
        # waits count from when the SYNC's send returned: after a send held up, the next
        # SYNC is due at once, and must not go out into the answers to this one.
        assert self._watchdog is not None
        book = self._answers
        jitter: list[float] = []
        skips: list[int] = []
        lost = 0
        next_t = time.perf_counter() + period
        stall = self.master_stall
        rx = (LoopReceiver(self.network, self._wake)
              if self.RECEIVE_IN_LOOP and self._stamp_mode != StampMode.ARRIVAL else None)

        def wait_until(until: float) -> None:
            """Until the next slot (or a stop / fault from another thread); the wait is
            offered to the background threads (:data:`drivers.realtime.quiet_windows`)."""
            quiet_windows.open(until)
            try:
                if rx is not None and rx.active:
                    rx.wait(until)
                else:
                    self._wake.wait(max(0.0, until - time.perf_counter()))
            finally:
                quiet_windows.close()

        def wait_for(c: CycleAnswers, until: float) -> bool:
            """Until every drive answered cycle ``c`` (True) or ``until``."""
            if rx is not None and rx.active:
                return rx.wait(until, lambda: c.complete)
            return book.wait(c, until - time.perf_counter())

        hand_out = HandOut(book, self.drives, self._latch_drive, self._latch_clock, on_sample,
                           self._check_handed_out, self.guard.last, progress, n_cycles)

        def flush(until: float) -> None:
            """Hand out every open cycle, waiting for its answers until ``until``."""
            for c in book.open_cycles():
                wait_for(c, until)
                hand_out(c)

        try:
            if rx is not None:
                rx.__enter__()
            self._stop_if_pending(flush)
            q_next: np.ndarray | None = self._command(setpoints, 0) if n_cycles > 0 else None
            next_t = time.perf_counter() + period
            for k in range(n_cycles):
                if stall is not None and (pause := stall(k)) > 0:
                    time.sleep(pause)  # the injected fault: the master is late
                now = time.perf_counter()
                if now < next_t:
                    wait_until(next_t)
                elif now - next_t >= period:
                    skipped = int((now - next_t) // period)
                    lost += skipped
                    skips.append(k)
                    next_t += skipped * period
                self._stop_if_pending(flush)
                cycle, late = book.open(k)
                t_sync = time.perf_counter()
                self._send_sync()
                t_sent = time.perf_counter()
                self._master.tick(t_sync)  # type: ignore[union-attr]
                self._health.poll(t_sync)  # type: ignore[union-attr]
                jitter.append(t_sync - next_t)
                if k == 0:
                    hand_out.t_first = t_sync
                cycle.q_cmd, cycle.t_sync = q_next, t_sync
                q_next = None
                # the answers are due after the SYNC left (a send can be held up too)
                if late is not None:
                    wait_for(late, t_sent + self.LATE_FRACTION * period)
                    hand_out(late)
                if wait_for(cycle, t_sent + self.EARLY_FRACTION * period):
                    hand_out(cycle)
                next_t += period
                if k + 1 < n_cycles:
                    q_next = self._command(setpoints, k + 1)
            # the last cycle: as if a next SYNC had gone out at its slot
            flush(next_t + self.LATE_FRACTION * period)
            if rx is not None:
                rx.resume()  # the controlled stop waits on statuswords and SDO answers
            # the loop ends, and with it the master heartbeat: stop the drives now, in order,
            # before their consumer heartbeat runs out
            self.quick_stop_all(fault=False)
            self._let_ramps_finish()
        except BaseException as exc:
            self._keep_open_cycles(exc, hand_out, flush, next_t)
            if rx is not None:
                rx.resume()
            book.close_all()
            self._stop_all_and_raise(exc)
        j = np.asarray(jitter) if jitter else np.zeros(1)
        return RunSummary(hand_out.done, lost, hand_out.invalid, float(j.mean()),
                          float(j.std()), float(np.abs(j).max()), tuple(skips))

    def _check_handed_out(self, sample: CycleSample, prev_cmd: np.ndarray | None,
                          missing: np.ndarray, clipping: np.ndarray) -> None:
        """Every check of a sample just handed out (:data:`drivers.cycle_handout.SampleCheck`)."""
        self._check_alive()  # a hook that blocked past the drives' patience ends it
        self._watchdog.check()  # type: ignore[union-attr]
        self._check(sample, prev_cmd, missing)
        check_clipping(self.drives, clipping, self.MAX_CLIPPED_CYCLES)

    def _check(self, s: CycleSample, prev_cmd: np.ndarray | None, missing: np.ndarray) -> None:
        """After a sample was handed out: :func:`drivers.cycle_checks.check_sample`."""
        check_sample(self.drives, s, prev_cmd, missing, max_missing=self.MAX_MISSING_CYCLES,
                     emcy_of=self._emcy_of, raise_pending=self._raise_pending)

    def _emcy_of(self, node_id: int) -> EmergencyReceived | None:
        with self._lock:
            return self._emcy.get(node_id)
