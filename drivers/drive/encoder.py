"""Motor encoder counts <-> joint angle, with 32-bit wrap-around unwrapping.

CiA 402 position actual value (0x6064) and target position (0x607A) are INTEGER32 in
motor encoder counts; they wrap at +-2^31. :class:`EncoderUnwrapper` turns the stream
of raw values into an unbounded int64 count (a jump of more than 2^31 between two
readings is a wrap, never a motion) and converts counts to and from the joint angle::

    q = direction * 2*pi * (counts - offset_counts) / (counts_per_rev * gear_ratio)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["EncoderUnwrapper", "from_int32", "to_int32"]

_TWO32 = 1 << 32
_TWO31 = 1 << 31


def to_int32(counts: int) -> int:
    """Wrap an unbounded count into the INTEGER32 range the drive uses."""
    return ((int(counts) + _TWO31) % _TWO32) - _TWO31


def from_int32(raw: int) -> int:
    """Interpret any 32-bit pattern (signed or unsigned) as INTEGER32."""
    return to_int32(raw)


@dataclass
class EncoderUnwrapper:
    """Unwraps one drive's 32-bit position and converts it to joint radians.

    :param counts_per_rev: encoder counts per motor revolution (> 0).
    :param gear_ratio: motor revolutions per joint revolution (> 0).
    :param direction: +1 or -1, motor sense versus joint sense.
    :param offset_counts: unwrapped count at joint zero.
    """

    counts_per_rev: int
    gear_ratio: float
    direction: int = 1
    offset_counts: int = 0
    _last_raw: int | None = field(default=None, init=False, repr=False)
    _unwrapped: int = field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.counts_per_rev <= 0 or not self.gear_ratio > 0:
            raise ValueError("counts_per_rev and gear_ratio must be positive")
        if self.direction not in (1, -1):
            raise ValueError("direction must be +1 or -1")

    @property
    def counts_per_rad(self) -> float:
        """Motor counts per joint radian (always positive)."""
        return self.counts_per_rev * self.gear_ratio / (2.0 * math.pi)

    @property
    def last(self) -> int | None:
        """The last unwrapped count, ``None`` before the first :meth:`update`."""
        return None if self._last_raw is None else self._unwrapped

    def reset(self) -> None:
        """Forget the history: the next :meth:`update` starts a new unwrapped stream."""
        self._last_raw = None
        self._unwrapped = 0

    def update(self, raw_int32: int) -> int:
        """Feed one raw 0x6064 reading; return the unwrapped count (int64 range).

        The first reading is taken as it is (INTEGER32 value); each later one adds the
        shortest signed 32-bit difference to the previous reading.
        """
        raw = from_int32(raw_int32)
        if self._last_raw is None:
            self._unwrapped = raw
        else:
            self._unwrapped += to_int32(raw - self._last_raw)
        self._last_raw = raw
        return self._unwrapped

    def to_joint(self, counts: Any) -> Any:
        """Unwrapped counts (scalar or array) -> joint angle in rad (float / float64 array)."""
        c = np.asarray(counts, dtype=np.float64)
        q = self.direction * (c - float(self.offset_counts)) / self.counts_per_rad
        return float(q) if q.ndim == 0 else q

    def from_joint(self, q: Any) -> Any:
        """Joint angle in rad (scalar or array) -> unwrapped counts (int / int64 array), rounded."""
        qa = np.asarray(q, dtype=np.float64)
        c = np.rint(self.direction * qa * self.counts_per_rad) + self.offset_counts
        ci = c.astype(np.int64)
        return int(ci) if ci.ndim == 0 else ci

    def target_raw(self, q: float) -> int:
        """Joint angle -> the INTEGER32 target position (0x607A) that matches the drive's frame."""
        return to_int32(self.from_joint(q))
