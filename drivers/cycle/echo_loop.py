"""The cycle loop when the bus produces the SYNC: :class:`EchoLockedLoop`.

With ``sync_producer = "bus"`` (:mod:`drivers.cycle.producer`) python-can's periodic sender
puts every SYNC on the wire at its slot (on SocketCAN the kernel's broadcast manager, free
of the GIL), and this loop is locked to the SYNC echoes instead of sleeping to a deadline
(:mod:`drivers.cycle.echo_book`). On each echo (cycle ``k`` = SYNC count from 0): the master
heartbeat is ticked, the previous cycle is handed out once its answers are in (at most
:attr:`~drivers.cycle.loop.SyncMaster.LATE_FRACTION` of a period after this SYNC), this cycle
is handed out if complete by :attr:`~drivers.cycle.loop.SyncMaster.EARLY_FRACTION`, then the
next setpoint is checked by the guard and written.

A late master (a stall, a blocked hook): the SYNCs keep their slots and the drives hold the
last target they got. Rows stay one per SYNC: ``cycle`` is the SYNC count (no gaps), ``t`` the
drives' latch time, and each row's ``q_cmd`` is, per drive, the setpoint actually in force at
that SYNC as the wire order of RPDO and SYNC echoes shows it (the held one). Setpoints are
indexed separately: setpoint ``i + 1`` is written only after a SYNC at which every drive had
setpoint ``i``, so the drives never see two steps in one period (the guard checked steps one
period apart) and the trajectory is never skipped to catch up; it ends that much later. A
SYNC at which some drive held its previous setpoint is counted in
:attr:`~drivers.cycle.sample.RunSummary.held_setpoints` (and logged, once per stretch);
:attr:`~drivers.cycle.sample.CycleSample.setpoint` says which setpoint a row belongs to.

Safety: the periodic sender is stopped on every way out of the loop (normal end, fault,
Ctrl-C, an exception in a hook) before the drives are quick-stopped (the quick-stop ramp is
paced by the master's own SYNCs, :mod:`drivers.cell.stopping`), and by
:meth:`drivers.cell.drive_cell.DriveCell.shutdown`. The master heartbeat still comes from this
loop: a
hung loop stops it and the drives' consumer heartbeat stops them although SYNC goes on; the
drives' RPDO event timer catches missing setpoints the same way.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np

from drivers.cycle.echo_book import EchoBook, EchoCycle
from drivers.cycle.handout import HandOut
from drivers.cycle.producer import PeriodicSync, SyncProducer, sync_frames
from drivers.cycle.sample import CycleSample, RunSummary
from drivers.errors import BusError, DriveError

if TYPE_CHECKING:
    from drivers.bus.candump import LoggedNetwork
    from drivers.bus.health import BusHealth
    from drivers.cell.heartbeat import HeartbeatWatchdog
    from drivers.cell.supervision import MasterWatch
    from drivers.cycle.answers import AnswerBook
    from drivers.cycle.guard import SetpointGuard
    from drivers.cycle.sample import LatchClock
    from drivers.drive.cia402 import Cia402Drive

__all__ = ["EchoLockedLoop"]

log = logging.getLogger(__name__)


class EchoLockedLoop:
    """The echo-locked loop (see module docstring); a base class of
    :class:`drivers.cycle.loop.SyncMaster`, working on the cell's state."""

    #: periods without a SYNC echo before the run stops with :class:`BusError` (the
    #: periodic sender died or the bus stopped echoing); at least 0.1 s
    ECHO_TIMEOUT_PERIODS: float = 20.0
    #: SYNCs a written setpoint may stay off the wire (its RPDO echoes missing) before the
    #: run stops with :class:`BusError`
    MAX_UNECHOED_SETPOINT_SYNCS: int = 10
    #: of the period: a SYNC echoed sooner than this after the one before (a thread-based
    #: sender catching up) makes answers that could belong to either ambiguous
    #: (:mod:`drivers.cycle.echo_book`)
    CLOSE_SYNC_FRACTION: float = 0.5

    if TYPE_CHECKING:  # the cell's state and the loop's methods used here
        drives: list[Cia402Drive]
        guard: SetpointGuard
        network: LoggedNetwork | None
        sync_counter: int
        sync_producer: SyncProducer
        master_stall: Callable[[int], float] | None
        STAMP_PLAUSIBLE_S: float
        EARLY_FRACTION: float
        LATE_FRACTION: float
        _answers: AnswerBook
        _watchdog: HeartbeatWatchdog | None
        _master: MasterWatch | None
        _health: BusHealth | None
        _latch_drive: int | None
        _latch_clock: LatchClock
        _lock: threading.Lock
        _fault: DriveError | None
        _stop_reason: str | None
        _sync_value: int

        @property
        def n(self) -> int: ...

        def quick_stop_all(self, *, by_rpdo: bool = True, fault: bool = True) -> None: ...

        def _let_ramps_finish(self) -> None: ...

        def _raise_pending(self) -> None: ...

        def _pending(self) -> bool: ...

        def _stop_all_and_raise(self, exc: BaseException) -> NoReturn: ...

        def _stop_if_pending(self, flush: Callable[[float], None]) -> None: ...

        @staticmethod
        def _keep_open_cycles(exc: BaseException, hand_out: HandOut,
                              flush: Callable[[float], None], until: float) -> None: ...

        def _command(self, setpoints: Callable[[int], np.ndarray], k: int) -> np.ndarray: ...

        def _check_handed_out(self, sample: CycleSample, prev_cmd: np.ndarray | None,
                              missing: np.ndarray, clipping: np.ndarray) -> None: ...

    _periodic_sync: PeriodicSync | None = None
    #: SYNCs of the current / last run at which some drive held its previous setpoint
    held_setpoints: int = 0

    def _stop_periodic_sync(self) -> None:
        """Idempotent, any thread: no SYNC from the bus's sender once this returns; the
        master's own SYNC counter goes on from the last value the sender used."""
        sender = self._periodic_sync
        if sender is None:
            return
        was_running = sender.running
        sender.stop()  # a second caller waits here until the first one's stop is over
        book = self._answers
        if was_running and self.sync_counter and isinstance(book, EchoBook):
            period = sender.period_s
            echoes = book.settle(1.5 * period, 5.0 * period)  # the last ones' echoes too
            self._sync_value = echoes % self.sync_counter  # the next one follows the last

    def _echo_loop(
        self,
        setpoints: Callable[[int], np.ndarray],
        n_cycles: int,
        on_sample: Callable[[CycleSample], None],
        period: float,
        progress: Callable[[int, int], None] | None,
    ) -> RunSummary:
        assert self._watchdog is not None and self.network is not None
        network = self.network
        book = EchoBook(self._answers.n, self.n, self.STAMP_PLAUSIBLE_S,
                        close_s=self.CLOSE_SYNC_FRACTION * period)
        self._answers = book  # the cell's TPDO and SYNC-echo handlers file into it now
        first = self.guard.last
        hold = (np.full(self.n, np.nan) if first is None
                else np.array(first, dtype=np.float64, ndmin=1))
        values: dict[int, np.ndarray] = {-1: hold}  # setpoint index -> (n,) rad
        hand_out = HandOut(book, self.drives, self._latch_drive, self._latch_clock, on_sample,
                           self._check_handed_out, hold if first is not None else None,
                           progress, n_cycles)
        hand_out.t_from_bus = True
        self.held_setpoints = 0
        subs: list[tuple[int, Callable[..., None]]] = []
        for j, d in enumerate(self.drives):
            assert d.layout is not None
            subs.append((d.layout.rpdo_cob_id, partial(book.rpdo_echo, j)))
        for cob, cb in subs:
            network.subscribe(cob, cb)
        self._periodic_sync = sender = PeriodicSync()
        open_: list[EchoCycle] = []  # echoed, not yet handed out, oldest first
        stamps: list[float] = []
        state: dict[str, Any] = {"written": -1, "t_written": 0.0, "unechoed": 0,
                                 "held": 0, "held_from": None}
        prev_applied = tuple([-1] * self.n)
        timeout = max(self.ECHO_TIMEOUT_PERIODS * period, 0.1)
        stall = self.master_stall

        def hand(c: EchoCycle) -> None:
            c.q_cmd = np.array([values[a][j] for j, a in enumerate(c.applied)])
            hand_out(c, min(c.applied))
            open_.remove(c)

        def flush(until: float) -> None:
            for c in list(open_):
                book.wait(c, until - time.perf_counter())
                hand(c)

        def write(i: int) -> None:
            book.expect(i)
            values[i] = self._command(setpoints, i)
            state["written"], state["t_written"], state["unechoed"] = i, time.perf_counter(), 0
            for old in [x for x in values if x < min(prev_applied) - 1]:
                del values[old]

        try:
            self._stop_if_pending(flush)
            if n_cycles > 0:
                write(0)
                book.arm()
                assert network.bus is not None
                sender.start(network.bus, sync_frames(self.sync_counter), period)
            k = 0
            while n_cycles > 0:
                if stall is not None and (pause := stall(k)) > 0:
                    time.sleep(pause)  # the injected fault: the master is late
                c = book.next_echo(timeout)
                if c is None:
                    raise BusError(f"no SYNC echo for {timeout * 1e3:.0f} ms: the bus's "
                                   "periodic SYNC stopped or its echo is lost")
                k = c.k + 1
                self._stop_if_pending(flush)
                self._master.tick()  # type: ignore[union-attr]
                self._health.poll(c.t_sync)  # type: ignore[union-attr]
                assert c.bus_t is not None
                stamps.append(c.bus_t)
                if c.k == 0:
                    hand_out.t_first = c.t_sync
                self._count_held(c, prev_applied, state)
                self.held_setpoints = state["held"]
                prev_applied = c.applied
                for late in list(open_):
                    book.wait(late, c.t_sync + self.LATE_FRACTION * period - time.perf_counter())
                    hand(late)
                open_.append(c)
                if book.wait(c, c.t_sync + self.EARLY_FRACTION * period - time.perf_counter()):
                    hand(c)
                done = min(c.applied)
                if done >= n_cycles - 1:
                    break  # the last setpoint is in force on every drive
                written = state["written"]
                if done >= written:  # in force everywhere: the next one may go
                    write(written + 1)
                elif c.t_sync > state["t_written"]:
                    state["unechoed"] += 1
                    if state["unechoed"] > self.MAX_UNECHOED_SETPOINT_SYNCS:
                        raise BusError(
                            f"setpoint {written} did not come back from the bus within "
                            f"{self.MAX_UNECHOED_SETPOINT_SYNCS} SYNCs (no RPDO echo)")
            # the end: no further SYNC from the bus; the last cycle as if one had gone out
            self._stop_periodic_sync()
            last_t = open_[-1].t_sync if open_ else time.perf_counter()
            flush(last_t + (1.0 + self.LATE_FRACTION) * period)
            self.quick_stop_all(fault=False)
            self._let_ramps_finish()
        except BaseException as exc:
            self._stop_periodic_sync()  # first: the drives get no SYNC but the stop's own
            self._keep_open_cycles(exc, hand_out, flush, time.perf_counter() + period)
            book.disarm()
            self._stop_all_and_raise(exc)
        finally:
            self._stop_periodic_sync()
            book.disarm()
            for cob, cb in subs:
                network.unsubscribe(cob, cb)
            self._log_held_stretch(state, None)
        s = np.asarray(stamps) if stamps else np.zeros(1)
        j = s - s[0] - period * np.arange(len(s))
        if len(j) > 1:  # about the bus clock's own line: an adapter's drift is no jitter
            j = j - np.polyval(np.polyfit(np.arange(len(j)), j, 1), np.arange(len(j)))
        return RunSummary(hand_out.done, 0, hand_out.invalid, float(j.mean()), float(j.std()),
                          float(np.abs(j).max()), held_setpoints=int(state["held"]))

    @staticmethod
    def _count_held(c: EchoCycle, prev: tuple[int, ...], state: dict[str, Any]) -> None:
        """A SYNC at which some drive still had the setpoint of the SYNC before."""
        if any(a == p for a, p in zip(c.applied, prev, strict=True)):
            state["held"] += 1
            if state["held_from"] is None:
                state["held_from"] = (c.k, state["held"] - 1)
        else:
            EchoLockedLoop._log_held_stretch(state, c.k)

    @staticmethod
    def _log_held_stretch(state: dict[str, Any], k_end: int | None) -> None:
        start = state["held_from"]
        if start is None:
            return
        state["held_from"] = None
        k0, before = start
        count = state["held"] - before
        log.warning("the master was late: %d SYNC(s) from cycle %d held the previous "
                    "setpoint (the trajectory resumes where it was, not ahead)", count, k0)
