"""Fleet throughput: the plain serial loop against the local Dask cluster, on simulated sessions.

Writes a simulated fleet (``daq sim fleet``'s generator: ``--robots`` robots, as many
days as ``--sessions`` needs, the shipped fourier5 trajectory at ``--sample-rate``), then
identifies it twice with the same settings (WLS, ``ident fleet``'s default) into two
fresh fleet folders:

1. the plain serial loop (``ident fleet run --serial``: the same bookkeeping, one
   session after the other in this process);
2. the embedded local cluster (``ident fleet run``: one worker process per core), in
   two stages, the first quarter of the sessions and then the rest, so each worker's
   peak resident memory can be read after a quarter and after all of them (flat when a
   worker's memory does not grow with the sessions it has done).

Prints sessions per minute of each (cluster start-up shown apart, not in the rate),
the speed-up, the peak memory per worker after each stage, and the bookkeeping cost
per session (hashing, keys, writing the result and the table: this process's own
work beside the identifications). The load average is printed beside the figures:
on a shared machine they are only as good as the CPU the bench got.

    .venv/bin/python bench/fleet_bench.py [--sessions 200] [--robots 10] [--sample-rate 50]
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import tempfile
import time
from pathlib import Path


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} CPUs"


def main() -> None:
    # as the ident CLI does before numpy loads (and Dask's nanny does for its workers):
    # one BLAS thread, else the serial loop's small factorisations fight over the cores
    from ident.kit.clikit import prepare_environment

    prepare_environment()
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sessions", type=int, default=200)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--sample-rate", type=float, default=50.0, help="session sample rate, Hz (50)")
    ap.add_argument("--workers", type=int, default=None, help="default: one per core")
    ap.add_argument("--keep", metavar="DIR", help="keep the sessions and fleets here")
    args = ap.parse_args()

    from daq.config import load_config
    from daq.sim_fleet import FleetSpec, demo_events, write_fleet
    from ident.fleet.keys import expand
    from ident.fleet.run import run_fleet
    from ident.fleet.runners import DaskRunner, SerialRunner, cores
    from ident.fleet.settings import FleetSettings

    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="fleet_bench_"))
    root.mkdir(parents=True, exist_ok=True)
    days = math.ceil(args.sessions / args.robots)
    print(f"# fleet bench: {args.sessions} sessions ({args.robots} robots x {days} days, "
          f"fourier5 at {args.sample_rate:g} Hz), {cores()} cores; {_load()}")
    t0 = time.perf_counter()
    spec = FleetSpec(robots=args.robots, days=days, rate_hz=args.sample_rate,
                     events=demo_events(args.robots, days))
    write_fleet(spec, load_config(), root / "sessions")
    sessions = expand([root / "sessions"])[: args.sessions]
    gen_s = time.perf_counter() - t0
    print(f"generated {len(sessions)} sessions in {gen_s:.1f} s "
          f"({60 * len(sessions) / gen_s:.0f} sessions/min, offline: no bus)")
    settings = FleetSettings()

    with SerialRunner() as serial:
        s_run = run_fleet(sessions, root / "serial", settings, serial)
    s_rate = 60 * s_run.identified / s_run.seconds
    print(f"serial loop:   {s_run.identified} sessions in {s_run.seconds:.1f} s = "
          f"{s_rate:.1f} sessions/min; bookkeeping {1e3 * s_run.bookkeeping_s / len(sessions):.1f} "
          f"ms/session; {_load()}")

    quarter = max(1, len(sessions) // 4)
    t0 = time.perf_counter()
    with DaskRunner(workers=args.workers) as cluster:
        start_s = time.perf_counter() - t0
        first = run_fleet(sessions[:quarter], root / "cluster", settings, cluster)
        mem_quarter = first.worker_memory_mb
        rest = run_fleet(sessions, root / "cluster", settings, cluster)
        mem_all = rest.worker_memory_mb
        described = cluster.describe()
    c_n = first.identified + rest.identified
    c_s = first.seconds + rest.seconds
    c_book = first.bookkeeping_s + rest.bookkeeping_s
    c_rate = 60 * c_n / c_s
    print(f"local cluster: {c_n} sessions in {c_s:.1f} s = {c_rate:.1f} sessions/min on "
          f"{described} (start-up {start_s:.1f} s apart); bookkeeping "
          f"{1e3 * c_book / len(sessions):.1f} ms/session; {_load()}")
    print(f"speed-up: {c_rate / s_rate:.2f}x the serial loop (goal >= 1.8x)")
    print(f"identification time per session as the tasks measured it: serial "
          f"{s_run.task_seconds / max(1, s_run.identified):.3f} s, cluster workers "
          f"{(first.task_seconds + rest.task_seconds) / max(1, c_n):.3f} s")
    for label, mem in (("after 1/4", mem_quarter), ("after all", mem_all)):
        print(f"peak memory per worker {label}: " + ", ".join(
            f"{v:.0f} MiB" for _, v in sorted(mem.items())))
    for label, runs in (("serial", [s_run]), ("cluster", [first, rest])):
        parts = {k: sum(r.costs[k] for r in runs) for k in s_run.costs}
        print(f"bookkeeping per session ({label}): " + ", ".join(
            f"{k[:-2]} {1e3 * v / len(sessions):.1f} ms" for k, v in parts.items()))
    failed = len(s_run.failures) + len(first.failures) + len(rest.failures)
    if failed:
        print(f"{failed} session(s) failed (the rates count only the identified ones)")
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
