"""CiA 305 LSS, master side: find and set a fresh drive's node id and bit rate.

Through canopen's :class:`canopen.lss.LssMaster`. :func:`inquire` switches every LSS slave
into the configuration state and asks for the identity and node id: meant for a bus with
one fresh drive on it (several would answer at once). :func:`configure` addresses one drive
by its full identity (switch state selective: only that drive listens), sets its node id
and, optionally, its bit rate, stores them, and switches every slave back to waiting. The
new values take effect at the drive's next power-on.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass

import can
import canopen
from canopen.lss import LssError, LssMaster

from drivers.bus import open_bus
from drivers.errors import BusError, ConfigurationError, DriveError
from drivers.spec import BusSpec

__all__ = ["BIT_TIMING_INDEX", "LssIdentity", "configure", "inquire"]

log = logging.getLogger(__name__)

#: CiA 305 bit timing table 0: bit/s -> index
BIT_TIMING_INDEX = {1_000_000: 0, 800_000: 1, 500_000: 2, 250_000: 3, 125_000: 4, 50_000: 6,
                    20_000: 7, 10_000: 8}


@dataclass(frozen=True)
class LssIdentity:
    """A drive's LSS address (0x1018 sub 1..4) and, when inquired, its node id."""

    vendor_id: int
    product_code: int
    revision_number: int
    serial_number: int
    node_id: int | None = None


@contextlib.contextmanager
def _lss(bus: BusSpec, timeout_s: float) -> Iterator[LssMaster]:
    raw = open_bus(bus)
    network = canopen.Network(raw)
    try:
        network.connect()
    except (can.CanError, OSError) as exc:
        raw.shutdown()
        raise BusError(f"cannot open {bus.interface} {bus.channel!r}: {exc}") from exc
    network.lss.RESPONSE_TIMEOUT = timeout_s
    try:
        yield network.lss
    finally:
        with contextlib.suppress(LssError, can.CanError, OSError):
            network.lss.send_switch_state_global(network.lss.WAITING_STATE)
        with contextlib.suppress(can.CanError, OSError):
            network.disconnect()


def inquire(bus: BusSpec, *, timeout_s: float = 0.5) -> LssIdentity:
    """The identity and node id of the (single) LSS slave on ``bus``.

    :raises DriveError: no LSS slave answered.
    """
    with _lss(bus, timeout_s) as lss:
        lss.send_switch_state_global(lss.CONFIGURATION_STATE)
        try:
            parts = [lss.inquire_lss_address(cs) for cs in (0x5A, 0x5B, 0x5C, 0x5D)]
            node_id = lss.inquire_node_id()
        except LssError as exc:
            raise DriveError(
                f"no LSS slave answered on {bus.interface} {bus.channel!r} at {bus.bitrate} "
                f"bit/s ({exc}): is the drive powered, does it support LSS, is the bit rate "
                "right?") from exc
    return LssIdentity(parts[0], parts[1], parts[2], parts[3], node_id=int(node_id))


def configure(bus: BusSpec, identity: LssIdentity, node_id: int, *,
              bitrate: int | None = None, timeout_s: float = 0.5) -> None:
    """Give the drive with ``identity`` the node id ``node_id`` (and ``bitrate``), stored.

    :raises ConfigurationError: a node id or bit rate LSS cannot set.
    :raises DriveError: no drive has that identity, or it refused a value.
    """
    if not 1 <= node_id <= 127:
        raise ConfigurationError(f"a node id is 1..127, not {node_id}")
    if bitrate is not None and bitrate not in BIT_TIMING_INDEX:
        raise ConfigurationError(
            f"LSS sets the bit rates {sorted(BIT_TIMING_INDEX)} bit/s, not {bitrate}")
    who = (f"vendor 0x{identity.vendor_id:08X}, product 0x{identity.product_code:08X}, "
           f"revision 0x{identity.revision_number:08X}, serial 0x{identity.serial_number:08X}")
    with _lss(bus, timeout_s) as lss:
        try:
            lss.send_switch_state_selective(identity.vendor_id, identity.product_code,
                                            identity.revision_number, identity.serial_number)
        except LssError as exc:
            raise DriveError(f"no drive with {who} answered LSS ({exc})") from exc
        try:
            lss.configure_node_id(node_id)
            if bitrate is not None:
                lss.configure_bit_timing(BIT_TIMING_INDEX[bitrate])
            lss.store_configuration()
        except LssError as exc:
            raise DriveError(f"the drive with {who} refused the LSS configuration "
                             f"({exc})") from exc
    log.info("LSS: %s now has node id %d%s (from its next power-on)", who, node_id,
             "" if bitrate is None else f", {bitrate} bit/s")
