"""The simulated drive's PDO side: RPDO decoding and TPDO packing per the master's mapping.

:class:`PdoSide` (a layer of :class:`drivers.sim.drive.SimDrive`, see
:mod:`drivers.sim.drive_core`) rebuilds its channels from the dictionary when the
master changed a PDO's communication or mapping parameters (applied on the next SYNC,
:meth:`on_sync`), subscribes the RPDOs and writes what they carry into the dictionary,
and packs and sends the TPDOs due on each SYNC (:meth:`send_tpdos`; fault injection:
dropped or one byte short). The channel and mapping helpers are :mod:`drivers.sim.pdo`.
Every method marked "cell" expects the cell's lock to be held.
"""

from __future__ import annotations

import contextlib
import functools
import logging
from collections.abc import Callable

import can
from canopen.sdo import SdoAbortedError

from drivers.sim.drive_core import NMT_OPERATIONAL
from drivers.sim.drive_motion import MotionSide
from drivers.sim.errors import SimError
from drivers.sim.pdo import PdoChannel, read_channels

__all__ = ["PdoSide"]

#: one log name for the whole drive, as before its layers had modules of their own
logger = logging.getLogger("drivers.sim.drive")

EMCY_PDO_LENGTH = 0x8210  #: PDO not processed due to length error


class PdoSide(MotionSide):
    """RPDO / TPDO exchange of a simulated drive (see module docstring)."""

    # ------------------------------------------------------------------ cyclic part (cell)
    def on_sync(self) -> None:
        """Cell, on SYNC before :meth:`send_tpdos`: apply a changed PDO configuration."""
        if self._pdo_dirty:
            self._rebuild_pdos()
        self._sync_count += 1

    def send_tpdos(self, wire_time: float = 0.0, frame_s: float = 0.0,
                   out: list[tuple[int, bytes]] | None = None) -> int:
        """Cell, on SYNC: send every due TPDO from the current mapping; returns frames sent.

        With ``wire_time`` (s, wall clock) the frames carry it as their time stamp, the
        i-th one ``wire_time + i * frame_s``: when a hardware drive's answer would be on
        the wire, however late this simulator's thread got to run (a bus that keeps
        sender stamps passes it on; see :mod:`drivers.bus.virtual`).
        """
        if self.node.nmt._state != NMT_OPERATIONAL:
            return 0
        if self._drop_cycles > 0:
            self._drop_cycles -= 1
            return 0
        if self._drop_p > 0.0 and self._rng.random() < self._drop_p:
            return 0
        sent = 0
        for channel, getters in self._tpdos:
            tt = channel.trans_type
            if tt <= 240:
                if tt > 1 and self._sync_count % tt:
                    continue
                data = channel.pack([g() for g in getters])
            else:  # event driven: on change (checked on SYNC)
                data = channel.pack([g() for g in getters])
                if self._last_sent.get(channel.number) == data:
                    continue
            self._last_sent[channel.number] = data
            if self._corrupt > 0:
                self._corrupt -= 1
                data = data[:-1] if len(data) > 1 else data + b"\xff"
            if out is not None:  # the cell puts them on the wire (in arbitration order)
                out.append((channel.cob_id, bytes(data)))
            elif wire_time:
                self._send_stamped(channel.cob_id, data, wire_time + sent * frame_s)
            else:
                self._network.send_message(channel.cob_id, data)
            sent += 1
        self.tpdo_sent += sent
        return sent

    def send_stamped(self, cob_id: int, data: bytes, stamp: float) -> None:
        """Send one frame carrying ``stamp`` (s) as its time stamp (see :meth:`send_tpdos`)."""
        self._send_stamped(cob_id, data, stamp)

    def _send_stamped(self, cob_id: int, data: bytes, stamp: float) -> None:
        bus = self._network.bus
        if bus is None:
            raise SimError(f"simulated drive {self.node_id}: its network is not connected")
        frame = can.Message(timestamp=stamp, arbitration_id=cob_id, data=data,
                            is_extended_id=False)
        with self._network.send_lock:
            bus.send(frame)

    # ------------------------------------------------------------------ RPDO and channel set-up
    def _on_rpdo(self, channel: PdoChannel, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt._state != NMT_OPERATIONAL:
            return
        self.watch.rpdo_received(channel.cob_id)
        if len(data) < channel.size:
            self.node.emcy.send(EMCY_PDO_LENGTH, self._error_register | 0x10)
            return
        with self._lock:
            for obj, a, b in channel.slices():
                try:
                    self.node.set_data(obj.index, obj.subindex, bytes(data[a:b]))
                except SdoAbortedError as exc:
                    logger.debug(
                        "node %d: RPDO value for 0x%04X refused: %s", self.node_id, obj.index, exc
                    )

    def _rebuild_pdos(self) -> None:
        self._pdo_dirty = False
        self._unsubscribe_rpdos()
        tpdos = read_channels(self.od, self._read, 0x1800, 0x1A00)
        self._tpdos = [
            (ch, [self._getter(o.index, o.subindex) for o in ch.objects if o.od])
            for ch in tpdos
            if ch.valid
        ]
        self._last_sent.clear()
        deadlines: dict[int, float] = {}
        for ch in read_channels(self.od, self._read, 0x1400, 0x1600):
            if ch.valid:
                cb = functools.partial(self._on_rpdo, ch)
                self._network.subscribe(ch.cob_id, cb)
                self._rpdo_subs.append((ch.cob_id, cb))
                if ch.event_timer_ms > 0:
                    deadlines[ch.cob_id] = ch.event_timer_ms / 1000.0
        self.watch.set_rpdo_deadlines(deadlines)

    def _unsubscribe_rpdos(self) -> None:
        for cob, cb in self._rpdo_subs:
            with contextlib.suppress(KeyError, ValueError):
                self._network.unsubscribe(cob, cb)
        self._rpdo_subs.clear()

    def _getter(self, index: int, subindex: int) -> Callable[[], int | float]:
        dyn = self._dynamic.get((index, subindex))
        if dyn is not None:
            return dyn
        return lambda: self._read(index, subindex)
