"""``daq recover``: a journal cut by a crash, a kill or a power loss -> a valid session.

Everything up to the last complete record batch is kept. The session's
``stop_reason`` is the one in the journal's end marker when the recording ended
before it was killed (a run that completed and died during the final write is
``completed``), else ``"recovered"``. A journal holding only its header (killed
before the first sample) becomes an empty session.
"""

from __future__ import annotations

import os
from pathlib import Path

from daq.errors import JournalError
from daq.journal import JOURNAL_SUFFIX, journal_in_use
from daq.paths import check_recover_paths
from daq.session_writer import session_from_journal

__all__ = ["default_output", "recover"]


def default_output(journal: Path) -> Path:
    """``x.parquet.journal.arrows`` -> ``x.parquet``; any other name -> ``<name>.parquet``."""
    name = journal.name
    if name.endswith(JOURNAL_SUFFIX) and len(name) > len(JOURNAL_SUFFIX):
        return journal.with_name(name[: -len(JOURNAL_SUFFIX)])
    return journal.with_name(name + ".parquet")


def recover(
    journal: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    force: bool = False,
    keep_journal: bool = False,
) -> tuple[Path, int]:
    """Write the session recovered from ``journal``; returns ``(path, rows)``.

    Refuses (``JournalError``) to overwrite an existing ``out`` unless ``force``.
    The journal is deleted after the session is safely written unless ``keep_journal``.
    """
    journal = Path(journal)
    if not journal.is_file():
        raise JournalError(f"{journal}: journal file does not exist.")
    if journal_in_use(journal):
        raise JournalError(
            f"{journal}: a running recorder is still writing this journal; stop it first."
        )
    target = Path(out) if out is not None else default_output(journal)
    check_recover_paths(journal, target)
    if target.exists() and not force:
        raise JournalError(f"{target}: output exists; refusing to overwrite it (use --force).")
    rows = session_from_journal(
        journal,
        target,
        stop_reason=None,
        stop_detail=f"recovered from {journal.name}",
        remove_journal=not keep_journal,
    )
    return target, rows
