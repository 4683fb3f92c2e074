"""Bringing a cell's drives up: the steps :class:`drivers.cell.drive_cell.DriveCell` takes before
its
SYNC loop runs.

- :func:`stamp_mode_of`: how TPDOs will be filed to SYNC cycles on this bus
  (:class:`drivers.cycle.answers.StampMode`), from the backend's kind of stamps.
- :func:`wait_for_boot`: NMT reset communication, the boot-ups, an SDO probe of a drive that
  sent none, and :class:`~drivers.errors.BusSilent` saying what the bus did carry
  (:mod:`drivers.bus.health`) when a drive answers neither.
- :func:`latch_drive_of`, :func:`answer_rank`: which drive sends its latch time (0x1013,
  TPDO2) and the order the answers come on the wire (:mod:`drivers.cycle.answers`).
- :func:`commission_drives`: identity checks and DCF downloads (:mod:`drivers.drive.commissioning`),
  then per drive CSP, PDO layout, factor group (:meth:`Cia402Drive.configure`) and the
  supervision (:func:`drivers.cell.supervision.configure_supervision`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence

from drivers.bus import backend_class
from drivers.bus.health import BusHealth, silent_bus_message
from drivers.cell.heartbeat import HeartbeatWatchdog
from drivers.cell.supervision import SupervisionSpec, configure_supervision
from drivers.cycle.answers import StampMode
from drivers.drive.cia402 import Cia402Drive
from drivers.drive.commissioning import commission, prepare_drive
from drivers.drive.pdo import has_latch_time
from drivers.errors import BusSilent, ConfigurationError, SdoError
from drivers.spec import BusSpec

__all__ = [
    "answer_rank",
    "commission_drives",
    "echo_capable",
    "latch_drive_of",
    "stamp_mode_of",
    "wait_for_boot",
]

log = logging.getLogger(__name__)

NMT_RESET_COMMUNICATION = 0x82


def stamp_mode_of(bus: BusSpec, *, echo: bool = False) -> StampMode:
    """How TPDOs are filed on this bus: by the SYNC's own echo where the backend
    gives one (where it echoes only on request, :attr:`BusBackend.ECHO_BY_DEFAULT` false,
    only with ``echo``: the SYNC comes from the bus, :mod:`drivers.cycle.producer`), by
    arrival rules where stamps are arrival times, else by host time. The bus option
    ``receive_own_messages`` given explicitly wins."""
    try:
        cls = backend_class(bus.interface)
    except ConfigurationError:
        return StampMode.HOST  # connect() will say what is wrong with the name
    if cls.STAMPS == "arrival":
        return StampMode.ARRIVAL
    if cls.OWN_ECHO and bus.options.get("receive_own_messages", cls.ECHO_BY_DEFAULT or echo):
        return StampMode.BUS
    return StampMode.HOST


def echo_capable(bus: BusSpec) -> bool:
    """The bus's backend can hand the master's own frames back (``OWN_ECHO``)."""
    try:
        return backend_class(bus.interface).OWN_ECHO
    except ConfigurationError:
        return False


def wait_for_boot(drives: Sequence[Cia402Drive], watchdog: HeartbeatWatchdog,
                  health: BusHealth, bus: BusSpec, timeout_s: float) -> None:
    """NMT reset communication to every drive and wait up to ``timeout_s`` for the
    boot-ups; a drive that sent none must at least answer an SDO read of 0x1000.

    :raises BusSilent: some drive answered neither (the sentence says what was heard).
    :raises SdoError: a drive answered with an SDO abort.
    """
    watchdog.clear_bootup()
    health.mark()
    t0 = time.perf_counter()
    for d in drives:
        d.node.nmt.send_command(NMT_RESET_COMMUNICATION)
    silent = watchdog.wait_bootup(timeout_s)
    unanswered: list[int] = []
    for d in drives:
        if d.node_id in silent:  # no boot-up (heartbeat off?): it must answer SDO at least
            log.info("drive %d sent no boot-up; probing it by SDO", d.node_id)
            try:
                d.sdo_read(0x1000)
            except SdoError as exc:
                if exc.abort_code is not None:
                    raise
                unanswered.append(d.node_id)
    if unanswered:
        heard = health.heard()
        raise BusSilent(
            silent_bus_message(bus, unanswered, [d.node_id for d in drives], heard,
                               time.perf_counter() - t0),
            node_id=unanswered[0] if len(unanswered) == 1 else None,
            heard=heard.describe())
    health.stop_counting()


def latch_drive_of(drives: Sequence[Cia402Drive]) -> int | None:
    """Index of the drive that sends its latch time (0x1013) in TPDO2: the first that can;
    one drive only, as every extra frame per SYNC costs bus time. None: none can."""
    return next((i for i, d in enumerate(drives) if has_latch_time(d.od)), None)


def answer_rank(drives: Sequence[Cia402Drive], latch_drive: int | None) -> list[int]:
    """The COB-IDs of the answers to one SYNC in their order on the wire: each drive's
    TPDO1, then the latch drive's TPDO2."""
    rank = [0x180 + d.node_id for d in drives]
    if latch_drive is not None:
        rank.append(0x280 + drives[latch_drive].node_id)
    return rank


def commission_drives(
    drives: Sequence[Cia402Drive],
    period_s: float,
    *,
    heartbeat_period_ms: int,
    sync_counter: int,
    latch_drive: int | None,
    supervision: SupervisionSpec,
    consumer_subs: dict[int, int],
    keep_warning: Callable[[int, str, str], None],
) -> None:
    """Every identity checked before anything is written, then each DCF downloaded; then
    per drive (PRE-OPERATIONAL) CSP at ``period_s``, its PDOs, heartbeat, SYNC counter and
    factor group, and its side of the supervision. ``keep_warning(node_id, kind, text)``
    gets what a drive cannot do (kinds ``units``, ``supervision``); ``consumer_subs`` the
    0x1016 sub-index written per node id."""
    plans = [prepare_drive(d) for d in drives]
    for d, plan in zip(drives, plans, strict=True):
        commission(d, plan)
    for i, d in enumerate(drives):
        d.configure(period_s, heartbeat_period_ms, sync_counter=sync_counter,
                    latch_time=i == latch_drive)
        for text in d.notes:
            keep_warning(d.node_id, "units", text)
        for text in configure_supervision(
                d, supervision, period_s,
                quick_stop_decel_rad_s2=d.joint.quick_stop_decel or d.joint.ddq_max,
                counts_per_unit=d.units.counts_per_unit, consumer=consumer_subs):
            keep_warning(d.node_id, "supervision", text)
