"""What a C or C++ library writes to the process's standard error, caught at the descriptor.

urdfdom (under pinocchio's URDF parser) prints its own lines on file descriptor 2 before
pinocchio raises, so a bad URDF showed two foreign lines above our one sentence (issue 19).
:func:`native_stderr` points descriptor 2 at a temporary file for the ``with`` block and
hands back what arrived there, for the caller to put into its sentence (or its log). Python's
``sys.stderr`` is flushed first and written to the same descriptor, so anything Python
logs meanwhile is caught too; keep the block to the one foreign call. Where descriptor 2
cannot be duplicated (closed), nothing is caught and the call runs as it would.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass

__all__ = ["Caught", "native_stderr"]


@dataclass
class Caught:
    """What a :func:`native_stderr` block caught: ``text`` (stripped), set when it ends."""

    text: str = ""

    def sentence_part(self) -> str:
        """``text`` on one line (``"; the parser said: …"``), or ``""`` when nothing came."""
        words = " ".join(self.text.split())
        return f"; the parser said: {words}" if words else ""


@contextlib.contextmanager
def native_stderr() -> Iterator[Caught]:
    """Catch descriptor 2 for the block (see the module docstring)."""
    caught = Caught()
    with contextlib.suppress(AttributeError, ValueError, OSError):
        sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:
        yield caught
        return
    try:
        with tempfile.TemporaryFile() as tmp:
            os.dup2(tmp.fileno(), 2)
            try:
                yield caught
            finally:
                with contextlib.suppress(AttributeError, ValueError, OSError):
                    sys.stderr.flush()
                os.dup2(saved, 2)
                tmp.seek(0)
                caught.text = tmp.read(64 * 1024).decode("utf-8", errors="replace").strip()
    finally:
        os.close(saved)
