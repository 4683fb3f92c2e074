"""CiA 301 / CiA 402 emergency (EMCY) error codes and their explanations.

:func:`explain` gives the most specific text known for a 16-bit EMCY error code: an
exact CiA 402 code first (e.g. ``0x8611`` following error), then the code's CiA 301
class (``0x2xxx`` current, ``0x3xxx`` voltage, ...). :func:`decode` unpacks the 8-byte
EMCY frame.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

__all__ = ["EMCY_CODES", "EmcyFrame", "decode", "explain"]

#: Exact codes (CiA 301 and the CiA 402 drive profile).
EMCY_CODES: dict[int, str] = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2100: "current on device input side",
    0x2200: "current inside the device",
    0x2300: "current on device output side",
    0x2310: "continuous over-current",
    0x2311: "continuous over-current (device internal)",
    0x2312: "continuous over-current (motor)",
    0x2320: "short circuit or earth leakage",
    0x2330: "earth leakage",
    0x2340: "short circuit",
    0x3100: "mains voltage",
    0x3110: "mains over-voltage",
    0x3120: "mains under-voltage",
    0x3130: "phase failure",
    0x3200: "voltage inside the device",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x3230: "load error",
    0x3300: "output voltage",
    0x4000: "temperature",
    0x4100: "ambient temperature",
    0x4200: "device temperature",
    0x4210: "excess temperature device",
    0x4300: "drive temperature",
    0x4310: "excess temperature drive",
    0x4400: "supply temperature",
    0x5000: "device hardware",
    0x5100: "supply",
    0x5200: "control",
    0x5300: "operating unit",
    0x5400: "power section",
    0x5410: "output stages",
    0x5441: "contact 1 (safe torque off) open",
    0x5500: "data storage",
    0x6000: "device software",
    0x6100: "internal software",
    0x6200: "user software",
    0x6300: "data record",
    0x6320: "parameter error",
    0x7000: "additional modules",
    0x7100: "power",
    0x7110: "brake chopper",
    0x7120: "motor",
    0x7121: "motor blocked",
    0x7300: "sensor",
    0x7303: "resolver 1 fault",
    0x7305: "incremental sensor 1 (encoder) fault",
    0x7306: "incremental sensor 2 (encoder) fault",
    0x7500: "communication",
    0x7510: "serial interface 1",
    0x8000: "monitoring",
    0x8100: "communication",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off",
    0x8141: "bus off",
    0x8150: "CAN-ID collision",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x8300: "torque control",
    0x8311: "excess torque",
    0x8400: "velocity speed controller",
    0x8500: "position controller",
    0x8600: "positioning controller",
    0x8611: "following error",
    0x8612: "reference limit",
    0x8700: "sync controller",
    0x9000: "external error",
    0xF000: "additional functions",
    0xFF00: "device specific",
}

#: Classes by mask, tried in order when no exact code matches.
_CLASSES: tuple[tuple[int, int, str], ...] = (
    (0x2000, 0xF000, "current"),
    (0x3000, 0xF000, "voltage"),
    (0x4000, 0xF000, "temperature"),
    (0x5000, 0xFF00, "device hardware"),
    (0x6000, 0xF000, "device software"),
    (0x7000, 0xFF00, "additional modules"),
    (0x8000, 0xF000, "monitoring"),
    (0x9000, 0xFF00, "external error"),
    (0xF000, 0xFF00, "additional functions"),
    (0xFF00, 0xFF00, "device specific"),
    (0x1000, 0xFF00, "generic error"),
)


def explain(code: int) -> str:
    """Human-readable meaning of a 16-bit EMCY error code (``"unknown error code"`` if none)."""
    code &= 0xFFFF
    if code in EMCY_CODES:
        return EMCY_CODES[code]
    for base in (code & 0xFFF0, code & 0xFF00):
        if base in EMCY_CODES:
            return f"{EMCY_CODES[base]} (sub-code 0x{code:04X})"
    for value, mask, text in _CLASSES:
        if code & mask == value:
            return text
    return "unknown error code"


@dataclass(frozen=True)
class EmcyFrame:
    """One EMCY frame: error code, error register (0x1001) and 5 vendor bytes."""

    code: int
    register: int
    data: bytes

    @property
    def is_reset(self) -> bool:
        """True for the "error reset / no error" frame (code 0x00xx)."""
        return self.code & 0xFF00 == 0

    @property
    def explanation(self) -> str:
        return explain(self.code)


_EMCY = struct.Struct("<HB5s")


def decode(payload: bytes) -> EmcyFrame:
    """Unpack an EMCY payload (shorter payloads are zero-padded to 8 bytes)."""
    code, register, data = _EMCY.unpack(bytes(payload[:8]).ljust(8, b"\0"))
    return EmcyFrame(code, register, data)
