"""CAN bus load of the recording's PDO layout, from frame lengths.

CAN 2.0A data frame: 47 bits of overhead (SOF, 11-bit id, RTR, IDE, r0, DLC, 15-bit
CRC, delimiters, ACK, EOF, 3-bit intermission) plus ``8 * dlc`` data bits. Bit
stuffing applies to the ``34 + 8 * dlc`` bits from SOF to the end of the CRC; in the
worst case one stuff bit follows every four bits after the first, i.e.
``floor((34 + 8 * dlc - 1) / 4)`` extra bits.

Per SYNC cycle the layout is 1 SYNC (dlc 0) + n RPDO (6 bytes: target position +
controlword) + n TPDO (8 bytes: position + current + statusword); every drive also
sends a 1-byte heartbeat each ``heartbeat_period_ms``.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BusLoad", "bus_load", "frame_bits"]


def frame_bits(dlc: int, *, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire of one CAN 2.0A data frame with ``dlc`` data bytes (0..8)."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"CAN 2.0A frames carry 0..8 data bytes, not {dlc}")
    bits = 47 + 8 * dlc
    if worst_case_stuffing:
        bits += (34 + 8 * dlc - 1) // 4
    return bits


@dataclass(frozen=True)
class BusLoad:
    """Bus load of ``n`` drives at ``rate_hz`` on a ``bitrate`` bit/s bus."""

    n: int
    rate_hz: float
    bitrate: int
    bits_per_cycle: int
    heartbeat_bits_per_s: float

    @property
    def load(self) -> float:
        """Fraction of the bus time used (1.0 = saturated)."""
        return (self.bits_per_cycle * self.rate_hz + self.heartbeat_bits_per_s) / self.bitrate

    @property
    def max_rate_hz(self) -> float:
        """Highest SYNC rate at which the layout still fits on the bus (100 % load)."""
        return (self.bitrate - self.heartbeat_bits_per_s) / self.bits_per_cycle


def bus_load(
    n: int,
    rate_hz: float,
    bitrate: int,
    *,
    rpdo_bytes: int = 6,
    tpdo_bytes: int = 8,
    heartbeat_period_ms: float = 50.0,
    worst_case_stuffing: bool = True,
) -> BusLoad:
    """Bus load of the recording layout (see the module docstring)."""
    per_cycle = frame_bits(0, worst_case_stuffing=worst_case_stuffing) + n * (
        frame_bits(rpdo_bytes, worst_case_stuffing=worst_case_stuffing)
        + frame_bits(tpdo_bytes, worst_case_stuffing=worst_case_stuffing)
    )
    hb = 0.0
    if heartbeat_period_ms > 0:
        hb_frame = frame_bits(1, worst_case_stuffing=worst_case_stuffing)
        hb = n * hb_frame * 1000.0 / heartbeat_period_ms
    return BusLoad(n=n, rate_hz=rate_hz, bitrate=bitrate, bits_per_cycle=per_cycle,
                   heartbeat_bits_per_s=hb)
