"""The recording journal's writer: every SYNC cycle on disk as soon as it arrives.

The format (one Arrow IPC stream file ``<out>.journal.arrows``, its header, columns and
markers) is :mod:`daq.journal_format`; reading a journal, also a cut one, is
:mod:`daq.journal_read`. This module re-exports both, so ``from daq.journal import X``
works for every journal name.

The journal is valid from its first byte on disk: the header (schema and one empty
record batch: pyarrow's stream writer writes the schema only with the first batch)
is written and fsynced under a temporary name, which is then linked to the journal's
name, so a kill at any moment leaves either no journal or one ``daq recover`` reads.
When the recording ends, :meth:`JournalWriter.close` appends an *end marker* before
the session is written: an empty batch whose custom metadata ``dynid.journal.end``
holds ``stop_reason``/``stop_detail`` (:attr:`JournalContents.end`), so a run that
dies during the final write is recovered with the reason it really stopped for. The file is flushed
and ``os.fsync``-ed at least every :attr:`JournalWriter.FSYNC_PERIOD_S`, so a
crash, a kill or a power loss loses at most the last second; :func:`read_journal`
reads every complete batch of a file cut anywhere.

Writing happens on a daemon thread: :meth:`JournalWriter.append` never touches the disk,
so the SYNC loop never waits for it. It collects the cycles of one record batch in a list
and hands the full list to the writer, which therefore wakes once per batch (every
:attr:`JournalWriter.BATCH_SECONDS`), not once per cycle, and never competes with the
cycle for the GIL in between; a cycle waits in that list exactly as long as it used to
wait in the writer's batch buffer, so a crash loses no more than before.

Turning a batch into Arrow columns is some 0.5 ms of Python per 0.1 s at 500 Hz and six
joints (1-2 ms on a loaded machine), all of it holding the interpreter lock. Done in one
piece, it kept the SYNC loop waiting for the lock (``perf sched``: the loop asleep for
0.4-0.6 ms in the middle of sending a setpoint, every 0.1 s, until the writer let go).
So while a SYNC loop runs (:func:`drivers.realtime.interpreter.realtime_active`) the writer converts
a column group at a time and lets go of the lock between groups
(:attr:`JournalWriter.YIELD_S`): a waiting loop takes it there, and waits at most for
one group's conversion. Outside a run it does not pause: each pause costs it a switch
interval (5 ms by default) whenever another thread computes, which let a busy producer
outrun it.

Even so, a writer woken by a full batch (handed over in the middle of a cycle) took the
lock at each of the loop's system calls while it sent the next setpoint: at 500 Hz on a
slowed CPU the loop lost whole slots, every 0.1 s (``bench/daq_bench.py --explain``). So
where the loop offers its waits for the next slot
(:data:`drivers.realtime.interpreter.quiet_windows`)
the writer converts a group only while the loop waits, with :attr:`JournalWriter.QUIET_MIN_S`
or more of the wait left; a batch that found no such wait for
:attr:`JournalWriter.QUIET_MAX_WAIT_S` is converted with the pauses alone, so the writer
never falls behind a loop that has no time to spare.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc

from daq.errors import JournalError, RecordingError
from daq.journal_format import (
    END_KEY,
    FLOAT_FIELDS,
    HEADER_KEY,
    JOURNAL_FORMAT,
    JOURNAL_SUFFIX,
    ROW_FLAGS,
    ROW_FLOATS,
    START_KEY,
    Phase,
    journal_path,
    journal_schema,
)
from daq.journal_read import JournalContents, journal_in_use, read_journal
from drivers.realtime.interpreter import quiet_windows, realtime_active
from ident.kit.atomic import fsync_dir as _fsync_dir

__all__ = [
    "END_KEY",
    "HEADER_KEY",
    "JOURNAL_FORMAT",
    "JOURNAL_SUFFIX",
    "START_KEY",
    "JournalContents",
    "JournalWriter",
    "Phase",
    "SampleLike",
    "journal_in_use",
    "journal_path",
    "journal_schema",
    "read_journal",
]

log = logging.getLogger(__name__)


class SampleLike(Protocol):
    """What the journal needs of one cycle (``drivers.cell.drive_cell.CycleSample``); arrays
    (n,)."""

    cycle: int
    t: float
    q_cmd: Any
    q: Any
    enc: Any
    cur: Any
    tau: Any
    status: Any
    valid: Any



class _Buffer:
    """Preallocated column buffers for one record batch."""

    def __init__(self, n: int, rows: int) -> None:
        self.n = n
        self.rows = rows
        self.k = 0
        self.cycle = np.zeros(rows, np.int64)
        self.t = np.zeros(rows, np.float64)
        self.phase = np.zeros(rows, np.int8)
        self.valid = np.zeros(rows, np.bool_)
        self.f = {name: np.zeros((rows, n), np.float64) for name in FLOAT_FIELDS}
        self.enc = np.zeros((rows, n), np.float64)
        self.status = np.zeros((rows, n), np.float64)
        self.extra = {name: np.zeros(rows, np.float64) for name in ROW_FLOATS}
        self.flags = {name: np.zeros(rows, np.bool_) for name in ROW_FLAGS}

    def add(self, items: list[tuple[SampleLike, int]],
            pause: Callable[[], None] = lambda: None) -> None:
        """Append ``(sample, phase)`` rows; at most ``rows - k`` of them. ``pause()`` is
        called between column groups (the writer lets go of the interpreter lock there)."""
        k, m = self.k, len(items)
        if k + m > self.rows:
            raise ValueError(f"{m} rows do not fit a batch buffer holding {k} of {self.rows}")
        if m == 0:
            return
        rows = slice(k, k + m)
        samples = [s for s, _ in items]
        self.cycle[rows] = [int(s.cycle) for s in samples]
        self.t[rows] = [float(s.t) for s in samples]
        self.phase[rows] = [int(p) for _, p in items]
        self.valid[rows] = [v if isinstance(v := s.valid, bool) else bool(np.all(v))
                            for s in samples]
        pause()
        for name in FLOAT_FIELDS:
            self.f[name][rows] = [getattr(s, name) for s in samples]
            pause()
        for name in ROW_FLOATS:
            self.extra[name][rows] = [float(getattr(s, name, np.nan)) for s in samples]
        for name in ROW_FLAGS:
            self.flags[name][rows] = [bool(getattr(s, name, False)) for s in samples]
        # a drive that did not answer: its enc/status are "last known" in the sample;
        # the session holds null there (SESSION_FORMAT: NaN in the columns it lacks)
        missing = ~np.isfinite(self.f["q"][rows])
        enc = self.enc[rows]
        status = self.status[rows]
        enc[:] = [s.enc for s in samples]
        status[:] = [s.status for s in samples]
        enc[missing] = np.nan
        status[missing] = np.nan
        self.k = k + m

    def batch(self, schema: pa.Schema,
              pause: Callable[[], None] = lambda: None) -> pa.RecordBatch:
        """The rows added so far as one record batch (the buffer is empty after it);
        ``pause()`` is called after each joint's columns."""
        k = self.k
        cols: list[pa.Array] = [
            pa.array(self.cycle[:k].copy()),
            pa.array(self.t[:k].copy()),
            pa.array(self.phase[:k].copy()),
            pa.array(self.valid[:k].copy()),
        ]
        for i in range(self.n):
            for name in FLOAT_FIELDS:
                cols.append(pa.array(self.f[name][:k, i].copy()))
            enc = self.enc[:k, i]
            bad = ~np.isfinite(enc)
            cols.append(pa.array(np.where(bad, 0, enc).astype(np.int64), mask=bad))
            st = self.status[:k, i]
            bad = ~np.isfinite(st)
            cols.append(pa.array(np.where(bad, 0, st).astype(np.uint16), mask=bad))
            pause()
        cols += [pa.array(self.extra[name][:k].copy()) for name in ROW_FLOATS]
        cols += [pa.array(self.flags[name][:k].copy()) for name in ROW_FLAGS]
        self.k = 0
        return pa.RecordBatch.from_arrays(cols, schema=schema)


