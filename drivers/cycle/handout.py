"""Handing one closed SYNC cycle out as a :class:`~drivers.cycle.sample.CycleSample`.

:class:`HandOut` is shared by both ways a :class:`~drivers.cycle.loop.SyncLoop` runs: the
master sending SYNC itself, and locked to the echo of a SYNC the bus produces
(:mod:`drivers.cycle.echo_loop`).

A hand-out closes the cycle in its :class:`~drivers.cycle.answers.AnswerBook`, assembles the
sample (latch time unwrapped, bus stamp relative to the first), keeps the per-drive counts
of consecutive missing and clipped answers, calls ``on_sample`` in the loop's thread, and
then runs the loop's checks on it (:mod:`drivers.cycle.checks`), which raise to end the run.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

from drivers.cycle.answers import AnswerBook, CycleAnswers
from drivers.cycle.sample import CycleSample, LatchClock, assemble_sample
from drivers.drive.cia402 import Cia402Drive

__all__ = ["HandOut", "SampleCheck"]

#: the loop's checks after ``on_sample``: ``check(sample, prev_cmd, missing, clipping)``,
#: ``prev_cmd`` the previous sample's setpoint ((n,) rad, None at the first), ``missing``
#: and ``clipping`` per drive the consecutive cycles without an answer / at the clip limit
SampleCheck = Callable[[CycleSample, "np.ndarray | None", np.ndarray, np.ndarray], None]


class HandOut:
    """Hands closed cycles out in cycle order (see module docstring); one per run.

    :param book: where the cycles' answers are filed.
    :param drives: the cell's drives, in joint order.
    :param latch_drive: index of the drive whose latch time (0x1013) fills the book's
        extra slot after the drives, or None.
    :param latch_clock: unwraps that latch time.
    :param on_sample: the caller's hook, called once per cycle.
    :param check: the loop's checks of each sample (:data:`SampleCheck`).
    :param prev_cmd: the setpoint in force before the run's first cycle ((n,) rad) or None.
    :param progress: ``progress(done, total)`` after each sample, or None.
    :param total: the ``total`` given to ``progress``.
    """

    def __init__(self, book: AnswerBook, drives: Sequence[Cia402Drive],
                 latch_drive: int | None, latch_clock: LatchClock,
                 on_sample: Callable[[CycleSample], None], check: SampleCheck,
                 prev_cmd: np.ndarray | None,
                 progress: Callable[[int, int], None] | None = None, total: int = 0) -> None:
        n = len(drives)
        self.book = book
        self.drives = drives
        self.latch_drive = latch_drive
        self.latch_clock = latch_clock
        self.on_sample = on_sample
        self.check = check
        self.progress = progress
        self.total = total
        self.prev_cmd = prev_cmd
        self.done = 0  #: samples handed out
        self.invalid = 0  #: of which not valid
        self.missing = np.zeros(n, dtype=int)
        self.clipping = np.zeros(n, dtype=int)
        self.t_first = 0.0  #: the loop's clock at the run's first SYNC (s); set by the loop
        #: the sample's ``t`` is the SYNC's echo stamp (relative to the first) instead of the
        #: loop's clock: with the SYNC from the bus, the slots the sender kept, not when the
        #: receive thread got round to their echoes
        self.t_from_bus = False
        #: inside a hand-out: an exception from in there must not hand out again
        self.active = False
        self._bus_first: float | None = None
        self._latch_first: int | None = None

    def __call__(self, c: CycleAnswers, setpoint: int | None = None) -> CycleSample:
        """Hand cycle ``c`` out (``c.q_cmd`` is the setpoint in force at its SYNC).
        ``setpoint``: the index of that setpoint where it differs from ``c.k`` (it goes to
        :attr:`CycleSample.setpoint` and to ``progress``)."""
        got = self.book.close(c)
        self.active = True
        q_cmd = c.q_cmd
        assert q_cmd is not None
        t_latch = math.nan
        if self.latch_drive is not None:
            raw = got.pop()
            if raw is not None:
                us = self.latch_clock.unwrap(int(raw))
                if self._latch_first is None:
                    self._latch_first = us
                t_latch = (us - self._latch_first) * 1e-6
        t_bus = math.nan
        if c.bus_t is not None:
            if self._bus_first is None:
                self._bus_first = c.bus_t
            t_bus = c.bus_t - self._bus_first
        t = t_bus if self.t_from_bus and c.bus_t is not None else c.t_sync - self.t_first
        sample = assemble_sample(self.drives, c.k, t, q_cmd, got, t_latch, t_bus, c.any_stale)
        self.done += 1
        self.invalid += not sample.valid
        # a stale slot (an answer that could belong to two cycles) is no silent drive
        self.missing = np.where([g is None and not st for g, st in zip(got, c.stale,
                                                                       strict=False)],
                                self.missing + 1, 0)
        self.clipping = np.where([g is not None and d.clipped(g)
                                  for d, g in zip(self.drives, got, strict=True)],
                                 self.clipping + 1, 0)
        if self.clipping.any():
            sample = dataclasses.replace(sample, clipped=True)
        if setpoint is not None:
            sample = dataclasses.replace(sample, setpoint=setpoint)
        self.on_sample(sample)
        self.check(sample, self.prev_cmd, self.missing, self.clipping)
        self.prev_cmd = q_cmd
        if self.progress is not None:
            self.progress((c.k if setpoint is None else setpoint) + 1, self.total)
        self.active = False
        return sample
