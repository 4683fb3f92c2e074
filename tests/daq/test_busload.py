"""daq.busload: frame lengths and the layout's bus load."""

from __future__ import annotations

import pytest

from daq.busload import bus_load, frame_bits


def test_frame_bits() -> None:
    assert frame_bits(0, worst_case_stuffing=False) == 47
    assert frame_bits(8, worst_case_stuffing=False) == 111
    assert frame_bits(8) == 111 + 24  # 97 stuffable bits -> 24 stuff bits
    assert frame_bits(0) == 47 + 8
    with pytest.raises(ValueError):
        frame_bits(9)


def test_layout_load_six_drives() -> None:
    b = bus_load(6, 200.0, 1_000_000, heartbeat_period_ms=50)
    assert b.bits_per_cycle == 55 + 6 * (115 + 135)
    assert b.heartbeat_bits_per_s == pytest.approx(6 * 65 * 20)
    assert b.load == pytest.approx((1555 * 200 + 7800) / 1e6)
    assert b.max_rate_hz == pytest.approx((1e6 - 7800) / 1555)
    half = bus_load(6, 200.0, 500_000)
    assert half.max_rate_hz < b.max_rate_hz / 2
    nominal = bus_load(6, 200.0, 1_000_000, worst_case_stuffing=False)
    assert 760 < nominal.max_rate_hz < 780


def test_latch_frame_counter_and_master_heartbeat_count() -> None:
    base = bus_load(6, 200.0, 1_000_000, heartbeat_period_ms=50)
    cell = bus_load(6, 200.0, 1_000_000, heartbeat_period_ms=50, latch_bytes=4,
                    sync_counter=True, master_heartbeat_ms=20)
    # a 4-byte TPDO (47 + 32 + 16 stuff bits) and the counter byte in the SYNC (8 + 2)
    assert cell.bits_per_cycle == base.bits_per_cycle + 95 + 10
    assert cell.heartbeat_bits_per_s == pytest.approx(base.heartbeat_bits_per_s + 65 * 50)
    assert 590 < cell.max_rate_hz < base.max_rate_hz
