"""Cell locks: one recorder per bus and per output path.

A lock is an exclusive ``fcntl.flock`` on a small file in :func:`lock_dir`; the
kernel releases it when its holder exits, crashes or is killed, so a stale lock
never blocks the next run. The bus lock is taken before the bus is opened, so a
second recorder on the same channel is refused before it sends a single frame (its
NMT reset would otherwise abort the first recording); the output lock keeps two
recorders off one session, journal and truth file. The lock files themselves are
left in place (removing a file someone may be waiting on is a race); they hold the
holder's pid for the refusal sentence.

A bus is locked by what its channel *is*, not by its spelling
(:func:`drivers.bus.bus_identities`: the resolved addresses of a TCP or UDP
channel, the real path of a device, the interface's own channel name otherwise), one lock
per identity, so ``socket://127.0.0.1:P`` and ``socket://localhost:P`` collide. A file lock
cannot see a second PC on the same wire: :class:`drivers.cell.drive_cell.DriveCell` also listens on
the bus before its first frame (:mod:`drivers.cell.foreign_master`).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

from daq.errors import DaqError
from drivers.bus import bus_identities
from drivers.spec import BusSpec

__all__ = ["LOCK_DIR_ENV", "CellLocked", "bus_lock_path", "bus_lock_paths", "hold",
           "hold_bus", "lock_dir", "output_lock_path"]

#: environment variable naming the folder of the lock files (default: a ``dynid-locks``
#: folder in the system's temporary folder)
LOCK_DIR_ENV = "DYNID_LOCK_DIR"


class CellLocked(DaqError):
    """Another live recorder holds the bus channel or the output (exit status 1)."""


def lock_dir() -> Path:
    d = Path(os.environ.get(LOCK_DIR_ENV) or Path(tempfile.gettempdir()) / "dynid-locks")
    d.mkdir(parents=True, exist_ok=True)
    return d


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)[:80]


def _identity_lock(identity: str) -> Path:
    digest = hashlib.sha256(identity.encode()).hexdigest()[:20]
    return lock_dir() / f"bus-{_safe(identity)[:60]}-{digest}.lock"


def bus_lock_paths(bus: BusSpec) -> list[Path]:
    """The lock files of one bus: one per identity of its channel (sorted)."""
    return [_identity_lock(i) for i in sorted(set(bus_identities(bus)))]


def bus_lock_path(bus: BusSpec) -> Path:
    """The first of :func:`bus_lock_paths` (a channel with one identity has only it)."""
    return bus_lock_paths(bus)[0]


@contextlib.contextmanager
def hold_bus(bus: BusSpec) -> Iterator[None]:
    """Hold every lock of ``bus`` (:func:`bus_lock_paths`) or raise :class:`CellLocked`."""
    what = f"bus {bus.interface}:{bus.channel}"
    with contextlib.ExitStack() as stack:
        for path, ident in zip(bus_lock_paths(bus), sorted(set(bus_identities(bus))),
                               strict=True):
            stack.enter_context(hold(path, f"{what} ({ident})"))
        yield


def output_lock_path(out: str | os.PathLike[str]) -> Path:
    """The lock file of one output path (by its resolved path)."""
    real = os.path.realpath(out)
    digest = hashlib.sha256(real.encode()).hexdigest()[:20]
    return lock_dir() / f"out-{_safe(Path(real).name)}-{digest}.lock"


@contextlib.contextmanager
def hold(path: Path, what: str) -> Iterator[None]:
    """Hold the exclusive lock ``path`` for the ``with`` block, or raise
    :class:`CellLocked` at once (never waits) naming ``what`` and the holder's pid."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise CellLocked(
                f"{what} is in use by another recorder (pid {pid}; lock {path}); "
                "nothing was sent."
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)
