"""The daq bench's stall probes: one child process per CPU that sees when that CPU stalls.

A probe runs an empty loop on absolute deadlines at the bench's rate, pinned to its CPU
and at SCHED_FIFO :data:`PROBE_PRIORITY` (above any recorder priority a bench run uses),
and records every wake-up late by half a period or more (a *stall*: the host descheduling
that vCPU, an interrupt storm) and every timed piece of fixed work that took
:data:`PROBE_SLOW_FACTOR` times its usual time (a *slow* CPU: taken away in slices too
short to make a wake-up late). ``bench/daq_bench.py`` starts them beside each run
(:func:`start_probe`), reads them after it (:func:`read_probe`) and sorts the run's lost
cycles by whether they lie near one (:func:`near_stalls`).

Run on its own: ``python bench/stall_probe.py RATE SECONDS [CPU]`` prints the JSON of one
probe.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from typing import Any

import numpy as np

PROBE_WINDOW_S = 0.010  #: a lost/invalid cycle this close to a probe stall is the machine's
#: SCHED_FIFO priority of the probes: above any ``cell.rt_priority`` a bench run uses, so
#: the recorder never delays a probe (a probe wakes for microseconds per period)
PROBE_PRIORITY = 90
#: steps of the probe's timed work (:func:`probe_work`): some 20-40 us of Python, a few %
#: of a CPU at the bench's rates
PROBE_WORK_STEPS = 1000
#: a probe's work this many times slower than its median marks a slow CPU (a slice of the
#: recorder's cycle slowed 5-15 times was seen in cycles it lost with no late wake-up)
PROBE_SLOW_FACTOR = 4.0


def probe_work(n: int = 0) -> float:
    """The probe's fixed piece of work: a pure-Python loop of ``n`` steps
    (:data:`PROBE_WORK_STEPS` by default); returns how long it took (s)."""
    t0 = time.perf_counter()
    x = 0
    for i in range(n or PROBE_WORK_STEPS):
        x += i
    return time.perf_counter() - t0


def probe_main(rate: float, seconds: float, cpu: int | None = None) -> int:
    """The stall probe (a child process): an empty loop on absolute deadlines at ``rate``,
    pinned to ``cpu`` and at real-time priority :data:`PROBE_PRIORITY` when allowed, so it
    sees only what stalls or slows that CPU (the hypervisor, the host), not this bench's
    own threads. At each wake-up it times :func:`probe_work`: nothing in this machine can
    preempt it there, so a piece of work that took :data:`PROBE_SLOW_FACTOR` times its
    usual time means the CPU itself ran slow (taken away in slices too short to make a
    wake-up late). Prints JSON: its CPU and priority, how many slots it missed, every
    wake-up late by half a period or more (wall s, late s) and every slow piece of work
    (wall s, duration s).
    """
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})
    prio = f"SCHED_FIFO {PROBE_PRIORITY}"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PROBE_PRIORITY))
    except (OSError, AttributeError):
        prio = "normal"
    period = 1.0 / rate
    usual = float(np.median([probe_work() for _ in range(200)]))
    pace = threading.Event()
    stalls: list[tuple[float, float]] = []
    slow: list[tuple[float, float]] = []
    missed = 0
    offset = time.time() - time.perf_counter()
    next_t = time.perf_counter() + period
    for _ in range(max(1, int(seconds * rate))):
        now = time.perf_counter()
        if now < next_t:
            pace.wait(next_t - now)
        woke = time.perf_counter()
        late = woke - next_t
        if late >= 0.5 * period:
            stalls.append((next_t + offset, late))
            missed += late >= period
        took = probe_work()
        if took >= PROBE_SLOW_FACTOR * usual:
            slow.append((woke + offset, took))
        next_t += period
    print(json.dumps({"cpu": cpu, "priority": prio, "missed": missed, "stalls": stalls,
                      "slow": slow, "work_s": usual}))
    return 0


def cpus() -> list[int | None]:
    """The CPUs this process may run on (one probe each); [None] where unknown."""
    if hasattr(os, "sched_getaffinity"):
        return [*sorted(os.sched_getaffinity(0))]
    return [None]


def start_probe(rate: float, seconds: float) -> list[Any]:
    """One probe process per CPU (:func:`probe_main`)."""
    import subprocess

    return [subprocess.Popen([sys.executable, __file__, str(rate), str(seconds),
                              "" if c is None else str(c)],
                             stdout=subprocess.PIPE, text=True) for c in cpus()]


def read_probe(procs: list[Any]) -> dict[str, Any]:
    """The probes' results merged: ``missed`` per CPU (a list), every stall of any CPU."""
    missed: list[float] = []
    stalls: list[tuple[float, float]] = []
    slow: list[tuple[float, float]] = []
    prio = "?"
    for proc in procs:
        out, _ = proc.communicate(timeout=600)
        try:
            found: dict[str, Any] = json.loads(out)
        except ValueError:
            missed.append(float("nan"))
            continue
        missed.append(float(found["missed"]))
        stalls.extend((float(t), float(late)) for t, late in found["stalls"])
        slow.extend((float(t), float(took)) for t, took in found.get("slow", ()))
        prio = str(found["priority"])
    return {"priority": prio, "missed": missed, "stalls": sorted(stalls), "slow": sorted(slow)}


def near_stalls(events: np.ndarray, stalls: list[tuple[float, float]]) -> np.ndarray:
    """Which ``events`` (wall s; a bool per event) lie within PROBE_WINDOW_S of a probe
    stall ``(start, length)``: from the probe's deadline to its late wake-up, or over a
    slow piece of work (a stall is an interval; a cycle it cost is handed out after it
    ended)."""
    if not len(events) or not stalls:
        return np.zeros(len(events), bool)
    start = np.array([t for t, _ in stalls])
    end = start + np.array([late for _, late in stalls])
    ev = np.asarray(events)[:, None]
    gap = np.maximum(start[None, :] - ev, ev - end[None, :])  # <= 0 inside the stall
    return np.asarray(gap.min(axis=1) <= PROBE_WINDOW_S)


if __name__ == "__main__":
    _cpu = int(sys.argv[3]) if len(sys.argv) > 3 and sys.argv[3] else None
    sys.exit(probe_main(float(sys.argv[1]), float(sys.argv[2]), _cpu))
