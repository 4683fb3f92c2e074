"""Atomic file writes: the one helper every dynid output goes through.

A file is written under a temporary name in the destination's own folder (so the
rename cannot cross a file system), flushed and ``fsync``-ed, given :data:`FILE_MODE`
(``mkstemp`` makes 0600; a session, a result or a report is meant to be shared),
renamed over the destination with ``os.replace`` and the folder ``fsync``-ed so the new
name survives a power cut. On any error, including an exception from a writer callback
or a ``KeyboardInterrupt``, the temporary file is removed and the error re-raised: the
destination keeps its old content (or stays absent), never a half-written file.

Three entry points: :func:`write_text_atomic`, :func:`write_bytes_atomic` and
:func:`write_atomic`, which hands a writer callback the temporary path (for Parquet,
Arrow-stream, XML or block writers that open the file themselves).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["FILE_MODE", "fsync_dir", "write_atomic", "write_bytes_atomic", "write_text_atomic"]

#: permission bits of every file written here (rw-r--r--), whatever the umask
FILE_MODE = 0o644


def fsync_dir(folder: str | os.PathLike[str]) -> None:
    """Make a new name in ``folder`` durable (best effort: not every file system can)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(
    path: str | os.PathLike[str],
    write: Callable[[Path], object],
    *,
    mode: int = FILE_MODE,
    exclusive: bool = False,
) -> Path:
    """Write ``path`` atomically through ``write(tmp_path)``; returns ``Path(path)``.

    ``exclusive``: never replace an existing ``path``: the finished file is hard-linked
    to its name (which fails when the name exists: :class:`FileExistsError`, the
    temporary file removed) instead of renamed over it, so of two writers racing for one
    name exactly one wins and nobody's file is overwritten (``ident fleet``'s results).

    ``write`` gets the temporary file's path (an empty file already created in the
    destination folder) and must write the whole content there; it may open and close
    the file as it likes. The file is then fsync-ed, given ``mode``, renamed over
    ``path`` and the folder fsync-ed. Any exception leaves ``path`` as it was and no
    temporary file behind. The destination folder must exist.
    """
    p = Path(path)
    folder = p.parent
    fd, name = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=folder)
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        _fsync_file(tmp)
        os.chmod(tmp, mode)
        if exclusive:
            os.link(tmp, p)
            tmp.unlink()
        else:
            os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise
    fsync_dir(folder)
    return p


def write_bytes_atomic(
    path: str | os.PathLike[str], data: bytes, *, mode: int = FILE_MODE,
    exclusive: bool = False,
) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`write_atomic`)."""
    return write_atomic(path, lambda tmp: tmp.write_bytes(data), mode=mode, exclusive=exclusive)


def write_text_atomic(
    path: str | os.PathLike[str], text: str, *, mode: int = FILE_MODE, encoding: str = "utf-8",
    exclusive: bool = False,
) -> Path:
    """Write ``text`` to ``path`` atomically in ``encoding`` (see :func:`write_atomic`)."""
    return write_bytes_atomic(path, text.encode(encoding), mode=mode, exclusive=exclusive)
