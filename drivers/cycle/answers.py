"""Which SYNC cycle a TPDO answers, and when a cycle has every drive's answer.

The SYNC master keeps at most two cycles open: the *current* one (its SYNC was the last
sent) and a *late* one (the cycle before, whose answers were not all in when the
current SYNC left). How a frame is filed depends on what its time stamp is
(:class:`StampMode`, chosen by the cell from the bus backend):

``HOST``: the stamp is the frame's wire time in the host's wall clock (the simulated
drives on the ``virtual`` bus, SocketCAN without echo). A TPDO belongs to the newest
cycle whose SYNC went out (``time.time()`` just before the send) before the stamp; an
answer the drive sent in time still counts when this host gets round to it after the
next SYNC. A frame stamped before the late cycle's SYNC, or for a cycle already handed
out, answered an older SYNC and is dropped. Stamps far (``stamp_plausible_s``) from the
wall clock come from an adapter with its own clock; those frames fall back to arrival
order (the current cycle).

``BUS``: the adapter stamps frames with its own clock (offset, drift) and echoes the
master's own frames (``receive_own_messages``). Each SYNC's echo (:meth:`AnswerBook.echo`)
gives the cycle its stamp in that clock, and TPDOs are filed against those stamps by
the same rule, so no host clock is ever compared with the adapter's. An answer stamped
after every echo in while a SYNC sent since has no echo yet waits for that echo
(:attr:`AnswerBook.MAX_DEFERRED`): filed at once, it would go to the previous cycle,
which a drive that missed that cycle left open (seen on a loaded machine, whose
receive thread read a SYNC's echo after the answers to it). The pairs (host send
time, echo stamp) give the adapter clock's offset and drift
(:meth:`AnswerBook.adapter_clock`).

``ARRIVAL``: the stamp is only when the host read the frame (slcan). What the protocol
guarantees instead: every drive sends at most one TPDO per channel per SYNC, all answer
at once, so the answers to one SYNC reach the wire as one *group* in arbitration order
(lowest COB-ID first, ``rank``) before the next SYNC, and a serial adapter hands them
on in that order; and no answer is later than ``max_latency_s`` after its SYNC (after
that its cycle was handed out anyway). A frame whose rank is not above the last one's
starts a new group (a drive that missed a SYNC does not shift the others). A group
answers the next cycle after the previous group's whose SYNC went out before its first
frame arrived and at most ``max_latency_s`` before, or longer before if no answer
reached it yet (the host may not have read the port for longer than that). When two
cycles qualify (the previous group's answers and this one both arrived after a later SYNC
left: a whole SYNC's answers may have been lost), the group is *ambiguous*: its answers are used in
neither cycle, both are marked stale for those drives (their rows become invalid and
``stale``), the older is taken as answered, and the count goes to ``ambiguous``. Once
the host reads a group before the next SYNC, the groups are tied to cycles again.
Never a stale sample in a valid row.

``DEVICE``: the adapter stamps each frame with its own clock when it took it off the wire
but echoes nothing (slcan adapters with Lawicel ``Z1`` millisecond stamps,
:mod:`drivers.bus.slcan_reader`). The ``ARRIVAL`` rules run first, the host's clock on
offer standing in for the arrival stamp: a group they tie to one cycle is filed there,
and where they leave several candidates (a group read only after a later SYNC left) the
stamp decides among them. For that the adapter clock is fitted as in ``BUS`` mode, from
pairs (host time before the SYNC, stamp of the first answer to it): every cycle whose
first answer the arrival rules tied and that was read before the next SYNC (a sure pair),
and those the stamps placed on time; answers that need the stamps before
``DEVICE_FIT_AFTER`` pairs are in (their median offset; the drift too once they span
``DEVICE_SLOPE_SPAN_S``) wait for it. Among the candidates an answer goes to the newest
whose predicted stamp (the fitted line at its SYNC's host time), less
``DEVICE_TOLERANCE_S`` (the stamps' millisecond resolution and jitter), is not after the
answer's. Within that tolerance of the previous candidate's prediction too (two SYNCs
closer than the stamps can tell), later than its own by more than
``DEVICE_LATE_FRACTION`` of the period (it may be the previous one's, later still), or a
second answer of one drive to one cycle: ambiguous (stale, as above); before every
candidate or more than a period after the newest: dropped (``off_fit``); later than its
own prediction by more than the tolerance: filed and counted (``late_on_wire``: its SYNC
reached the bus late). So an answer delivered a period or more late (a host that did not
read the port) still goes to its own cycle, as long as that cycle is not handed out yet,
and the clock never loses its sure pairs. The fit (intercept: clock offset plus the
drives' answer latency) is the session's ``adapter_clock``.

Drives are numbered 0..n-1 here, in the cell's joint order; the cell may add slots
(its latch clock) after them.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from drivers.drive.pdo import TpdoValues

__all__ = ["AnswerBook", "CycleAnswers", "StampMode", "clock_fit"]



#: Pairs further than this many median absolute deviations from the clock line are
#: dropped from the fit (a master thread descheduled between reading its clock and
#: sending the SYNC puts one pair milliseconds off the line).
CLOCK_FIT_MADS = 4.0
#: Floor of that spread (s): an adapter clock with sub-microsecond scatter keeps every pair.
CLOCK_FIT_FLOOR_S = 20e-6
#: DEVICE stamps' resolution (s): Lawicel ``Z1`` millisecond stamps.
DEVICE_STAMP_RESOLUTION_S = 1e-3


def clock_fit(host: np.ndarray, bus: np.ndarray, floor_s: float = CLOCK_FIT_FLOOR_S
              ) -> tuple[float, float, np.ndarray]:
    """Robust line ``bus ≈ slope·host + icpt`` of adapter stamps against host times.

    ``host``, ``bus``: ``(m,)`` seconds, relative to their first pair. A plain least-squares
    line lets one pair that a scheduling stall put milliseconds off move the slope by
    hundreds of ppm over a short run; so pairs beyond :data:`CLOCK_FIT_MADS` median absolute
    deviations (at least ``floor_s``, :data:`CLOCK_FIT_FLOOR_S` by default; the stamps'
    resolution for coarse ones) of the residuals are dropped and the line refitted, a few
    times. Returns ``(slope, icpt, residuals of the kept pairs)``.
    """
    keep = np.ones(len(host), bool)
    slope, icpt = np.polyfit(host, bus, 1)
    for _ in range(4):
        resid = bus - (slope * host + icpt)
        centre = np.median(resid[keep])
        spread = max(CLOCK_FIT_MADS * float(np.median(np.abs(resid[keep] - centre))),
                     floor_s)
        new = np.abs(resid - centre) <= spread
        if new.sum() < max(3, len(host) // 2) or np.array_equal(new, keep):
            break
        keep = new
        slope, icpt = np.polyfit(host[keep], bus[keep], 1)
    resid = bus[keep] - (slope * host[keep] + icpt)
    return float(slope), float(icpt), resid

class StampMode(IntEnum):
    """What a received frame's time stamp is (see the module docstring)."""

    HOST = 0  #: wire time in the host's wall clock
    BUS = 1  #: the adapter's own clock; the master's SYNCs come back as echoes
    ARRIVAL = 2  #: when the host read the frame (serial-line adapters)
    DEVICE = 3  #: the adapter's own clock, no echoes (slcan adapters with Z1 stamps)


