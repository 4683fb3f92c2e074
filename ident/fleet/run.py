"""``ident fleet run``: identify every new session of a fleet and store its result once.

:func:`run_fleet` hashes each session file (SHA-256 of its bytes), keys it with the
settings' hash (:mod:`ident.fleet.keys`), leaves out every key the fleet folder already
holds a result for, hands the rest to a :class:`ident.fleet.runners.Runner` and writes
each result as it comes back (:meth:`ident.fleet.store.FleetStore.put_result`: atomic,
never twice), then rebuilds the table. Only this process writes the folder: workers
return results, so a worker killed mid-task leaves nothing on disk and Dask runs the
task again elsewhere; this process killed leaves every finished result in place and
the rerun identifies only the rest. A session that fails is recorded with its one
sentence in ``failures/`` and does not stop the others; it is tried again on the next
run.

:class:`FleetRun` says what happened and what the bookkeeping (hashing, skipping,
writing, the table) cost, apart from the identifications.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ident.fleet.keys import result_key
from ident.fleet.runners import Job, Runner
from ident.fleet.store import FleetStore

__all__ = ["FleetRun", "run_fleet"]

log = logging.getLogger(__name__)


@dataclass
class FleetRun:
    """The outcome of one :func:`run_fleet`.

    Attributes:
        sessions: session files given.
        skipped: of them, already identified with these settings (or given twice).
        identified: newly identified and written.
        failures: ``{session, key, kind, sentence}`` of the sessions that failed.
        runner: what ran the tasks.
        seconds: wall time of the run (s).
        bookkeeping_s: of it, this process's own work: hashing, keys, writing results
            and failures, the table (s).
        task_seconds: the identifications' own time as the tasks measured it (s).
        worker_memory_mb: peak resident memory per worker process at the end (MiB).
        written: keys written by this run.
        refused: results not written because their key had one already (a second
            writer); 0 unless two runs raced past the folder's lock.
        table: the table written.
        costs: the bookkeeping's parts (s): ``hash_s`` (settings, hashing, keys),
            ``write_s`` (validating and writing results and failures), ``table_s``.
    """

    sessions: int = 0
    skipped: int = 0
    identified: int = 0
    failures: list[dict[str, Any]] = field(default_factory=list)
    runner: str = ""
    seconds: float = 0.0
    bookkeeping_s: float = 0.0
    task_seconds: float = 0.0
    worker_memory_mb: dict[str, float] = field(default_factory=dict)
    written: list[str] = field(default_factory=list)
    refused: int = 0
    table: Path | None = None
    costs: dict[str, float] = field(default_factory=lambda: {"hash_s": 0.0, "write_s": 0.0,
                                                             "table_s": 0.0})


def run_fleet(
    sessions: Sequence[Path],
    out: str | Path,
    settings: Any,
    runner: Runner,
    *,
    on_record: Callable[[dict[str, Any]], None] | None = None,
) -> FleetRun:
    """Identify the ``sessions`` not yet in the fleet folder ``out`` with ``settings``
    (:class:`ident.fleet.settings.FleetSettings`) on ``runner`` (an entered
    :class:`ident.fleet.runners.Runner`). ``on_record(record)`` is called after each
    record is stored."""
    from ident.fleet.table import refresh_table, rows_of
    from ident.session.rules import sha256_file

    t0 = time.perf_counter()
    outcome = FleetRun(sessions=len(sessions), runner=runner.describe())
    with FleetStore(out) as store:
        tb = time.perf_counter()
        digest = settings.digest()
        store.put_settings(digest, settings.record())
        done = store.done_keys()
        jobs: list[Job] = []
        keys: set[str] = set()
        for path in sessions:
            try:
                key = result_key(sha256_file(path), digest)
            except OSError as exc:
                outcome.failures.append({"session": str(path), "key": None, "kind": "input",
                                         "sentence": f"{path}: cannot read the file ({exc})."})
                continue
            if key in done or key in keys:
                outcome.skipped += 1
                continue
            keys.add(key)
            jobs.append(Job(path.resolve(), key))
        log.info("%d session(s): %d already identified, %d to identify on %s",
                 len(sessions), outcome.skipped, len(jobs), outcome.runner)
        outcome.costs["hash_s"] = time.perf_counter() - tb
        new_rows: list[dict[str, Any]] = []
        for rec in runner.run(jobs, settings, digest):
            tb = time.perf_counter()
            outcome.task_seconds += float(rec.get("seconds", 0.0))
            if rec["ok"]:
                if store.put_result(rec["key"], rec["result"]):
                    outcome.identified += 1
                    outcome.written.append(rec["key"])
                    new_rows.extend(rows_of(rec["result"]))
            else:
                fail = {k: rec.get(k) for k in ("session", "key", "kind", "sentence")}
                store.put_failure(rec["key"], fail)
                outcome.failures.append(fail)
            outcome.costs["write_s"] += time.perf_counter() - tb
            if on_record is not None:
                on_record(rec)
        outcome.refused = store.refused
        outcome.worker_memory_mb = runner.worker_memory_mb()
        tb = time.perf_counter()
        outcome.table = refresh_table(store, new_rows)
        outcome.costs["table_s"] = time.perf_counter() - tb
    outcome.bookkeeping_s = sum(outcome.costs.values())
    outcome.seconds = time.perf_counter() - t0
    return outcome
