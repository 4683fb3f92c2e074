"""The fleet folder: each result written once, atomically, under its key.

Layout of ``FLEET/``::

    results/<key>.json    one dynid.result/1 object per session and settings, plus a
                          ``fleet`` object (key, settings hash, robot identity, time)
    failures/<key>.json   why a session could not be identified (one sentence)
    settings/<hash>.json  the settings each settings hash stands for
    fleet.parquet         the table of key figures (ident.fleet.table), rebuilt per run
    .lock                 held (flock) by the one run writing here

A result is written by :func:`ident.kit.atomic.write_text_atomic` with ``exclusive=True``:
a temporary file, fsynced, hard-linked to its name only if that name is free, so a
result is never half on disk and never written twice; a kill leaves at most a hidden
temporary file, which the next run removes (:meth:`FleetStore.sweep`) under the lock.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ident.fleet.errors import FleetBusy, FleetInputError
from ident.kit.atomic import write_text_atomic

__all__ = ["TABLE_NAME", "FleetStore"]

log = logging.getLogger(__name__)

TABLE_NAME = "fleet.parquet"


class FleetStore:
    """The files of one fleet folder ``root`` (created on :meth:`open`)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.results = self.root / "results"
        self.failures = self.root / "failures"
        self.settings = self.root / "settings"
        self.table = self.root / TABLE_NAME
        self._lock_fd: int | None = None
        #: results refused because their name was taken (a second writer): stays 0
        self.refused = 0

    # -- life cycle -------------------------------------------------------------------
    def open(self) -> FleetStore:
        """Make the folders and take the run lock (:class:`FleetBusy` when held)."""
        if self.root.exists() and not self.root.is_dir():
            raise FleetInputError(f"{self.root}: the fleet folder is an existing file.")
        for d in (self.results, self.failures, self.settings):
            d.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise FleetBusy(f"{self.root}: another 'ident fleet run' is writing this "
                            "fleet folder.") from None
        self._lock_fd = fd
        self.sweep()
        return self

    def close(self) -> None:
        """Release the lock (idempotent)."""
        fd, self._lock_fd = self._lock_fd, None
        if fd is not None:
            os.close(fd)

    def __enter__(self) -> FleetStore:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def sweep(self) -> int:
        """Remove temporary files a killed run left (hidden ``.*.tmp``); returns how many."""
        n = 0
        for d in (self.results, self.failures, self.settings, self.root):
            for f in d.glob(".*.tmp"):
                with contextlib.suppress(OSError):
                    f.unlink()
                    n += 1
        if n:
            log.info("%s: removed %d temporary file(s) of an interrupted run", self.root, n)
        return n

    # -- results ----------------------------------------------------------------------
    def result_path(self, key: str) -> Path:
        return self.results / f"{key}.json"

    def done_keys(self) -> set[str]:
        """Keys that have a result."""
        if not self.results.is_dir():
            return set()
        return {f.name[:-5] for f in self.results.iterdir()
                if f.name.endswith(".json") and not f.name.startswith(".")}

    def put_result(self, key: str, result: dict[str, Any]) -> bool:
        """Validate and write ``result`` under ``key`` once; False (and counted in
        :attr:`refused`) when a result of that key is already there."""
        from ident.result import validate_result

        path = self.result_path(key)
        validate_result(result, path)
        text = json.dumps(result, indent=1, allow_nan=False) + "\n"
        try:
            write_text_atomic(path, text, exclusive=True)
        except FileExistsError:
            self.refused += 1
            log.warning("%s: a result of this key exists already; kept it", path)
            return False
        with contextlib.suppress(OSError):
            self.failure_path(key).unlink()
        return True

    def iter_results(self) -> Iterator[dict[str, Any]]:
        """Every stored result (JSON objects), in key order."""
        for key in sorted(self.done_keys()):
            with open(self.result_path(key), encoding="utf-8") as f:
                yield json.load(f)

    # -- failures and settings -------------------------------------------------------------
    def failure_path(self, key: str) -> Path:
        return self.failures / f"{key}.json"

    def put_failure(self, key: str, record: dict[str, Any]) -> None:
        """Record why ``key`` failed (replaces an older failure record of it)."""
        write_text_atomic(self.failure_path(key), json.dumps(record, indent=1) + "\n")

    def iter_failures(self) -> Iterator[dict[str, Any]]:
        if not self.failures.is_dir():
            return
        for f in sorted(self.failures.glob("*.json")):
            with open(f, encoding="utf-8") as fh:
                yield json.load(fh)

    def put_settings(self, digest: str, record: dict[str, Any]) -> None:
        """Keep the settings a hash stands for (written once)."""
        path = self.settings / f"{digest[:16]}.json"
        if not path.exists():
            write_text_atomic(path, json.dumps(record, indent=1, sort_keys=True) + "\n")
