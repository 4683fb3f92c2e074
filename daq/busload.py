"""CAN bus load of the recording's PDO layout, from frame lengths.

CAN 2.0A data frame: 47 bits of overhead (SOF, 11-bit id, RTR, IDE, r0, DLC, 15-bit
CRC, delimiters, ACK, EOF, 3-bit intermission) plus ``8 * dlc`` data bits. Bit
stuffing applies to the ``34 + 8 * dlc`` bits from SOF to the end of the CRC; in the
worst case one stuff bit follows every four bits after the first, i.e.
``floor((34 + 8 * dlc - 1) / 4)`` extra bits.

Per SYNC cycle the layout is 1 SYNC (dlc 0, or 1 with the SYNC counter 0x1019) + n RPDO
(6 bytes: target position + controlword) + n TPDO (8 bytes: position + current +
statusword) + the latch frame: one drive's TPDO2 with its 0x1013 clock (4 bytes), where
the cell has one (``drivers.cell.drive_cell``: the sample's time). Every drive also sends a 1-byte
heartbeat each ``heartbeat_period_ms``, and the master its own each
``master_heartbeat_ms`` (``[supervision]``).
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
    latch_bytes: int = 0,
    sync_counter: bool = False,
    heartbeat_period_ms: float = 50.0,
    master_heartbeat_ms: float = 0.0,
    worst_case_stuffing: bool = True,
) -> BusLoad:
    """Bus load of the recording layout (see the module docstring). ``latch_bytes``: the
    latch frame's data bytes (0: no latch frame); ``master_heartbeat_ms`` 0: the master
    sends no heartbeat."""
    stuff = worst_case_stuffing
    per_cycle = frame_bits(1 if sync_counter else 0, worst_case_stuffing=stuff) + n * (
        frame_bits(rpdo_bytes, worst_case_stuffing=stuff)
        + frame_bits(tpdo_bytes, worst_case_stuffing=stuff)
    )
    if latch_bytes:
        per_cycle += frame_bits(latch_bytes, worst_case_stuffing=stuff)
    hb = 0.0
    hb_frame = frame_bits(1, worst_case_stuffing=stuff)
    if heartbeat_period_ms > 0:
        hb = n * hb_frame * 1000.0 / heartbeat_period_ms
    if master_heartbeat_ms > 0:
        hb += hb_frame * 1000.0 / master_heartbeat_ms
    return BusLoad(n=n, rate_hz=rate_hz, bitrate=bitrate, bits_per_cycle=per_cycle,
                   heartbeat_bits_per_s=hb)
