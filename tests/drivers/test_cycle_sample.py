"""drivers.cycle.sample: the latch clock's unwrapping (the SYNC loop relies on it across the
32-bit wrap of 0x1013, about every 71.6 minutes of drive time)."""

from __future__ import annotations

from drivers.cycle.sample import LatchClock


def test_latch_clock_unwraps_across_the_32_bit_wrap() -> None:
    clock = LatchClock()
    assert clock.unwrap(0xFFFF_FF00) == 0xFFFF_FF00  # the first reading is taken as it is
    assert clock.unwrap(0x0000_0100) == 0xFFFF_FF00 + 0x200  # wrapped: still forward
    assert clock.unwrap(0x0000_0300) == 0xFFFF_FF00 + 0x400


def test_latch_clock_goes_back_on_a_reading_older_than_the_last() -> None:
    clock = LatchClock()
    clock.unwrap(0x0000_0100)
    assert clock.unwrap(0xFFFF_FF00) == 0x100 - 0x200  # half the range or more back: earlier
