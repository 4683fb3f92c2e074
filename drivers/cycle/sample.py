"""What one SYNC cycle gives the master: :class:`CycleSample`, and how it is assembled.

:func:`assemble_sample` turns the TPDO answers the :class:`~drivers.cycle.answers.AnswerBook`
filed to one cycle into a :class:`CycleSample` (joint side, SI; NaN where a drive did not
answer, its last known counts and statusword kept); :class:`LatchClock` unwraps the
reference drive's 32-bit latch time (0x1013, µs); :class:`RunSummary` holds the statistics
of one :meth:`drivers.cell.drive_cell.DriveCell.run`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.drive.cia402 import Cia402Drive
from drivers.drive.pdo import TpdoValues

__all__ = ["CycleSample", "LatchClock", "RunSummary", "assemble_sample"]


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
    #: index of the setpoint in force at this SYNC (the lowest over the drives) where it
    #: is not ``cycle``: with the SYNC produced by the bus a late master leaves setpoints
    #: held for several SYNCs (:mod:`drivers.cycle.echo_loop`); None: it is ``cycle``
    setpoint: int | None = None

    @property
    def setpoint_index(self) -> int:
        """Index of the setpoint in force at this SYNC (``setpoint``, else ``cycle``)."""
        return self.cycle if self.setpoint is None else self.setpoint


@dataclass(frozen=True)
class RunSummary:
    """Statistics of one :meth:`DriveCell.run` (jitter: actual minus scheduled SYNC time, s)."""

    cycles: int
    lost_cycles: int  # SYNC slots skipped because the loop was late by a whole period
    invalid_rows: int  # samples with valid=False
    sync_jitter_mean_s: float
    sync_jitter_std_s: float
    sync_jitter_max_s: float
    #: the cycles k whose SYNC came right after skipped slots (one entry per skip, however
    #: many slots it skipped): where in the run the loop was late by a whole period
    skipped_before: tuple[int, ...] = ()
    #: SYNCs at which some drive held the previous setpoint because the master had not
    #: written the next one in time (SYNC produced by the bus only; the loop-produced SYNC
    #: waits for its setpoint instead)
    held_setpoints: int = 0


def assemble_sample(drives: Sequence[Cia402Drive], k: int, t: float, q_cmd: np.ndarray,
                    got: Sequence[TpdoValues | None], t_latch: float = math.nan,
                    t_bus: float = math.nan, stale: bool = False) -> CycleSample:
    """Cycle ``k``'s sample from each drive's answer ``got[i]`` (None: it did not answer),
    converted by the drive (:meth:`Cia402Drive.convert`); arrays read-only."""
    n = len(drives)
    q = np.full(n, np.nan)
    enc = np.zeros(n, dtype=np.int64)
    cur = np.full(n, np.nan)
    tau = np.full(n, np.nan)
    status = np.zeros(n, dtype=np.uint16)
    for i, (d, v) in enumerate(zip(drives, got, strict=True)):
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


class LatchClock:
    """The reference drive's latch time (0x1013: µs, 32-bit, wrapping) unwrapped, for
    answers handed out in cycle order."""

    def __init__(self) -> None:
        self._raw: int | None = None  # last latch time seen (µs, wrapping)
        self._acc = 0  # unwrapped latch time (µs)

    def unwrap(self, raw: int) -> int:
        """Latch time ``raw`` (µs, 32-bit wrapping) -> unwrapped µs (cycles in order)."""
        if self._raw is None:
            self._acc = raw
        else:
            delta = (raw - self._raw) & 0xFFFFFFFF
            self._acc += delta - (1 << 32) if delta >= 1 << 31 else delta
        self._raw = raw
        return self._acc
