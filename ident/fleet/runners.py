"""Where fleet tasks run: one small ABC, two backends chosen by name.

:class:`SerialRunner` (``serial``): the plain loop in this process (the baseline the
bench compares against, and a fallback without a cluster). :class:`DaskRunner`
(``dask``): dask.distributed, an existing engine rather than a pool of our own: an
embedded :class:`distributed.LocalCluster` (one single-threaded worker process per
core this process may run on, no dashboard) unless a scheduler address is given
(``--scheduler tcp://HOST:PORT``, else Dask's own ``DASK_SCHEDULER_ADDRESS``
convention). Dask reschedules the tasks of a worker that dies on the others; a task
that killed ``distributed.scheduler.allowed-failures`` workers comes back as a failure
record. Dask is imported only here, and only when a :class:`DaskRunner` is entered.

Both are context managers with an idempotent :meth:`Runner.close`; :meth:`Runner.run`
yields one record (:func:`ident.fleet.task.identify_one`) per job, in completion order.
"""

from __future__ import annotations

import abc
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ident.fleet.errors import ClusterError, FleetInputError

__all__ = ["RUNNERS", "DaskRunner", "Job", "Runner", "SerialRunner", "cores", "make_runner"]

log = logging.getLogger(__name__)

#: Dask's loggers, held to errors unless debugging (its start-up and shut-down
#: chatter, e.g. a worker killed after a slow close, is no news to a fleet run's user)
QUIET_LOGGERS = ("distributed", "tornado", "bokeh")


def cores() -> int:
    """CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Job:
    """One session to identify: its file and result key."""

    path: Path
    key: str


class Runner(abc.ABC):
    """Runs fleet tasks; a context manager."""

    name = ""

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:  # noqa: B027 (a runner without resources has nothing to do)
        """Release the runner's resources (idempotent)."""

    @abc.abstractmethod
    def run(self, jobs: Sequence[Job], settings: Any, settings_hash: str
            ) -> Iterator[dict[str, Any]]:
        """One record per job, as each completes."""

    def worker_memory_mb(self) -> dict[str, float]:
        """Peak resident memory of each worker process, MiB."""
        from ident.fleet.task import peak_rss_mb

        return {f"pid {os.getpid()}": peak_rss_mb()}

    def describe(self) -> str:
        return self.name


class SerialRunner(Runner):
    """The plain loop, in this process."""

    name = "serial"

    def run(self, jobs: Sequence[Job], settings: Any, settings_hash: str
            ) -> Iterator[dict[str, Any]]:
        from ident.fleet.task import identify_one

        for job in jobs:
            yield identify_one(str(job.path), job.key, settings, settings_hash)


class DaskRunner(Runner):
    """dask.distributed: an embedded local cluster, or the scheduler at ``scheduler``."""

    name = "dask"
    #: seconds to wait for the scheduler / the local cluster's workers
    CONNECT_TIMEOUT_S = 60.0

    def __init__(self, scheduler: str | None = None, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise FleetInputError(f"--workers must be at least 1, got {workers}.")
        self.scheduler = scheduler
        self.workers = workers
        self.client: Any = None
        self.cluster: Any = None

    def __enter__(self) -> DaskRunner:
        self.open()
        return self

    def open(self) -> None:
        import dask
        from distributed import Client, LocalCluster

        address = self.scheduler or dask.config.get("scheduler-address", None)
        if not logging.getLogger().isEnabledFor(logging.DEBUG):  # -v -v shows Dask's own
            for name in QUIET_LOGGERS:
                logging.getLogger(name).setLevel(logging.ERROR)
        try:
            if address:
                self.client = Client(address, timeout=self.CONNECT_TIMEOUT_S)
            else:
                # the workers' statistical profiler samples every thread's stack every
                # 10 ms under the interpreter lock: no use to a batch of identifications
                dask.config.set({"distributed.worker.profile.enabled": False})
                self.cluster = LocalCluster(
                    n_workers=self.workers or cores(), threads_per_worker=1, processes=True,
                    dashboard_address=None, silence_logs=logging.ERROR)
                self.client = Client(self.cluster, timeout=self.CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            self.close()
            where = f"the Dask scheduler at {address}" if address else "a local Dask cluster"
            raise ClusterError(f"cannot reach {where} ({exc}).") from exc
        self.scheduler = address

    def close(self) -> None:
        client, cluster = self.client, self.cluster
        self.client = self.cluster = None
        for thing in (client, cluster):
            if thing is not None:
                try:
                    thing.close()
                except Exception as exc:  # closing must not hide the run's own outcome
                    log.debug("closing %r: %s", thing, exc)

    def describe(self) -> str:
        if self.client is None:
            return "dask (not open)"
        n = len(self.client.scheduler_info().get("workers", {}))
        where = self.scheduler or "local cluster"
        return f"dask ({where}, {n} worker(s))"

    def worker_pids(self) -> dict[str, int]:
        """Process id of each worker (tests kill one)."""
        return dict(self.client.run(os.getpid))

    def worker_memory_mb(self) -> dict[str, float]:
        from ident.fleet.task import peak_rss_mb

        return {str(k): float(v) for k, v in self.client.run(peak_rss_mb).items()}

    def run(self, jobs: Sequence[Job], settings: Any, settings_hash: str
            ) -> Iterator[dict[str, Any]]:
        from distributed import as_completed

        from ident.fleet.task import identify_one

        if self.client is None:
            self.open()
        by_future: dict[Any, Job] = {}
        for job in jobs:
            fut = self.client.submit(identify_one, str(job.path), job.key, settings,
                                     settings_hash, key=f"ident-{job.key}", pure=False)
            by_future[fut] = job
        for fut in as_completed(list(by_future)):
            job = by_future.pop(fut)
            try:
                rec = fut.result()
            except Exception as exc:  # the task never returned (workers died under it)
                rec = {"key": job.key, "session": str(job.path), "ok": False,
                       "kind": "cluster",
                       "sentence": f"{job.path}: the cluster could not run its "
                                   f"identification ({type(exc).__name__}: {exc})."}
            fut.release()
            yield rec


RUNNERS: dict[str, Callable[..., Runner]] = {"serial": SerialRunner, "dask": DaskRunner}


def make_runner(name: str, **options: Any) -> Runner:
    """The runner registered as ``name`` (``serial``, ``dask``)."""
    try:
        factory = RUNNERS[name]
    except KeyError:
        raise FleetInputError(f"unknown runner {name!r}; choose one of "
                              f"{', '.join(RUNNERS)}.") from None
    if name == "serial":
        return factory()
    return factory(**options)