_STOP = object()


@dataclass(frozen=True)
class _Marker:
    """An empty record batch whose custom metadata ``key`` holds ``info`` as JSON."""

    key: str
    info: dict[str, Any]


class JournalWriter:
    """Append cycles to a journal from the SYNC loop; a thread writes them.

    Use as a context manager; :meth:`close` is idempotent and drains the queue.
    ``rate_hz`` sizes the record batches (:attr:`BATCH_SECONDS` of samples each).
    The file is created exclusively (an existing journal is never overwritten).
    An error of the writer thread (disk full, ...) stops writing and is kept in
    :attr:`error` for the caller; what was written before stays readable.
    """

    #: seconds of samples per record batch
    BATCH_SECONDS = 0.1
    #: the file is fsync-ed at least this often while samples arrive (s)
    FSYNC_PERIOD_S = 1.0
    #: a partial batch is written when no sample arrived for this long (s)
    IDLE_FLUSH_S = 0.2
    #: the writer's pause between column groups of a batch while a SYNC loop runs (s): the
    #: interpreter lock is free meanwhile, long enough for a waiting thread on another CPU
    #: to wake and take it (None: no pauses)
    YIELD_S: float | None = 20e-6
    #: a column group is converted in a wait of the loop with at least this much left (s)
    QUIET_MIN_S: float = 0.3e-3
    #: how long a batch waits for such waits before it goes on with the pauses alone (s)
    QUIET_MAX_WAIT_S: float = 0.05

    def __init__(
        self,
        path: str | os.PathLike[str],
        n_joints: int,
        rate_hz: float,
        header: dict[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        self.n_joints = int(n_joints)
        self.schema = journal_schema(self.n_joints, {"rate_hz": rate_hz, **(header or {})})
        self.batch_rows = max(1, round(rate_hz * self.BATCH_SECONDS))
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._closed = False
        # guards _pending, _closed and the order of what goes into the queue
        self._lock = threading.Lock()
        self._pending: list[tuple[SampleLike, int]] = []
        self.rows_written = 0
        self.batches_written = 0
        self.error: BaseException | None = None
        self._end: dict[str, Any] | None = None
        self._last_append = -math.inf
        self._quiet_deadline = -math.inf  # until when this batch waits for the loop's waits
        self._fh, self._writer = self._create()
        # convert an empty batch once now: pyarrow imports pyarrow.compute on its first
        # numpy conversion (~0.15 s holding the GIL), which must not happen mid-recording
        _Buffer(self.n_joints, 1).batch(self.schema)
        self._thread = threading.Thread(target=self._run, name="dynid-journal", daemon=True)
        self._thread.start()

    def _create(self) -> tuple[Any, Any]:
        """Header (schema + an empty batch) written and fsynced under a temporary name,
        then linked to :attr:`path` (fails if it exists): never an empty journal."""
        if self.path.exists():
            raise FileExistsError(errno.EEXIST, "journal exists", str(self.path))
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        fh = open(tmp, "xb")  # noqa: SIM115 - closed by the writer thread
        try:
            # held until close: `daq recover` refuses a journal a live recorder still writes
            with contextlib.suppress(OSError):
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            writer = ipc.new_stream(fh, self.schema)
            writer.write_batch(pa.RecordBatch.from_pylist([], schema=self.schema))
            fh.flush()
            os.fsync(fh.fileno())
            _link_exclusive(tmp, self.path)
        except BaseException:
            fh.close()
            tmp.unlink(missing_ok=True)
            raise
        tmp.unlink(missing_ok=True)
        _fsync_dir(self.path.parent)
        self._last_sync = time.monotonic()
        return fh, writer

    # -- producer side (SYNC loop) ------------------------------------------------------

    def append(self, sample: SampleLike, phase: int = Phase.TRAJECTORY) -> None:
        """Queue one cycle for writing; never blocks, never touches the disk.

        The writer thread is woken only when a batch is full (see the module docstring).
        """
        if self.error is not None:
            # the disk no longer takes samples: stop the motion rather than lose data
            raise RecordingError(
                f"{self.path}: the journal writer failed ({self.error}); "
                f"cycle {sample.cycle} and later cannot be kept."
            ) from self.error
        with self._lock:
            if self._closed:
                raise JournalError(f"{self.path}: journal is closed; sample of cycle "
                                   f"{sample.cycle} not recorded.")
            self._last_append = time.monotonic()
            pending = self._pending
            pending.append((sample, int(phase)))
            if len(pending) >= self.batch_rows:
                self._pending = []
                self._queue.put(pending)

    def mark_start(self, info: dict[str, Any]) -> None:
        """Queue the start marker (an empty batch carrying ``info`` as JSON) behind what is
        already queued; :attr:`JournalContents.start` reads it back."""
        with self._lock:
            if self._closed:
                raise JournalError(f"{self.path}: journal is closed; start marker not written.")
            if self._pending:
                self._queue.put(self._pending)
                self._pending = []
            self._queue.put(_Marker(START_KEY, dict(info)))

    def close(self, end: dict[str, Any] | None = None) -> None:
        """Write what is queued, then the end marker ``end`` (``stop_reason``,
        ``stop_detail``, ...; none when ``None``), end the stream, fsync and close.
        Idempotent: only the first call writes."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._end = end
            if self._pending:
                self._queue.put(self._pending)
                self._pending = []
            self._queue.put(_STOP)
        self._thread.join()

    def __enter__(self) -> JournalWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writer thread ------------------------------------------------------------------

    def _sync(self) -> None:
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._last_sync = time.monotonic()

    def _pause(self) -> None:
        """While a SYNC loop runs, wait for one of its waits (:attr:`QUIET_MIN_S` left),
        else let go of the interpreter lock for :attr:`YIELD_S` (see the module docstring)."""
        if self.YIELD_S is None or not realtime_active():
            return
        left = self._quiet_deadline - time.perf_counter()
        if left > 0.0 and quiet_windows.wait(self.QUIET_MIN_S, left):
            return  # the loop is waiting: the lock is free, and stays so for a group
        time.sleep(self.YIELD_S)

    def _write(self, buf: _Buffer) -> None:
        if buf.k == 0:
            return
        rows = buf.k
        self._writer.write_batch(buf.batch(self.schema, self._pause))
        self.rows_written += rows
        self.batches_written += 1
        self._fh.flush()
        if time.monotonic() - self._last_sync >= self.FSYNC_PERIOD_S:
            self._sync()

    def _take_idle(self) -> list[Any]:
        """No batch came for IDLE_FLUSH_S: everything queued and pending, in order."""
        out: list[Any] = []
        with self._lock:  # append puts under the lock: queue + pending is the ordered rest
            while True:
                try:
                    out.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            if self._pending:
                out.append(self._pending)
                self._pending = []
        return out

    def _add(self, buf: _Buffer, rows: list[tuple[SampleLike, int]]) -> None:
        self._quiet_deadline = time.perf_counter() + self.QUIET_MAX_WAIT_S
        self._pause()  # not a single column before the loop waits
        start = 0
        while start < len(rows):
            take = min(len(rows) - start, buf.rows - buf.k)
            buf.add(rows[start:start + take], self._pause)
            start += take
            if buf.k >= buf.rows:
                self._write(buf)

    def _run(self) -> None:
        buf = _Buffer(self.n_joints, self.batch_rows)
        try:
            stop = False
            while not stop:
                try:
                    items = [self._queue.get(timeout=self.IDLE_FLUSH_S)]
                    idle = False
                except queue.Empty:
                    if time.monotonic() - self._last_append < self.IDLE_FLUSH_S:
                        continue  # samples are arriving: their batch is not full yet
                    items, idle = self._take_idle(), True
                for item in items:
                    if item is _STOP:
                        stop = True
                        break
                    if isinstance(item, _Marker):
                        if buf.k:
                            self._write(buf)  # the rows before it stay before it
                        self._writer.write_batch(
                            pa.RecordBatch.from_pylist([], schema=self.schema),
                            custom_metadata={item.key: json.dumps(item.info)})
                        self._fh.flush()
                        continue
                    self._add(buf, item)
                if idle:
                    self._write(buf)
                    if time.monotonic() - self._last_sync >= self.FSYNC_PERIOD_S:
                        self._sync()
            self._write(buf)
            if self._end is not None:
                self._writer.write_batch(pa.RecordBatch.from_pylist([], schema=self.schema),
                                         custom_metadata={END_KEY: json.dumps(self._end)})
            self._writer.close()
            self._sync()
        except BaseException as exc:  # kept for the recorder; the journal keeps what it has
            log.error("journal %s: writer failed: %s", self.path, exc)
            self.error = exc
        finally:
            with contextlib.suppress(OSError):
                self._fh.close()



def _link_exclusive(tmp: Path, path: Path) -> None:
    """Give ``tmp`` the name ``path``; never replaces an existing ``path``."""
    try:
        os.link(tmp, path)
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV):
            raise
        # a file system without hard links: rename (checked above, racy only there)
        if path.exists():
            raise FileExistsError(errno.EEXIST, "journal exists", str(path)) from exc
        os.rename(tmp, path)


