"""Reading a journal, also one cut anywhere, and telling whether a writer still holds it.

:func:`read_journal` keeps every complete record batch of a file cut at any byte (a
crash, a kill, a power loss) and returns them with the header and the end and start
markers (:class:`JournalContents`); :func:`journal_in_use` asks the writer's lock
whether a live :class:`daq.journal.JournalWriter` (any process) still holds a file.
The format is :mod:`daq.journal_format`; ``daq recover`` and the session writer read
journals through here (also importable from :mod:`daq.journal`).
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.ipc as ipc

from daq.errors import JournalError
from daq.journal_format import END_KEY, HEADER_KEY, JOURNAL_FORMAT, START_KEY

__all__ = ["JournalContents", "journal_in_use", "read_journal"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class JournalContents:
    """What :func:`read_journal` found: the header, the rows of every complete batch."""

    path: Path
    header: dict[str, Any]
    table: pa.Table
    complete: bool  # no cut batch found (a stream cut between batches also reads as complete)
    #: the end marker (``stop_reason``, ``stop_detail``, ...) of a recording that ended
    #: before its session was written; ``None`` when the journal was cut before it
    end: dict[str, Any] | None = None
    #: the start marker (``t_source``, ``n_cycles_planned``), written before the first SYNC
    start: dict[str, Any] | None = None

    @property
    def n_joints(self) -> int:
        return int(self.header["n_joints"])


def journal_in_use(path: str | os.PathLike[str]) -> bool:
    """True when a live :class:`JournalWriter` (any process) still holds ``path``."""
    try:
        with open(path, "rb") as fh:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            except OSError:  # a file system without locks: cannot tell
                return False
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
    except OSError:
        return False
    return False


def read_journal(path: str | os.PathLike[str]) -> JournalContents:
    """Read a journal, keeping every complete record batch of a file cut anywhere.

    Raises :class:`JournalError` when not even the schema/header can be read.
    """
    path = Path(path)
    try:
        fh = open(path, "rb")  # noqa: SIM115
    except OSError as exc:
        raise JournalError(f"{path}: cannot open the journal ({exc.strerror}).") from exc
    with fh:
        try:
            reader = ipc.open_stream(fh)
            schema = reader.schema
        except (pa.ArrowException, OSError, EOFError, ValueError) as exc:
            raise JournalError(
                f"{path}: not a dynid journal or cut before its header was complete."
            ) from exc
        meta = schema.metadata or {}
        if HEADER_KEY not in meta:
            raise JournalError(f"{path}: Arrow stream without a '{HEADER_KEY.decode()}' header.")
        try:
            header = json.loads(meta[HEADER_KEY])
        except ValueError as exc:
            raise JournalError(f"{path}: journal header is not valid JSON.") from exc
        if not isinstance(header, dict) or header.get("format") != JOURNAL_FORMAT:
            raise JournalError(f"{path}: journal header is not '{JOURNAL_FORMAT}'.")
        batches: list[pa.RecordBatch] = []
        complete = False
        end: dict[str, Any] | None = None
        start: dict[str, Any] | None = None
        while True:
            try:
                batch, custom = reader.read_next_batch_with_custom_metadata()
            except StopIteration:
                complete = True
                break
            except (pa.ArrowException, OSError, EOFError, ValueError) as exc:
                log.warning("journal %s: stops after %d complete batches (%s)",
                            path, len(batches), exc)
                break
            batches.append(batch)
            if custom is not None and END_KEY.encode() in custom:
                end = _end_marker(custom[END_KEY.encode()])
            if custom is not None and START_KEY.encode() in custom:
                start = _end_marker(custom[START_KEY.encode()])
    table = pa.Table.from_batches(batches, schema=schema)
    return JournalContents(path=path, header=header, table=table, complete=complete, end=end,
                           start=start)


def _end_marker(raw: bytes) -> dict[str, Any] | None:
    """A marker's JSON object (``None``, with a warning, when it is not one)."""
    try:
        marker = json.loads(raw)
    except ValueError:
        log.warning("journal marker is not valid JSON; ignored")
        return None
    return marker if isinstance(marker, dict) else None
