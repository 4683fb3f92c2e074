"""Record every CAN frame of a bus, received and sent, with python-can's loggers.

:class:`CandumpListener` is a :class:`can.Listener` (added to the canopen network's
listeners, so it sees every received frame) that also takes the frames the master
sends (:meth:`log_sent`). The file format follows the suffix: ``.log`` (candump),
``.blf``, ``.asc``. An existing file is never overwritten.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import can
import canopen

from drivers.errors import BusError, ConfigurationError

__all__ = ["SUFFIXES", "CandumpListener", "LoggedNetwork"]

log = logging.getLogger(__name__)

SUFFIXES = (".log", ".blf", ".asc")


class CandumpListener(can.Listener):
    """Thread-safe frame recorder; :meth:`stop` flushes and closes (idempotent)."""

    def __init__(self, path: Path, channel: str = "can0") -> None:
        path = Path(path)
        if path.suffix.lower() not in SUFFIXES:
            raise ConfigurationError(
                f"{path}: a CAN log must end in {', '.join(SUFFIXES)}, got {path.suffix!r}"
            )
        if path.exists():
            raise ConfigurationError(f"{path}: the CAN log already exists; not overwriting it")
        try:
            self._writer: can.Listener | None = can.Logger(str(path))
        except OSError as exc:
            raise BusError(f"{path}: cannot create the CAN log ({exc})") from exc
        self.path = path
        self.channel = channel
        self._lock = threading.Lock()
        self.frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        if (not msg.is_rx and msg.timestamp and self.skip_echoes
                and msg.arbitration_id not in self.echoed_ids):
            return  # the bus's echo of a frame log_sent() recorded already
        self._write(msg)

    #: the bus echoes the master's frames (``receive_own_messages``); set by the cell
    skip_echoes = False
    #: frames of these ids are logged from their echoes, not when sent (the SYNC, when the
    #: bus's periodic sender puts it on the wire: it never passes the network's send)
    echoed_ids: frozenset[int] = frozenset()

    def _write(self, msg: can.Message) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.on_message_received(msg)
                self.frames += 1

    def log_sent(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """Record a frame the master sent (python-can does not echo them back)."""
        msg = can.Message(
            timestamp=time.time(),
            arbitration_id=can_id,
            is_extended_id=can_id > 0x7FF,
            is_remote_frame=remote,
            data=bytes(data),
            is_rx=False,
            channel=self.channel,
        )
        self._write(msg)

    def stop(self) -> None:
        with self._lock:
            writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.stop()
            except (OSError, ValueError) as exc:
                log.warning("closing the CAN log %s failed: %s", self.path, exc)


class LoggedNetwork(canopen.Network):
    """canopen network whose sent frames also reach :attr:`candump` (python-can echoes none)."""

    candump: CandumpListener | None = None

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        super().send_message(can_id, data, remote)
        if self.candump is not None and can_id not in self.candump.echoed_ids:
            self.candump.log_sent(can_id, bytes(data), remote)
