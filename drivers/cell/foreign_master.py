"""Another master on our bus: heard before our first frame, or seen in our run (:class:`BusWatch`).

A file lock (:mod:`daq.lock`) keeps two recorders of one PC off one channel; it cannot
see a second PC, or a test tool, on the same wire. So :class:`drivers.cell.drive_cell.DriveCell`
listens before it sends its first NMT, SDO or SYNC frame (:meth:`BusWatch.listen`, a
window of :attr:`DriveCell.LISTEN_MIN_S` and :attr:`DriveCell.LISTEN_HEARTBEAT_PERIODS`
heartbeat periods) and refuses, nothing sent, with :class:`ForeignMaster` when it heard
another master at work:

- a SYNC (COB-ID 0x080): only a master sends it;
- an RPDO (0x200/0x300/0x400/0x500 + node id) addressed to one of our drives;
- a heartbeat on the master's own node id (0x700 + ``supervision.master_node_id``);
- one of our drives OPERATIONAL (its heartbeat) while that SYNC runs: it is someone
  else's cycle (named in the sentence; a drive left OPERATIONAL by a master that died, with
  no SYNC, is no refusal: the NMT reset takes it back).

During the run (:meth:`BusWatch.arm`) a SYNC frame this master did not send is a fault,
:class:`ForeignMaster` (stop reason ``foreign_master``): two masters' setpoints and SYNCs
interleaved are no recording, and a drive may follow either. Which SYNC frames are ours:

- a frame the backend marks as sent from this host (``is_rx`` false: python-can's own
  echoes on SocketCAN and ``virtual``, a SocketCAN broadcast manager's frames too); once
  the bus has marked one SYNC so, every SYNC it hands over as received is someone else's
  (the rules below are for adapters that echo without marking);
- with echoes on (:attr:`StampMode.BUS`, the SYNC from the loop) one frame per SYNC we sent
  and whose echo is still due (:meth:`BusWatch.sent_sync`), for adapters that echo without
  marking;
- with the SYNC produced by the bus (``sync_producer = "bus"``: the adapter sends it, the
  host never does) the frames the producer's period allows since the run began, plus
  :attr:`BusWatch.BUS_SYNC_SLACK`; more is someone else's. A slower foreign master hidden
  in that budget is caught by the listening window at the next start, not in the run.

Without echoes every SYNC received is someone else's: the bus never hands ours back.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Iterable

import can

from drivers.errors import ForeignMaster

__all__ = ["BusWatch", "ForeignMaster"]

log = logging.getLogger(__name__)

SYNC_COB_ID = 0x080
_RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
_HEARTBEAT_BASE = 0x700
_NMT_OPERATIONAL = 0x05


def _ids(ids: Iterable[int]) -> str:
    return ", ".join(str(i) for i in sorted(ids))


class BusWatch(can.Listener):
    """Listens for another master (see the module docstring). A python-can listener: put it
    in the canopen network's ``listeners`` before ``connect()``.

    :param node_ids: our drives' node ids.
    :param master_node_id: the node id our master heartbeat carries.
    :param where: names the bus in sentences (``the CAN bus (slcan 'socket://…')``).
    :param on_foreign: called once (receive thread) with the fault when the armed run sees
        a SYNC it did not send.
    """

    #: SYNC frames beyond the bus producer's period budget before one is taken as foreign
    BUS_SYNC_SLACK: int = 5

    def __init__(self, node_ids: Iterable[int], master_node_id: int, where: str,
                 on_foreign: Callable[[ForeignMaster], None]) -> None:
        self.node_ids = frozenset(node_ids)
        self.master_node_id = int(master_node_id)
        self.where = where
        self.on_foreign = on_foreign
        self._rpdo_ids = {base + n: n for base in _RPDO_BASES for n in self.node_ids}
        self._lock = threading.Lock()
        self._heard = threading.Event()
        self._syncs = 0
        self._rpdos: collections.Counter[int] = collections.Counter()
        self._master_beats = 0
        self._operational: set[int] = set()
        self._armed = False
        self._echo_expected = False
        self._pending_echoes = 0
        self._bus_period_s: float | None = None
        self._t_armed = 0.0
        self._bus_syncs = 0
        self._reported = False
        self._marks_echoes = False  # a SYNC echo came marked (is_rx false)
        #: foreign SYNC frames seen during the armed run
        self.foreign_syncs = 0

    # ------------------------------------------------------------------ before talking
    def listen(self, window_s: float) -> None:
        """Wait up to ``window_s`` for any sign of another master; refuse at the first.

        :raises ForeignMaster: one sentence: what was heard, that nothing was sent.
        """
        t0 = time.perf_counter()
        if self._heard.wait(window_s):
            with self._lock:
                what = self._evidence()
            waited = time.perf_counter() - t0
            raise ForeignMaster(
                f"another master is active on {self.where}: heard {what} within "
                f"{waited * 1e3:.0f} ms of listening; nothing was sent (stop the other "
                "master, or check that no other PC or tool drives this bus)")
        if self._operational:
            log.info("drives %s are OPERATIONAL without any SYNC (left so by an earlier "
                     "master?); the NMT reset takes them back", _ids(self._operational))

    def _evidence(self) -> str:
        parts = []
        if self._syncs:
            parts.append(f"{self._syncs} SYNC frame{'s' * (self._syncs > 1)} (0x080)")
        if self._rpdos:
            cobs = ", ".join(f"0x{c:03X}" for c in sorted(self._rpdos))
            drives = _ids({self._rpdo_ids[c] for c in self._rpdos})
            parts.append(f"RPDOs to our drive{'s' * (len(self._rpdos) > 1)} {drives} ({cobs})")
        if self._master_beats:
            parts.append(f"a master heartbeat on node {self.master_node_id} "
                         f"(0x{_HEARTBEAT_BASE + self.master_node_id:03X})")
        if self._operational and self._syncs:
            parts.append(f"drive{'s' * (len(self._operational) > 1)} "
                         f"{_ids(self._operational)} already OPERATIONAL under that SYNC")
        return ", ".join(parts)

    # ------------------------------------------------------------------ during the run
    def arm(self, *, echo_expected: bool) -> None:
        """From now on (right after :meth:`listen`) a SYNC we did not send is a fault.

        :param echo_expected: the bus hands our own frames back (:attr:`StampMode.BUS`).
        """
        with self._lock:
            self._armed = True
            self._echo_expected = bool(echo_expected)
            self._pending_echoes = 0

    def bus_producer(self, period_s: float | None) -> None:
        """The bus's own producer sends the SYNC from now on at ``period_s`` (None: it
        stopped); its frames within that period's budget are ours."""
        with self._lock:
            self._bus_period_s = period_s
            self._t_armed = time.perf_counter()
            self._bus_syncs = 0

    def disarm(self) -> None:
        with self._lock:
            self._armed = False

    def sent_sync(self) -> None:
        """The master is about to send one SYNC (its echo, where one comes, is ours)."""
        if self._echo_expected:
            with self._lock:
                self._pending_echoes += 1

    def _ours(self) -> bool:
        """Under the lock: is this received SYNC (marked received) one of ours?"""
        if self._marks_echoes:  # this bus marks our frames: an unmarked SYNC is not ours
            return False
        if self._pending_echoes > 0:
            self._pending_echoes -= 1
            return True
        if self._bus_period_s:
            budget = (time.perf_counter() - self._t_armed) / self._bus_period_s
            self._bus_syncs += 1
            return self._bus_syncs <= budget + 1 + self.BUS_SYNC_SLACK
        return False

    # ------------------------------------------------------------------ the listener
    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_extended_id:
            return  # not a CANopen frame
        cid = msg.arbitration_id
        if not msg.is_rx:  # one this host sent
            if cid == SYNC_COB_ID and self._armed:
                self._marks_echoes = True
            return
        if self._armed:
            if cid != SYNC_COB_ID:
                return
            with self._lock:
                if self._ours():
                    return
                self.foreign_syncs += 1
                report = not self._reported
                self._reported = True
            if report:
                self.on_foreign(ForeignMaster(
                    f"a SYNC this master did not send appeared on {self.where}: another "
                    "master is active on the bus; every drive was stopped"))
            return
        with self._lock:
            if cid == SYNC_COB_ID:
                self._syncs += 1
            elif cid in self._rpdo_ids:
                self._rpdos[cid] += 1
            elif cid == _HEARTBEAT_BASE + self.master_node_id and self.master_node_id not in \
                    self.node_ids:
                self._master_beats += 1
            elif cid - _HEARTBEAT_BASE in self.node_ids:
                if msg.data and msg.data[0] & 0x7F == _NMT_OPERATIONAL:
                    self._operational.add(cid - _HEARTBEAT_BASE)
                return
            else:
                return
        self._heard.set()

    def on_error(self, exc: Exception) -> None:  # the bus's own errors: BusHealth's concern
        log.debug("bus watch: receive error %s", exc)