@dataclass(eq=False)
class CycleAnswers:
    """The answers collected for cycle ``k`` so far (one slot per drive)."""

    k: int
    wall: float  #: ``time.time()`` just before the cycle's SYNC was sent (s)
    got: list[Any]  #: TpdoValues per drive (and a latch time, where the cell has one)
    n_got: int = 0  #: slots answered or marked stale
    t_sync: float = 0.0  #: the master's ``time.perf_counter()`` when the SYNC left (s)
    q_cmd: np.ndarray | None = None  #: the setpoint the drives applied at this SYNC, (n,) rad
    bus_t: float | None = None  #: the SYNC's echo stamp, adapter clock (s; BUS mode)
    stale: list[bool] = field(default_factory=list)  #: per slot: an ambiguous answer
    closed: bool = False

    @property
    def complete(self) -> bool:
        return self.n_got == len(self.got)

    @property
    def any_stale(self) -> bool:
        return any(self.stale)


class AnswerBook:
    """The open cycles and the TPDOs that answer them (thread-safe; see module docstring).

    :meth:`offer` and :meth:`echo` run in the bus receive thread and never block; the
    master opens, waits for and closes cycles.

    :param n: answer slots per cycle (drives, then any extra frame per SYNC).
    :param stamp_plausible_s: HOST mode: a stamp further than this (s) from the newest
        SYNC is taken as a foreign clock (arrival order).
    :param mode: what frame stamps are (:class:`StampMode`).
    :param max_latency_s: ARRIVAL mode: no answer arrives later than this after its SYNC.
    :param rank: ARRIVAL mode: each slot's place in a SYNC's answers on the wire (its
        COB-ID); default the slot order.
    :param period_s: DEVICE mode: the SYNC period (s), for the filing tolerance.
    """

    HISTORY = 8  #: cycles remembered (closed ones too), for ARRIVAL and BUS filing
    FIT_AFTER = 10  #: BUS: echoes before the clock fit picks among pending SYNCs
    MAX_PAIRS = 4096  #: BUS: (host, echo) pairs kept for the fit (thinned beyond)
    #: BUS: answers waiting for the echo of a SYNC sent after the last echo in (the
    #: oldest beyond this are dropped: echoes stopped coming)
    MAX_DEFERRED = 64
    #: DEVICE: how far (s) an answer's stamp may be before its cycle's predicted one, or
    #: after the previous cycle's, and still be that cycle's: millisecond stamps are
    #: floored (up to 1 ms early), plus the jitter of the SYNC's way to the bus
    DEVICE_TOLERANCE_S = 1.5e-3
    DEVICE_TOLERANCE_FRACTION = 0.4  #: DEVICE: ... but at most this fraction of the period
    #: DEVICE: an answer stamped later than this fraction of the period after its cycle's
    #: predicted stamp may as well be the previous cycle's, later still: ambiguous
    DEVICE_LATE_FRACTION = 0.5
    DEVICE_FIT_AFTER = 5  #: DEVICE: sure pairs before answers are filed by their stamps
    REFIT_EVERY = 200  #: DEVICE: new pairs between two fits of the adapter clock
    REFIT_EARLY = 10  #: DEVICE: ... while fewer than REFIT_EVERY pairs are in
    #: DEVICE: the pairs span at least this (s) before a drift is fitted; until then the
    #: clocks are taken to run at one rate (a slope from 10 pairs of millisecond stamps
    #: 10 ms apart would be off by up to 10 %)
    DEVICE_SLOPE_SPAN_S = 2.0

    def __init__(self, n: int, stamp_plausible_s: float = 10.0,
                 mode: StampMode = StampMode.HOST, max_latency_s: float = 0.0,
                 rank: list[int] | None = None, period_s: float = 0.0) -> None:
        self.n = n
        #: a stamp further than this (s) before the newest SYNC is taken as a foreign clock
        self.stamp_plausible_s = stamp_plausible_s
        self.mode = StampMode(mode)
        self.max_latency_s = float(max_latency_s)
        self._cond = threading.Condition()
        self._current: CycleAnswers | None = None
        self._late: CycleAnswers | None = None
        self._newest_wall = -float("inf")
        self._history: deque[CycleAnswers] = deque(maxlen=self.HISTORY)
        self._rank = list(range(n)) if rank is None else list(rank)
        if len(self._rank) != n:
            raise ValueError(f"{len(self._rank)} ranks for {n} answer slots")
        # ARRIVAL: the current group of answers: its cycle (oldest candidate), candidates
        # and the last rank seen in it
        self._group_k: int | None = None
        self._group: list[CycleAnswers] = []
        self._group_rank = 1 << 62
        self._echo_wait: deque[CycleAnswers] = deque()  # BUS: SYNCs whose echo is due
        self._pairs: list[tuple[float, float]] = []  # BUS: (wall at send, echo stamp)
        self._deferred: deque[tuple[int, Any, float]] = deque()  # BUS: waiting for an echo
        self.period_s = float(period_s)
        self._dev_fit: tuple[float, float, float, float] | None = None  # DEVICE clock line
        self._dev_new = 0  # DEVICE: pairs since the last fit
        self._dev_pending: list[tuple[int, Any, float, float]] = []  # DEVICE: once fitted
        self.ambiguous = 0  #: answers that could belong to two cycles (used in neither)
        self.dropped = 0  #: answers to a cycle already handed out, or to no known cycle
        self.off_fit = 0  #: DEVICE: answers whose stamp fits no open cycle (dropped)
        #: DEVICE: answers stamped later than their SYNC's fitted time by more than the
        #: tolerance (the SYNC reached the bus late; filed to it all the same)
        self.late_on_wire = 0

    def open(self, k: int, wall: float | None = None) -> tuple[CycleAnswers, CycleAnswers | None]:
        """Open cycle ``k`` (call just before sending its SYNC; ``wall`` defaults to now).

        Returns ``(new, late)``: ``late`` is the previous cycle if it was not closed yet
        (it keeps taking answers stamped before this SYNC until closed). A late cycle
        still open from before is closed and dropped: close it first.
        """
        with self._cond:
            late = self._current
            if self._late is not None:
                self._late.closed = True
            self._late = late
            new = CycleAnswers(k, time.time() if wall is None else wall, [None] * self.n,
                               stale=[False] * self.n)
            self._current = new
            self._newest_wall = new.wall
            self._history.append(new)
            if self.mode == StampMode.BUS:
                self._echo_wait.append(new)
            return new, late

    def echo(self, stamp: float) -> None:
        """BUS mode: the bus echoed a SYNC with ``stamp`` (adapter clock): the oldest sent
        SYNC still without one is it (the bus keeps the order)."""
        with self._cond:
            if not self._echo_wait:
                return  # a SYNC outside the cycle (quick stop pacing)
            c = self._echo_wait.popleft()
            if len(self._pairs) >= self.FIT_AFTER and self._echo_wait:
                # several SYNCs still without echo (a slow receive thread, or an echo
                # lost): the one the adapter clock fit predicts; older ones keep none
                slope, icpt, h0, b0 = self._fit()
                cands = [c, *self._echo_wait]
                best = min(cands, key=lambda x: abs(b0 + icpt + slope * (x.wall - h0) - stamp))
                while c is not best:
                    c = self._echo_wait.popleft()
            c.bus_t = stamp
            self._pairs.append((c.wall, stamp))
            if len(self._pairs) > self.MAX_PAIRS:
                del self._pairs[1:self.MAX_PAIRS // 2:2]  # thin the middle, keep the first
            waiting, self._deferred = self._deferred, deque()
            for index, values, at in waiting:  # in arrival order; some may wait on
                self._offer_bus(index, values, at)

    def _fit(self) -> tuple[float, float, float, float]:
        """(slope, intercept, host0, bus0) of echo stamp against host send time."""
        pairs = np.array(self._pairs, dtype=float)
        h0, b0 = float(pairs[0, 0]), float(pairs[0, 1])
        slope, icpt, _ = clock_fit(pairs[:, 0] - h0, pairs[:, 1] - b0, self._fit_floor())
        return slope, icpt, h0, b0

    def _fit_floor(self) -> float:
        """The clock fit's outlier floor (s): DEVICE stamps are floored to milliseconds, so
        their residuals spread over a whole millisecond; a floor of microseconds kept only
        the pairs of one rounding phase, whose line can miss the drift by hundreds of ppm
        (seen on a loaded machine: 0.8 ppm for 300)."""
        return DEVICE_STAMP_RESOLUTION_S if self.mode == StampMode.DEVICE else CLOCK_FIT_FLOOR_S

    def adapter_clock(self) -> dict[str, float] | None:
        """BUS mode: the adapter clock against the host's, from the SYNC echoes of this
        book: ``{"offset_s": stamp - host at the first SYNC, "drift_ppm": ...,
        "residual_s": rms of the linear fit}``; None with fewer than 10 echoes. DEVICE
        mode: the same from the first answers' stamps (the offset then includes the
        drives' answer latency)."""
        with self._cond:
            pairs = np.array(self._pairs, dtype=float)
        if len(pairs) < 10:
            return None
        host, bus = pairs[:, 0] - pairs[0, 0], pairs[:, 1] - pairs[0, 1]
        slope, icpt, resid = clock_fit(host, bus, self._fit_floor())
        return {"offset_s": float(pairs[0, 1] - pairs[0, 0] + icpt),
                "drift_ppm": float((slope - 1.0) * 1e6),
                "residual_s": float(np.sqrt(np.mean(resid**2)))}

    def offer(self, index: int, values: TpdoValues | int, stamp: float) -> None:
        """A TPDO of slot ``index`` (a drive, or the cell's latch time) with bus time
        stamp ``stamp`` (s) arrived."""
        with self._cond:
            if self.mode == StampMode.ARRIVAL:
                self._offer_arrival(index, values, stamp)
                return
            if self.mode == StampMode.DEVICE:
                self._offer_device(index, values, stamp)
                return
            if self.mode == StampMode.BUS:
                self._offer_bus(index, values, stamp)
                return
            self._file_by_stamp(index, values, stamp)

    def _file_by_stamp(self, index: int, values: Any, stamp: float) -> None:
        target = self._by_stamp(stamp)
        if target is None or target.closed:
            self.dropped += 1
            return  # the answer to an older SYNC, or to one handed out already
        self._file(target, index, values)

    def _offer_bus(self, index: int, values: Any, stamp: float) -> None:
        """BUS: file by stamp, or wait for the echo of a SYNC that may be the answer's."""
        if self._echo_wait:
            newest = next((c.bus_t for c in reversed(self._history) if c.bus_t is not None),
                          None)
            if newest is None or stamp >= newest:  # after every echo in: perhaps the pending one's
                self._deferred.append((index, values, stamp))
                if len(self._deferred) > self.MAX_DEFERRED:
                    self._deferred.popleft()
                    self.dropped += 1
                return
        self._file_by_stamp(index, values, stamp)

    def _by_stamp(self, stamp: float) -> CycleAnswers | None:
        """HOST / BUS: the newest remembered cycle whose SYNC went out before ``stamp``."""
        if self.mode == StampMode.BUS:
            for c in reversed(self._history):
                if c.bus_t is not None and stamp >= c.bus_t:
                    return c
            return None
        newest = self._newest_wall
        if stamp >= newest or newest - stamp >= self.stamp_plausible_s:
            return self._current
        if self._late is not None and stamp >= self._late.wall:
            return self._late
        return None

    def _file(self, target: CycleAnswers, index: int, values: Any) -> None:
        if target.got[index] is None and not target.stale[index]:
            target.n_got += 1
        target.stale[index] = False
        target.got[index] = values  # a repeated answer: the newest wins
        if target.complete:
            self._cond.notify_all()

    def _offer_device(self, index: int, values: Any, stamp: float,
                      now: float | None = None) -> None:
        """DEVICE mode (see the module docstring); ``stamp`` in the adapter's clock."""
        if not math.isfinite(stamp):
            self.dropped += 1  # a frame without its stamp: no way to place it
            return
        now = time.time() if now is None else now
        cands = self._arrival_group(index, now)
        if not cands:
            self.dropped += 1  # answers a SYNC older than the latency allows
            return
        if len(cands) == 1:  # the arrival rules tie it: sure
            c = cands[0]
            if c.closed:
                self.dropped += 1
                return
            first = c.n_got == 0
            self._file(c, index, values)
            if first and c is self._current:  # read before the next SYNC: a sure pair
                self._dev_pair(c.wall, stamp)
            return
        if self._dev_fit is None:  # kept until the clock is known, then filed by its stamp
            if len(self._dev_pending) < self.HISTORY * self.n:
                self._dev_pending.append((index, values, stamp, now))
            else:
                self.dropped += 1
            return
        self._by_device_stamp(index, values, stamp, cands)

    def _by_device_stamp(self, index: int, values: Any, stamp: float,
                         cands: list[CycleAnswers]) -> None:
        """DEVICE: which of ``cands`` (oldest first) the answer stamped ``stamp`` is."""
        assert self._dev_fit is not None
        slope, icpt, h0, b0 = self._dev_fit
        tol = self.DEVICE_TOLERANCE_S
        if self.period_s > 0:
            tol = min(tol, self.DEVICE_TOLERANCE_FRACTION * self.period_s)
        pred = [b0 + icpt + slope * (c.wall - h0) for c in cands]
        at = next((i for i in range(len(cands) - 1, -1, -1) if stamp >= pred[i] - tol), None)
        if at is None or stamp - pred[at] > max(self.period_s, tol):
            self.off_fit += 1  # before every candidate, or far beyond the newest
            self.dropped += 1
            return
        c = cands[at]
        late = stamp - pred[at]
        if at > 0 and (stamp <= pred[at - 1] + tol  # two SYNCs closer than the resolution
                       or late > self.DEVICE_LATE_FRACTION * self.period_s):
            # ... or so late after this SYNC that it may be the previous one's, later still
            self._ambiguous(index, [cands[at - 1], c])
            return
        if late > tol:
            self.late_on_wire += 1  # its SYNC reached the bus late (the fit says when)
        if c.closed:
            self.dropped += 1
            return
        if c.got[index] is not None or c.stale[index]:  # a second answer: one is misplaced
            self._ambiguous(index, [c])
            return
        self._group_k = c.k  # the next group answers a later SYNC than this one
        first = c.n_got == 0
        self._file(c, index, values)
        if first and late <= tol:
            self._dev_pair(c.wall, stamp)

    def _dev_pair(self, wall: float, stamp: float) -> None:
        """DEVICE: one (host time of a SYNC, stamp of its first answer) pair; refit when due."""
        self._pairs.append((wall, stamp))
        if len(self._pairs) > self.MAX_PAIRS:
            del self._pairs[1:self.MAX_PAIRS // 2:2]
        self._dev_new += 1
        due = (self.DEVICE_FIT_AFTER if self._dev_fit is None
               else self.REFIT_EARLY if len(self._pairs) < self.REFIT_EVERY else self.REFIT_EVERY)
        if len(self._pairs) >= self.DEVICE_FIT_AFTER and self._dev_new >= due:
            self._dev_new = 0
            pairs = np.array(self._pairs, dtype=float)
            h0, b0 = float(pairs[0, 0]), float(pairs[0, 1])
            known = self._dev_fit is not None
            if pairs[-1, 0] - h0 >= self.DEVICE_SLOPE_SPAN_S:
                self._dev_fit = self._fit()
            else:  # offset only
                icpt = float(np.median((pairs[:, 1] - b0) - (pairs[:, 0] - h0)))
                self._dev_fit = (1.0, icpt, h0, b0)
            if not known:  # the clock is known now: the answers kept aside, by their stamps
                pending, self._dev_pending = self._dev_pending, []
                for index, values, stamp, at in pending:
                    cands = [c for c in self._history if c.wall <= at and not c.closed]
                    if cands:
                        self._by_device_stamp(index, values, stamp, cands)
                    else:
                        self.dropped += 1

    def _ambiguous(self, index: int, cands: list[CycleAnswers]) -> None:
        """An answer that could belong to any of ``cands``: used in none, their slots stale."""
        self.ambiguous += 1
        for c in cands:
            if c.closed or c.stale[index]:
                continue
            if c.got[index] is not None:
                c.got[index] = None
            else:
                c.n_got += 1
            c.stale[index] = True
            if c.complete:
                self._cond.notify_all()

    def _arrival_group(self, index: int, stamp: float) -> list[CycleAnswers]:
        """ARRIVAL: the cycles the answer of slot ``index`` arriving at ``stamp`` may
        answer (its group's candidates; see the module docstring)."""
        rank = self._rank[index]
        if rank <= self._group_rank:  # a new group: the answers to a later SYNC
            base = -(1 << 62) if self._group_k is None else self._group_k
            # a SYNC after the last group's that no answer reached yet, however long ago:
            # this group may be its answers, read only now (a host that did not read the
            # port for longer than the latency), so it is a candidate too
            self._group = [c for c in self._history
                           if c.k > base and c.wall <= stamp
                           and (stamp <= c.wall + self.max_latency_s
                                or all(g is None for g in c.got))]
            if self._group:
                self._group_k = self._group[0].k  # in order: the oldest that fits
        self._group_rank = rank
        return self._group

    def _offer_arrival(self, index: int, values: Any, stamp: float) -> None:
        cands = self._arrival_group(index, stamp)
        if not cands:
            self.dropped += 1  # answers a SYNC older than the latency allows
            return
        if len(cands) == 1:
            c = cands[0]
            if c.closed:
                self.dropped += 1
                return  # the late answer of a cycle handed out without it
            self._file(c, index, values)
            return
        self._ambiguous(index, cands)  # could belong to any of them: used in none

    def wait(self, cycle: CycleAnswers, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` for every answer of ``cycle``; True when complete."""
        with self._cond:
            return self._cond.wait_for(lambda: cycle.complete, timeout=max(0.0, timeout_s))

    def close(self, cycle: CycleAnswers) -> list[Any]:
        """Stop taking answers for ``cycle``; its answers, ``None`` where a drive missed
        (or its answer was ambiguous: ``cycle.stale``)."""
        with self._cond:
            cycle.closed = True
            if self._current is cycle:
                self._current = None
            if self._late is cycle:
                self._late = None
            return [None if st else v for v, st in zip(cycle.got, cycle.stale, strict=True)]

    def close_all(self) -> None:
        """Take no more answers for any cycle (the run ended)."""
        with self._cond:
            for c in self._history:
                c.closed = True
            self._current = self._late = None
            self.dropped += len(self._deferred)
            self._deferred.clear()

    def open_cycles(self) -> list[CycleAnswers]:
        """The cycles still taking answers, oldest first."""
        with self._cond:
            return [c for c in (self._late, self._current) if c is not None]
