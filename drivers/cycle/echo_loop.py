"""How a :class:`~drivers.cycle.loop.SyncLoop` runs when the bus produces the SYNC.

With ``sync_producer = "bus"`` (:mod:`drivers.cycle.producer`) python-can's periodic sender
puts every SYNC on the wire at its slot (on SocketCAN the kernel's broadcast manager, free
of the GIL), and this loop is locked to the SYNC echoes instead of sleeping to a deadline
(:mod:`drivers.cycle.echo_book`). On each echo (cycle ``k`` = SYNC count from 0): the master
heartbeat is ticked, the previous cycle is handed out once its answers are in (at most
:attr:`~drivers.cycle.loop.SyncLoop.LATE_FRACTION` of a period after this SYNC), this cycle
is handed out if complete by :attr:`~drivers.cycle.loop.SyncLoop.EARLY_FRACTION`, then the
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
loop: a hung loop stops it and the drives' consumer heartbeat stops them although SYNC goes on; the
drives' RPDO event timer catches missing setpoints the same way.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING, Any, NoReturn, Protocol

import numpy as np

from drivers.cycle.answers import AnswerBook
from drivers.cycle.echo_book import EchoBook, EchoCycle
from drivers.cycle.frames import MasterFrames
from drivers.cycle.guard import SetpointGuard
from drivers.cycle.handout import HandOut
from drivers.cycle.producer import PeriodicSync, sync_frames
from drivers.cycle.sample import CycleSample, RunSummary
from drivers.errors import BusError

if TYPE_CHECKING:
    from drivers.cycle.parts import CellParts

__all__ = ["EchoLoopHost", "run_echo_locked", "stop_sender"]

log = logging.getLogger(__name__)


class EchoLoopHost(Protocol):
    """What the echo-locked run uses of its :class:`~drivers.cycle.loop.SyncLoop`."""

    n: int
    guard: SetpointGuard
    frames: MasterFrames
    book: AnswerBook
    periodic: PeriodicSync | None
    held_setpoints: int
    master_stall: Callable[[int], float] | None
    stamp_plausible_s: float
    EARLY_FRACTION: float
    LATE_FRACTION: float
    ECHO_TIMEOUT_PERIODS: float
    MAX_UNECHOED_SETPOINT_SYNCS: int
    CLOSE_SYNC_FRACTION: float

    @property
    def parts(self) -> CellParts: ...

    def stop_if_pending(self, flush: Callable[[float], None]) -> None: ...

    def keep_open_cycles(self, exc: BaseException, hand_out: HandOut,
                         flush: Callable[[float], None], until: float) -> None: ...

    def stop_all_and_raise(self, exc: BaseException) -> NoReturn: ...

    def command(self, setpoints: Callable[[int], np.ndarray], k: int) -> np.ndarray: ...

    def hand_out(self, on_sample: Callable[[CycleSample], None], prev_cmd: np.ndarray | None,
                 progress: Callable[[int, int], None] | None, n_cycles: int) -> HandOut: ...


def stop_sender(loop: EchoLoopHost) -> None:
    """Idempotent, any thread: no SYNC from the bus's sender once this returns; the
    master's own SYNC counter goes on from the last value the sender used."""
    sender = loop.periodic
    if sender is None:
        return
    was_running = sender.running
    sender.stop()  # a second caller waits here until the first one's stop is over
    book, counter = loop.book, loop.frames.sync_counter
    if was_running and counter and isinstance(book, EchoBook):
        period = sender.period_s
        echoes = book.settle(1.5 * period, 5.0 * period)  # the last ones' echoes too
        loop.frames.sync_value = echoes % counter  # the next one follows the last


