"""The answer book of a run whose SYNC the bus produces: :class:`EchoBook`.

The master does not send the SYNC, so it learns of one only from its echo: every SYNC
echo (:meth:`EchoBook.echo`, the bus receive thread) opens the next cycle, numbered by the
SYNC count, stamped with the echo's stamp (``BUS`` filing of
:class:`~drivers.cycle.answers.AnswerBook`:
TPDOs go to the newest cycle whose echo stamp is not later than theirs) and queued for the
master (:meth:`EchoBook.next_echo`). Cycles stay open until the master hands them out, however
many SYNCs a late master lets pass meanwhile (:attr:`EchoBook.HISTORY` at most).

Which setpoint each drive applied at a SYNC is read off the wire too. The bus echoes the
master's RPDOs as well, in wire order with the SYNCs: the master announces each setpoint
before writing it (:meth:`EchoBook.expect`), each drive's RPDO echo
(:meth:`EchoBook.rpdo_echo`) moves that drive to the next announced setpoint, and every SYNC
echo records, per drive, the setpoint in force (:attr:`EchoCycle.applied`; -1: the hold
target from :meth:`drivers.cell.drive_cell.DriveCell.start`). A setpoint written after a SYNC left
is
not in force at that SYNC, whatever the host's clocks say.

SYNCs close together: python-can's thread-based sender catches up after a late wake-up
with SYNCs back to back, so a drive's answer to one SYNC can carry a stamp after the next.
For a SYNC whose echo came less than ``close_s`` after the one before, an answer filed to
it by stamp while that drive's slot of the cycle before is still empty could answer either:
it is used in neither (both slots ``stale``, the rows invalid, counted in ``ambiguous``),
never a sample in the wrong row.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from functools import partial

from drivers.cycle.answers import AnswerBook, CycleAnswers, StampMode

__all__ = ["EchoBook", "EchoCycle"]


@dataclass(eq=False)
class EchoCycle(CycleAnswers):
    """A cycle opened by a SYNC echo; :attr:`t_sync` is the host's ``perf_counter`` when
    the echo was taken, :attr:`bus_t` the echo's stamp."""

    #: per drive, the index of the setpoint in force at this SYNC (-1: the hold target)
    applied: tuple[int, ...] = ()
    #: the cycle before, where this SYNC followed it closer than ``close_s``
    close_to: EchoCycle | None = None


class EchoBook(AnswerBook):
    """See the module docstring. ``n``: answer slots per cycle; ``n_drives``: the drives
    whose RPDO echoes are followed (slots 0..n_drives-1). Thread-safe.

    Echoes open cycles only while :meth:`arm`-ed (between the start of the periodic SYNC and
    :meth:`disarm`); SYNCs outside the run (the quick-stop ramp) open none.
    """

    HISTORY = 2048  #: cycles remembered: a late master's backlog stays filed

    def __init__(self, n: int, n_drives: int, stamp_plausible_s: float = 10.0,
                 close_s: float = 0.0) -> None:
        super().__init__(n, stamp_plausible_s, StampMode.BUS)
        #: a SYNC echoed less than this (s, echo stamps) after the one before is "close"
        self.close_s = float(close_s)
        self._last: EchoCycle | None = None
        self._armed = False
        self._expected: list[deque[int]] = [deque() for _ in range(n_drives)]
        self._applied = [-1] * n_drives
        self._queue: deque[EchoCycle] = deque()  # echoed, not yet taken by the master
        self.echoes = 0  #: SYNC echoes taken while armed (the run's SYNC count)

    def arm(self) -> None:
        """From now on every SYNC echo opens a cycle."""
        with self._cond:
            self._armed = True

    def disarm(self) -> None:
        """No more cycles; every cycle is closed (:meth:`close_all`)."""
        with self._cond:
            self._armed = False
        self.close_all()

    def expect(self, index: int) -> None:
        """The master is about to write setpoint ``index`` to every drive's RPDO."""
        with self._cond:
            for q in self._expected:
                q.append(index)

    def rpdo_echo(self, drive: int, can_id: int, data: bytearray, stamp: float) -> None:
        """Bus receive thread: drive ``drive``'s RPDO came back from the wire (a canopen
        subscriber's signature)."""
        with self._cond:
            q = self._expected[drive]
            if self._armed and q:
                self._applied[drive] = q.popleft()

    def echo(self, stamp: float) -> None:
        """Bus receive thread: a SYNC came back with ``stamp``: it opens the next cycle."""
        wall, perf = time.time(), time.perf_counter()
        with self._cond:
            if not self._armed:
                return
            last = self._last
            close = (last if last is not None and last.bus_t is not None
                     and stamp - last.bus_t < self.close_s else None)
            c = EchoCycle(self.echoes, wall, [None] * self.n, stale=[False] * self.n,
                          t_sync=perf, bus_t=stamp, applied=tuple(self._applied),
                          close_to=close)
            self._last = c
            self.echoes += 1
            self._history.append(c)
            self._newest_wall = wall
            self._queue.append(c)
            self._pairs.append((wall, stamp))
            if len(self._pairs) > self.MAX_PAIRS:
                del self._pairs[1:self.MAX_PAIRS // 2:2]  # thin the middle, keep the first
            self._cond.notify_all()

    def offer(self, index: int, values: object, stamp: float) -> None:
        """A TPDO of slot ``index`` stamped ``stamp``: filed by stamp, except where a close
        SYNC makes it ambiguous (see the module docstring)."""
        with self._cond:
            target = self._by_stamp(stamp)
            if target is None or target.closed or target.stale[index]:
                self.dropped += 1  # an older SYNC's, one handed out, or after an ambiguous one
                return
            before = target.close_to if isinstance(target, EchoCycle) else None
            if before is not None and before.got[index] is None:
                self.ambiguous += 1
                for c in (before, target):
                    if c.closed or c.stale[index]:
                        continue
                    c.n_got += 1
                    c.stale[index] = True
                    if c.complete:
                        self._cond.notify_all()
                return
            self._file(target, index, values)

    def settle(self, quiet_s: float, limit_s: float) -> int:
        """Wait until no SYNC echo came for ``quiet_s`` (at most ``limit_s``), so the echoes
        of every SYNC a stopped sender put on the wire are counted; returns the count."""
        end = time.perf_counter() + limit_s
        with self._cond:
            while (left := end - time.perf_counter()) > 0:
                if not self._cond.wait_for(partial(self._echoed_since, self.echoes),
                                           timeout=min(quiet_s, left)):
                    break
            return self.echoes

    def _echoed_since(self, seen: int) -> bool:
        return self.echoes != seen

    def next_echo(self, timeout_s: float) -> EchoCycle | None:
        """The oldest cycle the master has not taken yet, waiting at most ``timeout_s`` for
        its echo; None when none came."""
        with self._cond:
            if not self._cond.wait_for(lambda: bool(self._queue), timeout=max(0.0, timeout_s)):
                return None
            return self._queue.popleft()
