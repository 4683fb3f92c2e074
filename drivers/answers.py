"""Which SYNC cycle a TPDO answers, and when a cycle has every drive's answer.

The SYNC master keeps at most two cycles open: the *current* one (its SYNC was the last
sent) and a *late* one (the cycle before, whose answers were not all in when the
current SYNC left). A TPDO belongs to the newest open cycle whose SYNC went out before
the frame's bus time stamp: on a real bus the stamp is when the frame was on the wire
(or reached the adapter), so an answer the drive sent in time still counts when this
host gets round to it after the next SYNC. A frame stamped before the late cycle's
SYNC (or before a cycle already handed out) answered an older SYNC and is dropped.

Stamps far (``stamp_plausible_s``) from the wall clock come from an
adapter with its own clock; those frames fall back to arrival order (the current
cycle). Drives are numbered 0..n-1 here, in the cell's joint order.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.pdo import TpdoValues

__all__ = ["AnswerBook", "CycleAnswers"]


@dataclass(eq=False)
class CycleAnswers:
    """The answers collected for cycle ``k`` so far (one slot per drive)."""

    k: int
    wall: float  #: ``time.time()`` just before the cycle's SYNC was sent (s)
    got: list[Any]  #: TpdoValues per drive (and a latch time, where the cell has one)
    n_got: int = 0
    t_sync: float = 0.0  #: the master's ``time.perf_counter()`` when the SYNC left (s)
    q_cmd: np.ndarray | None = None  #: the setpoint the drives applied at this SYNC, (n,) rad

    @property
    def complete(self) -> bool:
        return self.n_got == len(self.got)


class AnswerBook:
    """The open cycles and the TPDOs that answer them (thread-safe; see module docstring).

    :meth:`offer` runs in the bus receive thread and never blocks; the master opens,
    waits for and closes cycles.
    """

    def __init__(self, n: int, stamp_plausible_s: float = 10.0) -> None:
        self.n = n
        #: a stamp further than this (s) before the newest SYNC is taken as a foreign clock
        self.stamp_plausible_s = stamp_plausible_s
        self._cond = threading.Condition()
        self._current: CycleAnswers | None = None
        self._late: CycleAnswers | None = None
        self._newest_wall = -float("inf")

    def open(self, k: int, wall: float | None = None) -> tuple[CycleAnswers, CycleAnswers | None]:
        """Open cycle ``k`` (call just before sending its SYNC; ``wall`` defaults to now).

        Returns ``(new, late)``: ``late`` is the previous cycle if it was not closed yet
        (it keeps taking answers stamped before this SYNC until closed). A late cycle
        still open from before is closed and dropped: close it first.
        """
        with self._cond:
            late = self._current
            self._late = late
            new = CycleAnswers(k, time.time() if wall is None else wall, [None] * self.n)
            self._current = new
            self._newest_wall = new.wall
            return new, late

    def offer(self, index: int, values: TpdoValues | int, stamp: float) -> None:
        """A TPDO of slot ``index`` (a drive, or the cell's latch time) with bus time
        stamp ``stamp`` (s) arrived."""
        with self._cond:
            newest = self._newest_wall
            if stamp >= newest or newest - stamp >= self.stamp_plausible_s:
                target = self._current  # None: that cycle was handed out already
            elif self._late is not None and stamp >= self._late.wall:
                target = self._late
            else:
                return  # the answer to an older SYNC
            if target is None:
                return
            if target.got[index] is None:
                target.n_got += 1
            target.got[index] = values  # a repeated answer: the newest wins
            if target.complete:
                self._cond.notify_all()

    def wait(self, cycle: CycleAnswers, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` for every answer of ``cycle``; True when complete."""
        with self._cond:
            return self._cond.wait_for(lambda: cycle.complete, timeout=max(0.0, timeout_s))

    def close(self, cycle: CycleAnswers) -> list[Any]:
        """Stop taking answers for ``cycle``; its answers, ``None`` where a drive missed."""
        with self._cond:
            if self._current is cycle:
                self._current = None
            if self._late is cycle:
                self._late = None
            return list(cycle.got)

    def close_all(self) -> None:
        """Take no more answers for any cycle (the run ended)."""
        with self._cond:
            self._current = self._late = None

    def open_cycles(self) -> list[CycleAnswers]:
        """The cycles still taking answers, oldest first."""
        with self._cond:
            return [c for c in (self._late, self._current) if c is not None]