def run_echo_locked(
    loop: EchoLoopHost,
    setpoints: Callable[[int], np.ndarray],
    n_cycles: int,
    on_sample: Callable[[CycleSample], None],
    period: float,
    progress: Callable[[int, int], None] | None,
) -> RunSummary:
    """``loop``'s run over ``n_cycles`` setpoints with the SYNC from the bus (module
    docstring); raises as :meth:`drivers.cycle.loop.SyncLoop.run` does."""
    p = loop.parts
    network = p.network
    n = loop.n
    book = EchoBook(loop.book.n, n, loop.stamp_plausible_s,
                    close_s=loop.CLOSE_SYNC_FRACTION * period)
    loop.book = book  # the cell's TPDO and SYNC-echo handlers file into it now
    first = loop.guard.last
    hold = (np.full(n, np.nan) if first is None
            else np.array(first, dtype=np.float64, ndmin=1))
    values: dict[int, np.ndarray] = {-1: hold}  # setpoint index -> (n,) rad
    hand_out = loop.hand_out(on_sample, hold if first is not None else None, progress,
                             n_cycles)
    hand_out.t_from_bus = True
    loop.held_setpoints = 0
    subs: list[tuple[int, Callable[..., None]]] = []
    for j, d in enumerate(p.drives):
        assert d.layout is not None
        subs.append((d.layout.rpdo_cob_id, partial(book.rpdo_echo, j)))
    for cob, cb in subs:
        network.subscribe(cob, cb)
    loop.periodic = sender = PeriodicSync()
    open_: list[EchoCycle] = []  # echoed, not yet handed out, oldest first
    stamps: list[float] = []
    state: dict[str, Any] = {"written": -1, "t_written": 0.0, "unechoed": 0,
                             "held": 0, "held_from": None}
    prev_applied = tuple([-1] * n)
    timeout = max(loop.ECHO_TIMEOUT_PERIODS * period, 0.1)
    stall = loop.master_stall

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
        values[i] = loop.command(setpoints, i)
        state["written"], state["t_written"], state["unechoed"] = i, time.perf_counter(), 0
        for old in [x for x in values if x < min(prev_applied) - 1]:
            del values[old]

    try:
        loop.stop_if_pending(flush)
        if n_cycles > 0:
            write(0)
            book.arm()
            assert network.bus is not None
            sender.start(network.bus, sync_frames(loop.frames.sync_counter), period)
        k = 0
        while n_cycles > 0:
            if stall is not None and (pause := stall(k)) > 0:
                time.sleep(pause)  # the injected fault: the master is late
            c = book.next_echo(timeout)
            if c is None:
                raise BusError(f"no SYNC echo for {timeout * 1e3:.0f} ms: the bus's "
                               "periodic SYNC stopped or its echo is lost")
            k = c.k + 1
            loop.stop_if_pending(flush)
            p.master.tick()
            p.health.poll(c.t_sync)
            assert c.bus_t is not None
            stamps.append(c.bus_t)
            if c.k == 0:
                hand_out.t_first = c.t_sync
            _count_held(c, prev_applied, state)
            loop.held_setpoints = state["held"]
            prev_applied = c.applied
            for late in list(open_):
                book.wait(late, c.t_sync + loop.LATE_FRACTION * period - time.perf_counter())
                hand(late)
            open_.append(c)
            if book.wait(c, c.t_sync + loop.EARLY_FRACTION * period - time.perf_counter()):
                hand(c)
            done = min(c.applied)
            if done >= n_cycles - 1:
                break  # the last setpoint is in force on every drive
            written = state["written"]
            if done >= written:  # in force everywhere: the next one may go
                write(written + 1)
            elif c.t_sync > state["t_written"]:
                state["unechoed"] += 1
                if state["unechoed"] > loop.MAX_UNECHOED_SETPOINT_SYNCS:
                    raise BusError(
                        f"setpoint {written} did not come back from the bus within "
                        f"{loop.MAX_UNECHOED_SETPOINT_SYNCS} SYNCs (no RPDO echo)")
        # the end: no further SYNC from the bus; the last cycle as if one had gone out
        stop_sender(loop)
        last_t = open_[-1].t_sync if open_ else time.perf_counter()
        flush(last_t + (1.0 + loop.LATE_FRACTION) * period)
        p.quick_stop(fault=False)
        p.finish_ramps()
    except BaseException as exc:
        stop_sender(loop)  # first: the drives get no SYNC but the stop's own
        loop.keep_open_cycles(exc, hand_out, flush, time.perf_counter() + period)
        book.disarm()
        loop.stop_all_and_raise(exc)
    finally:
        stop_sender(loop)
        book.disarm()
        for cob, cb in subs:
            network.unsubscribe(cob, cb)
        _log_held_stretch(state, None)
    s = np.asarray(stamps) if stamps else np.zeros(1)
    j = s - s[0] - period * np.arange(len(s))
    if len(j) > 1:  # about the bus clock's own line: an adapter's drift is no jitter
        j = j - np.polyval(np.polyfit(np.arange(len(j)), j, 1), np.arange(len(j)))
    return RunSummary(hand_out.done, 0, hand_out.invalid, float(j.mean()), float(j.std()),
                      float(np.abs(j).max()), held_setpoints=int(state["held"]))


def _count_held(c: EchoCycle, prev: tuple[int, ...], state: dict[str, Any]) -> None:
    """A SYNC at which some drive still had the setpoint of the SYNC before."""
    if any(a == p for a, p in zip(c.applied, prev, strict=True)):
        state["held"] += 1
        if state["held_from"] is None:
            state["held_from"] = (c.k, state["held"] - 1)
    else:
        _log_held_stretch(state, c.k)


def _log_held_stretch(state: dict[str, Any], k_end: int | None) -> None:
    start = state["held_from"]
    if start is None:
        return
    state["held_from"] = None
    k0, before = start
    count = state["held"] - before
    log.warning("the master was late: %d SYNC(s) from cycle %d held the previous "
                "setpoint (the trajectory resumes where it was, not ahead)", count, k0)
