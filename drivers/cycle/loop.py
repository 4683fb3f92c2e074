"""The SYNC master loop a :class:`~drivers.cell.drive_cell.DriveCell` owns: :class:`SyncLoop`.

For cycle k the setpoint is checked by the :class:`~drivers.cycle.guard.SetpointGuard` and
written to every RPDO (target + controlword 0x0F) one cycle ahead; the SYNC goes out at the
cycle's slot, and with it the master heartbeat (:class:`drivers.cell.supervision.MasterWatch`).

The TPDOs that answer SYNC k are filed by the loop's :class:`~drivers.cycle.answers.AnswerBook`
and become one :class:`~drivers.cycle.sample.CycleSample`, handed out as soon as every drive
answered (:class:`~drivers.cycle.handout.HandOut`). Answers sent before the next SYNC still
count when they arrive a little after it (:attr:`SyncLoop.EARLY_FRACTION`,
:attr:`SyncLoop.LATE_FRACTION`).

Both waits count from when the SYNC's send returned. A send held up (the interpreter lock, a
slowed CPU) leaves the SYNC late and the next one due at once; that one must not go out before
the late one's answers are in, or they would be on the wire after it and be filed to it.

Each sample handed out is checked (:mod:`drivers.cycle.checks`). Any fault ends in a quick
stop of every drive (the cell's, :mod:`drivers.cell.stopping`) and the matching
:class:`~drivers.errors.DriveError`, after the samples received so far were handed out.

During the cycles the loop thread itself reads the bus whenever it waits
(:mod:`drivers.cycle.receive`, :attr:`SyncLoop.RECEIVE_IN_LOOP`), so no receive thread competes
with it for the interpreter lock; canopen's notifier thread reads the bus again for the
controlled stop. ``on_sample`` runs in the caller's thread. With ``sync_producer = "bus"`` the
bus sends the SYNC and the loop follows its echoes instead (:mod:`drivers.cycle.echo_loop`).

What is whose: the loop keeps its own state (the answer book, the latch clock, the bus's
periodic SYNC sender, the run's counts, its settings); the cell keeps the bus, the drives and
the watchdogs and hands them over once started (:class:`CellParts`, :meth:`SyncLoop.bind`);
frames go out through the cell's :class:`~drivers.cycle.frames.MasterFrames`, faults from
other threads come in through its :class:`~drivers.cycle.inbox.FaultInbox`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import NoReturn

import numpy as np

from drivers.cycle.answers import AnswerBook, CycleAnswers, StampMode
from drivers.cycle.checks import check_clipping, check_sample, drive_faulted
from drivers.cycle.echo_loop import run_echo_locked, stop_sender
from drivers.cycle.frames import MasterFrames
from drivers.cycle.guard import SetpointGuard
from drivers.cycle.handout import HandOut
from drivers.cycle.inbox import FaultInbox
from drivers.cycle.parts import CellParts
from drivers.cycle.producer import SYNC_COB_ID, PeriodicSync, SyncProducer
from drivers.cycle.receive import LoopReceiver
from drivers.cycle.sample import CycleSample, LatchClock, RunSummary
from drivers.drive.cia402 import Controlword
from drivers.errors import (
    DriveError,
    DriveFaulted,
    EmergencyReceived,
    StopRequested,
    UnsafeSetpoint,
)
from drivers.realtime.cpu_latency import cpu_latency
from drivers.realtime.interpreter import quiet_windows, realtime_interpreter
from drivers.realtime.rtprio import fifo_priority

__all__ = ["SYNC_COB_ID", "CellParts", "SyncLoop"]

log = logging.getLogger(__name__)


class SyncLoop:
    """The cycle loop of one cell (see module docstring). Its settings are class
    attributes that tests may shrink and a cell may set on its own loop
    (``cell.loop.RT_PRIORITY = 20``) before it starts.

    :param n: the cell's drive count.
    :param guard: checks every setpoint before it is written.
    :param frames: the cell's SYNC and RPDO frames.
    :param inbox: where faults and stop requests from other threads arrive.
    :param stamp_mode: what the bus's receive stamps are (:class:`StampMode`).
    :param sync_producer: who sends the SYNC frames.
    :param stamp_plausible_s: see :class:`AnswerBook`.
    """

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
    #: pauses every thread for tens of ms); see :mod:`drivers.realtime.interpreter`.
    FREEZE_GC: bool = True
    #: SCHED_FIFO priority of the loop and the receive thread while :meth:`run` runs (0:
    #: unchanged; :mod:`drivers.realtime.rtprio`); checked by the cell's ``start()``
    RT_PRIORITY: int = 0
    #: the most any CPU may take to wake while :meth:`run` runs (us; None: no request;
    #: :mod:`drivers.realtime.cpu_latency`); checked by the cell's ``start()``
    CPU_LATENCY_US: int | None = None
    #: the loop thread reads the bus itself during the cycles instead of canopen's notifier
    #: thread (:mod:`drivers.cycle.receive`: no interpreter-lock hand-offs on every frame).
    #: Not on a bus whose stamps are arrival times (slcan): there a frame's stamp is when it
    #: was read, and only a thread that always waits on the bus reads it on arrival
    RECEIVE_IN_LOOP: bool = True
    #: bus-produced SYNC (:mod:`drivers.cycle.echo_loop`): periods without a SYNC echo
    #: before the run stops with :class:`BusError` (the sender died or the echo is lost)
    ECHO_TIMEOUT_PERIODS: float = 20.0
    #: bus-produced SYNC: SYNCs a written setpoint may stay off the wire (its RPDO echoes
    #: missing) before the run stops with :class:`BusError`
    MAX_UNECHOED_SETPOINT_SYNCS: int = 10
    #: bus-produced SYNC: of the period, a SYNC echoed sooner than this after the one before
    #: (a thread-based sender catching up) makes answers that could belong to either ambiguous
    CLOSE_SYNC_FRACTION: float = 0.5

    def __init__(self, n: int, guard: SetpointGuard, frames: MasterFrames, inbox: FaultInbox,
                 *, stamp_mode: StampMode, sync_producer: SyncProducer,
                 stamp_plausible_s: float) -> None:
        self.n = n
        self.guard = guard
        self.frames = frames
        self.inbox = inbox
        self.stamp_mode = stamp_mode
        self.sync_producer = sync_producer
        self.stamp_plausible_s = stamp_plausible_s
        #: where the answers of the current cycles are filed (the cell's TPDO and SYNC-echo
        #: handlers file into it; the echo-locked run puts an EchoBook here)
        self.book = AnswerBook(n, stamp_plausible_s, stamp_mode)
        self.latch_drive: int | None = None  #: index of the drive that sends 0x1013
        self.latch_clock = LatchClock()  #: its latch time, unwrapped
        #: master-stall fault (tests, ``--inject master_stall``): seconds the loop sleeps
        #: before cycle k (0-based), or None for none
        self.master_stall: Callable[[int], float] | None = None
        #: the bus's periodic SYNC sender of an echo-locked run, or None
        self.periodic: PeriodicSync | None = None
        #: SYNCs of the current / last run at which some drive held its previous setpoint
        self.held_setpoints = 0
        self._parts: CellParts | None = None

    def bind(self, parts: CellParts, period: float, latch_drive: int | None,
             rank: list[int] | None, max_latency_s: float) -> None:
        """A started cell's parts, and a fresh answer book for a cell that runs at
        ``period`` s (``latch_drive``'s 0x1013 fills the book's slot after the drives;
        ``rank`` and ``max_latency_s`` as :class:`AnswerBook` takes them)."""
        self._parts = parts
        self.latch_drive = latch_drive
        self.latch_clock = LatchClock()
        extra = 0 if latch_drive is None else 1
        self.book = AnswerBook(self.n + extra, self.stamp_plausible_s, self.stamp_mode,
                               max_latency_s=max_latency_s, rank=rank)

    @property
    def parts(self) -> CellParts:
        """The bound cell's parts (:meth:`bind`)."""
        if self._parts is None:
            raise DriveError("the drive cell is not started (call start() first)")
        return self._parts

    # ------------------------------------------------------------- the loop's steps
    def stop_if_pending(self, flush: Callable[[float], None]) -> None:
        """A fault or stop came in (from any thread): first the open cycles are handed out
        (``flush(0.0)``: their checks may find the fault in the status words and raise it
        more precisely), then it is raised."""
        if self.inbox.pending():
            flush(0.0)
            self.inbox.raise_pending()

    @staticmethod
    def keep_open_cycles(exc: BaseException, hand_out: HandOut,
                         flush: Callable[[float], None], until: float) -> None:
        """Ctrl-C or a stop outside the hand-out ended a loop: the open cycles' answers are
        kept too (``flush(until)``); a failure there is logged, ``exc`` stays the cause."""
        if isinstance(exc, KeyboardInterrupt | StopRequested) and not hand_out.active:
            try:
                flush(until)
            except Exception as late_exc:  # stopping anyway: the first cause is raised
                log.error("the last cycle could not be handed out: %s", late_exc)

    def stop_all_and_raise(self, exc: BaseException) -> NoReturn:
        """The end of every run that did not complete: every drive quick-stopped, then
        ``exc`` raised (Ctrl-C as :class:`StopRequested`). A refused setpoint never reached
        the bus: the stop then goes by SDO, not by the RPDO stream."""
        if isinstance(exc, KeyboardInterrupt):
            self.parts.quick_stop()
            raise StopRequested("stopped by Ctrl-C") from exc
        self.parts.quick_stop(by_rpdo=not isinstance(exc, UnsafeSetpoint))
        if isinstance(exc, EmergencyReceived):
            fault = self._fault_behind(exc)
            if fault is not None:
                raise fault from exc
        raise exc

    def _fault_behind(self, emcy: EmergencyReceived) -> DriveFaulted | None:
        """After the stop: the FAULT the drive that sent ``emcy`` went to, if it did.

        A drive that faults sends its EMCY first and shows FAULT in the statusword of the
        next TPDO; which of the two ends the run would otherwise depend on how the frames
        fell on the cycles. So the drive's statusword is read once by SDO, after every drive
        was told to stop: a drive in FAULT makes the run end as :class:`DriveFaulted` naming
        the EMCY, as when the TPDO came first."""
        drive = next((d for d in self.parts.drives if d.node_id == emcy.node_id), None)
        if drive is None:
            return None
        try:
            statusword = drive.read_statusword()
        except DriveError as exc:  # SdoError, a lost drive: the EMCY stays the reason
            log.warning("drive %s: statusword not readable after its EMCY: %s",
                        emcy.node_id, exc)
            return None
        return drive_faulted(drive, statusword, emcy)

    def check_alive(self) -> None:
        """:raises MasterStalled: see :meth:`drivers.cell.supervision.MasterWatch.check`."""
        self.parts.master.check()

    def command(self, setpoints: Callable[[int], np.ndarray], k: int) -> np.ndarray:
        """Setpoint ``k``: checked by the guard, then written to every RPDO (the drives
        apply it at the next SYNC, transmission type 1). Returns it, (n,) rad.

        :raises MasterStalled: see :meth:`check_alive`.
        """
        self.check_alive()
        q_cmd = np.array(setpoints(k), dtype=np.float64, ndmin=1)
        self.guard.check(q_cmd)
        self.frames.targets = [d.encoder.target_raw(float(q))
                               for d, q in zip(self.parts.drives, q_cmd, strict=True)]
        self.frames.rpdos(Controlword.ENABLE_OPERATION)
        return q_cmd

    def check_handed_out(self, sample: CycleSample, prev_cmd: np.ndarray | None,
                         missing: np.ndarray, clipping: np.ndarray) -> None:
        """Every check of a sample just handed out (:data:`drivers.cycle.handout.SampleCheck`):
        the master alive, the drives' heartbeats, :func:`drivers.cycle.checks.check_sample`,
        clipping."""
        p = self.parts
        self.check_alive()  # a hook that blocked past the drives' patience ends it
        p.watchdog.check()
        check_sample(p.drives, sample, prev_cmd, missing, max_missing=self.MAX_MISSING_CYCLES,
                     emcy_of=self.inbox.emcy_of, raise_pending=self.inbox.raise_pending)
        check_clipping(p.drives, clipping, self.MAX_CLIPPED_CYCLES)

    def hand_out(self, on_sample: Callable[[CycleSample], None], prev_cmd: np.ndarray | None,
                 progress: Callable[[int, int], None] | None, n_cycles: int) -> HandOut:
        """The run's :class:`HandOut`, checking each sample with :meth:`check_handed_out`."""
        return HandOut(self.book, self.parts.drives, self.latch_drive, self.latch_clock,
                       on_sample, self.check_handed_out, prev_cmd, progress, n_cycles)

    def stop_periodic_sync(self) -> None:
        """Idempotent, any thread: no SYNC from the bus's sender once this returns; the
        master's own SYNC counter goes on from the last value the sender used."""
        stop_sender(self)

    # ---------------------------------------------------------------------- the run
    def run(
        self,
        setpoints: Callable[[int], np.ndarray],
        n_cycles: int,
        on_sample: Callable[[CycleSample], None],
        period: float,
        progress: Callable[[int, int], None] | None = None,
    ) -> RunSummary:
        """The SYNC master loop over ``n_cycles`` cycles of ``period`` s (module docstring).

        :raises UnsafeSetpoint: the guard refused ``setpoints(k)`` (it was not sent).
        :raises DriveError: heartbeat lost, EMCY, FAULT, following error, bus error;
            :class:`StopRequested` on Ctrl-C or a stop request. Every drive is
            quick-stopped first.

        While it runs, the process's garbage collector is frozen and disabled and the GIL
        switch interval is :attr:`SWITCH_INTERVAL_S` (:attr:`FREEZE_GC`,
        :mod:`drivers.realtime.interpreter`), the threads are under SCHED_FIFO
        (:attr:`RT_PRIORITY`) and the CPUs kept awake (:attr:`CPU_LATENCY_US`); all is
        restored when it returns or raises.
        """
        with realtime_interpreter(self.SWITCH_INTERVAL_S, self.FREEZE_GC), \
                cpu_latency(self.CPU_LATENCY_US), \
                fifo_priority(self.RT_PRIORITY, self._receive_threads()):
            if self.sync_producer == SyncProducer.BUS:
                return run_echo_locked(self, setpoints, n_cycles, on_sample, period, progress)
            # its waits for the next slot: drivers.realtime.interpreter
            with quiet_windows.offers():
                return self._loop(setpoints, n_cycles, on_sample, period, progress)

    def _receive_threads(self) -> list[threading.Thread]:
        notifier = getattr(self.parts.network, "notifier", None)
        readers = getattr(notifier, "_readers", [])  # python-can keeps them there
        return [t for t in readers if isinstance(t, threading.Thread)]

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
        p = self.parts
        book = self.book
        wake = self.inbox.wake
        jitter: list[float] = []
        skips: list[int] = []
        lost = 0
        next_t = time.perf_counter() + period
        stall = self.master_stall
        rx = (LoopReceiver(p.network, wake)
              if self.RECEIVE_IN_LOOP and self.stamp_mode != StampMode.ARRIVAL else None)

        def wait_until(until: float) -> None:
            """Until the next slot (or a stop / fault from another thread); the wait is
            offered to the background threads
            (:data:`drivers.realtime.interpreter.quiet_windows`)."""
            quiet_windows.open(until)
            try:
                if rx is not None and rx.active:
                    rx.wait(until)
                else:
                    wake.wait(max(0.0, until - time.perf_counter()))
            finally:
                quiet_windows.close()

        def wait_for(c: CycleAnswers, until: float) -> bool:
            """Until every drive answered cycle ``c`` (True) or ``until``."""
            if rx is not None and rx.active:
                return rx.wait(until, lambda: c.complete)
            return book.wait(c, until - time.perf_counter())

        hand_out = self.hand_out(on_sample, self.guard.last, progress, n_cycles)

        def flush(until: float) -> None:
            """Hand out every open cycle, waiting for its answers until ``until``."""
            for c in book.open_cycles():
                wait_for(c, until)
                hand_out(c)

        try:
            if rx is not None:
                rx.__enter__()
            self.stop_if_pending(flush)
            q_next: np.ndarray | None = self.command(setpoints, 0) if n_cycles > 0 else None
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
                self.stop_if_pending(flush)
                cycle, late = book.open(k)
                t_sync = time.perf_counter()
                self.frames.sync()
                t_sent = time.perf_counter()
                p.master.tick(t_sync)
                p.health.poll(t_sync)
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
                    q_next = self.command(setpoints, k + 1)
            # the last cycle: as if a next SYNC had gone out at its slot
            flush(next_t + self.LATE_FRACTION * period)
            if rx is not None:
                rx.resume()  # the controlled stop waits on statuswords and SDO answers
            # the loop ends, and with it the master heartbeat: stop the drives now, in order,
            # before their consumer heartbeat runs out
            p.quick_stop(fault=False)
            p.finish_ramps()
        except BaseException as exc:
            self.keep_open_cycles(exc, hand_out, flush, next_t)
            if rx is not None:
                rx.resume()
            book.close_all()
            self.stop_all_and_raise(exc)
        j = np.asarray(jitter) if jitter else np.zeros(1)
        return RunSummary(hand_out.done, lost, hand_out.invalid, float(j.mean()),
                          float(j.std()), float(np.abs(j).max()), tuple(skips))
