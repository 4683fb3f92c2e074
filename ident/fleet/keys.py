"""Which sessions a fleet run is given, and the key each one's result is stored under.

:func:`expand` turns the command line's words (files, folders, glob patterns) into
session files; :func:`result_key` joins a session file's SHA-256 with the settings'
hash, so the same bytes identified with the same settings have one key wherever the
file lies or however it is named.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterable
from pathlib import Path

from ident.fleet.errors import FleetInputError

__all__ = ["SESSION_SUFFIXES", "expand", "result_key", "split_key"]

#: file names taken from a folder (a pattern or a file named on the command line is
#: taken whatever its suffix)
SESSION_SUFFIXES = (".parquet",)


def expand(words: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Session files named by ``words``: files as given, folders searched recursively for
    ``*.parquet``, glob patterns (``**`` too) expanded. Sorted, each file once (by its
    resolved path). :class:`FleetInputError` when a word matches nothing."""
    seen: dict[Path, Path] = {}
    for word in words:
        text = os.fspath(word)
        p = Path(text)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.suffix in SESSION_SUFFIXES
                           and f.is_file() and not f.name.startswith("."))
        elif p.exists():
            found = [p]
        elif glob.has_magic(text):
            found = sorted(Path(f) for f in glob.glob(text, recursive=True)
                           if Path(f).is_file())
        else:
            raise FleetInputError(f"{text}: no such session file, folder or pattern.")
        if not found:
            raise FleetInputError(f"{text}: matches no session file.")
        for f in found:
            seen.setdefault(f.resolve(), f)
    return [seen[k] for k in sorted(seen)]


def result_key(session_sha256: str, settings_hash: str) -> str:
    """``<session sha256>-<first 16 hex digits of the settings hash>``."""
    return f"{session_sha256}-{settings_hash[:16]}"


def split_key(key: str) -> tuple[str, str]:
    """``(session sha256, settings hash prefix)`` of a :func:`result_key`."""
    sha, _, settings = key.partition("-")
    return sha, settings
