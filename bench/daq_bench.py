"""daq bench: SYNC rates six simulated drives sustain, jitter, CPU use, bus load.

Run: ``.venv/bin/python bench/daq_bench.py [--seconds 60] [--rates 200,350,500,750,1000]``
(``--seconds 5`` for a quick look). Prints; asserts nothing.

For each rate a :class:`drivers.sim.cell.SimCell` (six drives on a private
``virtual`` channel, in this process) is driven by :class:`drivers.cell.drive_cell.DriveCell`
holding the measured pose for ``--seconds``; a rate is *sustained* when no cycle was
lost (no gap in the cycle counter, no invalid row). Jitter is the spread of the
master's SYNC period (``CycleSample.t`` differences); CPU is ``time.process_time``
of the whole process (master + simulator + journal) over wall time; ``rec`` is the
recorder alone (every thread but the simulated drives', from ``/proc`` per-thread
CPU times): what the recorder would use on the cell PC, where the drives are real.
``runq`` is how long the process's threads were ready to run but waited for a CPU
(``/proc/self/task/*/schedstat``), per second of wall time: CPU taken by OTHER
processes, which no code in here can win back; lost cycles on a loaded machine go
with it. ``--nice -10`` (needs the privilege) shows the same run with a higher
scheduling priority, as a cell PC would give its recorder.
The bus load comes from frame lengths (:mod:`daq.busload`).
``stale`` / ``ambig``: rows whose answer could belong to two SYNCs (invalid and flagged)
and the answers that could (used in neither); zero on a bus that stamps wire times.
``--link-rates`` (default 200 and 500 Hz) runs the same cell in its own process: ``daq sim
serve --link`` in a child process (started and always stopped here), the master on a
:mod:`drivers.bus.simlink` to it, whose frames carry their wire times as the virtual
bus's do. Those ``link`` rows are the recorder alone, as on the cell PC where the drives are
hardware with their own processors: every figure in them (lost, invalid, CPU) is the
recorder's own; in the in-process rows the simulated drives share its CPU and interpreter
lock, so part of what is lost there is the simulator's.
``--slcan-rates`` (default 200 Hz) runs the same over slcan on loopback: ``daq sim serve``
in a child process, the master through python-can's slcan client on
``socket://127.0.0.1:PORT``, whose frames are stamped on arrival (the answer book's
ARRIVAL rules).
During each run one probe process per CPU (:mod:`stall_probe`; pinned to it, at a
real-time priority above the recorder's when allowed: ``PROBE_PRIORITY``) runs the empty
loop and records when that CPU stalled; the bench counts how many of the cell's lost or
invalid cycles fall within :data:`PROBE_WINDOW_S` of such a stall (``at stall``) and how many do not
(``own``). On a shared VM those stalls (the host descheduling a virtual CPU, seen here in
bursts about 100 ms apart, on each CPU separately about half of the time) hit whatever
runs on that CPU, and no code in a process can win those cycles back. One probe per CPU,
because a probe sees only the stalls of the CPU it runs on; above the recorder's
priority, because a probe the recorder could preempt would take the recorder's own
delays for stalls of the machine. A late wake-up is not the only way a CPU is taken
away: a vCPU the host runs in short slices (or slows) makes every piece of work take
several times longer without making any wake-up late. So at each wake-up a probe also
times a fixed piece of work (``stall_probe.probe_work``); the losses not near a stall but within
:data:`PROBE_WINDOW_S` of a piece of work ``PROBE_SLOW_FACTOR`` times slower than
usual are counted apart (``at slow``), and ``own`` is what is near neither.
``--cpu-latency-us 0`` runs the recorder as ``cell.cpu_latency_us = 0`` does
(:mod:`drivers.realtime.cpu_latency`: idle CPUs poll instead of sleeping while the cycles run).
In the ``link`` rows an invalid row is the simulator's (``sim``) when it lacks a joint
whose answer the simulated cell sent a period or more after the wire time it claims,
stamped within :data:`PROBE_WINDOW_S` before the row. ``--explain`` prints each own loss
with the nearest probe stall, slow work and simulator late send; ``--sim-log DIR`` keeps
the simulated cell's log.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from daq.busload import bus_load  # noqa: E402
from daq.config import load_config  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from stall_probe import (  # noqa: E402
    PROBE_SLOW_FACTOR,
    PROBE_WINDOW_S,
    near_stalls,
    read_probe,
    start_probe,
)


def print_bus_load(n: int, heartbeat_ms: float, rates: list[float]) -> None:
    print("bus load of the PDO layout: per cycle 1 SYNC + n RPDO (6 B) + n TPDO (8 B) + the "
          f"latch frame (4 B), plus heartbeats every {heartbeat_ms:g} ms; n = {n}")
    for stuffing in (True, False):
        tag = "worst-case bit stuffing" if stuffing else "no stuffing (nominal)"
        for bitrate in (500_000, 1_000_000):
            b = bus_load(n, 200.0, bitrate, heartbeat_period_ms=heartbeat_ms, latch_bytes=4,
                         worst_case_stuffing=stuffing)
            parts = []
            for r in rates:
                at = bus_load(n, r, bitrate, heartbeat_period_ms=heartbeat_ms, latch_bytes=4,
                              worst_case_stuffing=stuffing)
                parts.append(f"{r:g} Hz {100 * at.load:.0f} %")
            loads = ", ".join(parts)
            print(f"  {bitrate // 1000:>5} kbit/s, {tag}: {b.bits_per_cycle} bit/cycle, "
                  f"max {b.max_rate_hz:.0f} Hz; load {loads}")


def thread_times() -> dict[int, tuple[float, float]]:
    """``{native thread id: (CPU s, run-queue wait s)}`` of this process (Linux; else {})."""
    out: dict[int, tuple[float, float]] = {}
    for t in threading.enumerate():
        tid = t.native_id
        try:
            with open(f"/proc/self/task/{tid}/schedstat") as fh:
                cpu_ns, wait_ns = fh.read().split()[:2]
        except (OSError, ValueError, TypeError):
            continue
        if tid is not None:
            out[tid] = (int(cpu_ns) / 1e9, int(wait_ns) / 1e9)
    return out


def sim_thread_ids(sim: Any) -> set[int]:
    """Native ids of the simulated drives' threads (receive thread + heartbeat producers)."""
    ids: set[int] = set()
    notifier = getattr(sim.network, "notifier", None)
    for r in getattr(notifier, "_readers", []):
        if isinstance(r, threading.Thread) and r.native_id is not None:
            ids.add(r.native_id)
    for d in sim.drives:
        thread = getattr(d.heartbeat, "_thread", None)
        if thread is not None and thread.native_id is not None:
            ids.add(thread.native_id)
    return ids


def run_rate(cfg: Any, rate: float, seconds: float, journal_dir: Path,
             slcan_url: str | None = None, link: str | None = None,
             sync_producer: str = "loop",
             slcan_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """One hold-still run at ``rate`` Hz; returns lost, invalid, jitter and CPU figures.
    ``slcan_url``: the drives are behind that slcan bridge; ``link``: at the other end of
    that simlink channel (either way no simulator in here). ``sync_producer``: who sends
    the SYNC (``"bus"``: python-can's periodic sender, the loop following its echo;
    ``held``: SYNCs at which a drive held the previous setpoint)."""
    from daq.journal import JournalWriter
    from daq.sim_serve import make_sim_cell
    from drivers.cell.drive_cell import DriveCell
    from drivers.cycle.guard import SetpointGuard
    from drivers.spec import BusSpec

    n = len(cfg.joints)
    bus = BusSpec(interface="virtual", channel=f"dynid-bench-{rate:g}", bitrate=cfg.bus.bitrate)
    if slcan_url is not None:
        bus = BusSpec(interface="slcan", channel=slcan_url, bitrate=cfg.bus.bitrate,
                      options=dict(slcan_options or {}))
    if link is not None:
        bus = BusSpec(interface="simlink", channel=link, bitrate=cfg.bus.bitrate)
    remote = slcan_url is not None or link is not None
    big = np.full(n, 1e3)
    guard = SetpointGuard(-big, big, big, big * 1e3, 1.0 / rate)
    n_cycles = int(seconds * rate)
    ts = np.full(n_cycles, np.nan)
    walls = np.full(n_cycles, np.nan)
    cycles = np.full(n_cycles, -1, np.int64)
    invalid = 0
    stale = 0
    ambiguous = 0
    count = 0
    valid_rows = np.ones(n_cycles, bool)
    missing_of: dict[int, list[int]] = {}  # row -> the joints it has no answer of (invalid)
    error = ""
    jpath = journal_dir / f"bench-{rate:g}.journal.arrows"
    with contextlib.ExitStack() as stack:
        sim = None if remote else stack.enter_context(make_sim_cell(cfg, bus))
        cell = stack.enter_context(DriveCell(bus, cfg.joints, cfg.eds, guard=guard,
                                             heartbeat_period_ms=cfg.heartbeat_period_ms,
                                             sync_producer=sync_producer))
        cell.loop.RT_PRIORITY = cfg.rt_priority  # as the recorder sets them
        cell.loop.CPU_LATENCY_US = cfg.cpu_latency_us
        cell.connect()
        q0 = np.asarray(cell.positions(), float)
        journal = stack.enter_context(JournalWriter(jpath, n, rate))
        cell.start(rate)

        def on_sample(s: Any) -> None:
            nonlocal invalid, count, stale
            journal.append(s)
            stale += bool(getattr(s, "stale", False))
            if count < n_cycles:
                ts[count] = s.t
                walls[count] = time.time()
                cycles[count] = s.cycle
            if not bool(np.all(s.valid)):
                invalid += 1
                if count < n_cycles:
                    valid_rows[count] = False
                    missing_of[count] = [int(j) for j in np.flatnonzero(~s.valid)]
            count += 1

        sim_ids = sim_thread_ids(sim) if sim is not None else set()
        tt0 = thread_times()
        cpu0, wall0, thr0 = time.process_time(), time.perf_counter(), time.thread_time()
        skipped = 0
        skipped_before: tuple[int, ...] = ()
        try:
            summary = cell.run(lambda k: q0, n_cycles, on_sample, rate)
            skipped, skipped_before = summary.lost_cycles, summary.skipped_before
        except Exception as exc:  # a bench reports, it does not stop
            error = f"{type(exc).__name__}: {exc}"
        ambiguous = int(getattr(cell, "ambiguous_answers", 0))
        master_bus = getattr(cell.network, "bus", None)
        frames = int(getattr(master_bus, "frames_read", 0))
        mode = cell.stamp_mode.name.lower()
        book = cell.loop.book
        off_fit, late_wire = int(book.off_fit), int(book.late_on_wire)
        # the simulator's late answers, where its drives are behind a simlink
        held = int(getattr(cell, "held_setpoints", 0))
        late_sends = list(getattr(getattr(cell.network, "bus", None), "late_sends", ()))
        tpdo_of = [d.layout.tpdo_cob_id if d.layout is not None else -1 for d in cell.drives]
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        loop_cpu = time.thread_time() - thr0
        tt1 = thread_times()
    both = [(tid, tt1[tid], tt0[tid]) for tid in tt1 if tid in tt0]
    sim_cpu = sum(a[0] - b[0] for tid, a, b in both if tid in sim_ids)
    runq = sum(a[1] - b[1] for _, a, b in both)
    jpath.unlink(missing_ok=True)
    got = cycles[cycles >= 0]
    # lost: SYNC slots the master skipped (late by a whole period) or never reached
    lost = skipped + (n_cycles - count if count < n_cycles else 0)
    ok = np.isfinite(ts)
    # when each skip and each invalid row was handed out: a skip at the hand-out of the
    # cycle right after it, once per slot it skipped (from the gap in the SYNC times)
    at_cycle = {int(c): i for i, c in enumerate(cycles[:count])}
    skip_rows = [at_cycle[k] for k in skipped_before if k in at_cycle and at_cycle[k] > 0]
    slots = [max(1, round((ts[i] - ts[i - 1]) * rate) - 1) for i in skip_rows]
    skip_at = np.repeat(np.array([walls[i] for i in skip_rows]), slots)
    bad_rows = [int(i) for i in np.flatnonzero(~valid_rows[:count])]
    # an invalid row lacking a joint whose answer the simulator sent a period or more
    # after the wire time it claims, stamped within PROBE_WINDOW_S before the row was
    # handed out, is the simulator's loss, not the recorder's (a hardware drive answers
    # in time)
    mine = [i for i in bad_rows
            if not sim_was_late(walls[i], missing_of[i], tpdo_of, late_sends, rate)]
    period = np.diff(ts[ok])
    dev = np.abs(period - 1.0 / rate) if period.size else np.array([np.nan])
    return {
        "rate": rate,
        "received": float(len(got)),
        "n_cycles": float(n_cycles),
        "valid_rows": float(count - invalid),
        "handed": float(count),
        "wall": float(wall),
        "frames": float(frames),
        "mode": mode,
        "off_fit": float(off_fit),
        "late_wire": float(late_wire),
        "lost": float(lost),
        "invalid": float(invalid),
        "stale": float(stale),
        "ambiguous": float(ambiguous),
        "held": float(held),
        "producer": sync_producer,
        "p50_us": float(np.percentile(dev, 50) * 1e6),
        "p99_us": float(np.percentile(dev, 99) * 1e6),
        "max_us": float(np.max(dev) * 1e6),
        "cpu": cpu / wall if wall > 0 else float("nan"),
        "loop_cpu": loop_cpu / wall if wall > 0 else float("nan"),
        "rec_cpu": ((cpu - sim_cpu) / wall if wall > 0 and both and (sim_ids or remote)
                    else float("nan")),
        "runq": runq / wall if wall > 0 and both else float("nan"),
        "error": error,
        "events": np.concatenate([skip_at, walls[mine]]),
        # what each event was, for --explain (same order)
        "event_what": ([f"skip before cycle {cycles[i]}"
                        for i, k in zip(skip_rows, slots, strict=True) for _ in range(k)]
                       + [f"invalid row, cycle {cycles[i]}, no answer of joint "
                          + ",".join(f"{j + 1} (0x{tpdo_of[j]:03X})" for j in missing_of[i])
                          for i in mine]),
        "late_sends": late_sends,
        "skip_events": float(len(skip_at)),  # the first ones of "events"
        "sim": float(len(bad_rows) - len(mine)),
    }


def sim_was_late(handed_out: float, joints: list[int], tpdo_of: list[int],
                 late_sends: list[tuple[float, float, int]], rate: float) -> bool:
    """Did the simulator send the answer of one of ``joints`` (their TPDO COB-IDs
    ``tpdo_of``) a period or more after the wire time it claims, stamped within
    PROBE_WINDOW_S before ``handed_out`` (wall s)? ``late_sends``: the simlink's
    ``(stamp, send time - stamp, COB-ID)``."""
    cobs = {tpdo_of[j] for j in joints}
    return any(cob in cobs and by >= 1.0 / rate and 0.0 <= handed_out - stamp <= PROBE_WINDOW_S
               for stamp, by, cob in late_sends)


def bare_loop(rate: float, seconds: float) -> dict[str, float]:
    """The machine's own floor: an empty loop on absolute deadlines (the master loop's
    timing scheme, with no CAN, no simulator, no other thread), ``seconds`` at ``rate``.
    Slots it misses, no master could keep on this machine."""
    period = 1.0 / rate
    n = max(1, int(seconds * rate))
    pace = threading.Event()  # never set: only paces the loop, as DriveCell does
    late = np.empty(n)
    next_t = time.perf_counter() + period
    for k in range(n):
        now = time.perf_counter()
        if now < next_t:
            pace.wait(next_t - now)
        late[k] = time.perf_counter() - next_t
        next_t += period
    return {"p50_us": float(np.percentile(late, 50)) * 1e6,
            "p99_us": float(np.percentile(late, 99)) * 1e6,
            "max_us": float(late.max()) * 1e6,
            "missed": float(np.sum(late >= period))}


@contextlib.contextmanager
def sim_server(config: str | None, rate: float, tmp: Path, link: bool = False,
               rt_priority: int = 0, log_path: Path | None = None) -> Any:
    """``daq sim serve`` (``--link``) in a child process; yields its slcan ``socket://``
    URL (its simlink channel); always stopped (SIGTERM, then kill, by its pid).
    ``rt_priority``: the child and every thread it starts under SCHED_FIFO at that
    priority (0: unchanged), as hardware drives are never preempted by the PC's processes.
    ``log_path``: the child's log (its standard error) is appended there (else dropped)."""
    import subprocess

    def realtime() -> None:  # in the child, before exec: its threads inherit the policy
        if rt_priority:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))

    ready = tmp / f"serve-{rate:g}-{int(link)}.port"
    ready.unlink(missing_ok=True)  # a server started before wrote the same name
    cmd = [str(Path(sys.executable).parent / "daq"), "sim", "serve", "--rate", f"{rate:g}",
           "--ready-file", str(ready)]
    if config:
        cmd += ["--config", config]
    if link:
        cmd += ["--link"]
    err: Any = subprocess.DEVNULL if log_path is None else log_path.open("ab")
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err,
                                preexec_fn=realtime if rt_priority else None)
    finally:
        if log_path is not None:
            err.close()  # the child has its own copy
    try:
        deadline = time.monotonic() + 30.0
        pace = threading.Event()
        while not ready.exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"daq sim serve did not start (exit {proc.poll()})")
            pace.wait(0.05)
        port = int(ready.read_text())
        yield f"127.0.0.1:{port}" if link else f"socket://127.0.0.1:{port}"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def print_row(label: str, rate: float, r: dict[str, Any], load: float,
              explain: bool = False) -> None:
    probe = "/".join(f"{m:.0f}" for m in r.get("probe", [])) or "-"
    print(f"{label:>7} {rate:>6g} {r['received']:>9.0f} {r['lost']:>6.0f} {r['invalid']:>8.0f} "
          f"{r['stale']:>6.0f} {r['ambiguous']:>6.0f} "
          f"{r['p50_us']:>11.0f} {r['p99_us']:>8.0f} {r['max_us']:>8.0f} "
          f"{100 * r['cpu']:>5.0f}% {100 * r['rec_cpu']:>4.0f}% "
          f"{100 * r['loop_cpu']:>4.0f}% {r['runq']:>5.2f} {load:>5.2f} "
          f"{probe:>9} {r.get('sim', float('nan')):>5.0f} {r.get('at_stall', float('nan')):>8.0f} "
          f"{r.get('at_slow', float('nan')):>7.0f} {r.get('own', float('nan')):>5.0f}"
          + (f" ({r['own_skips']} skipped)" if r.get("own") else "")
          + (f"  held {r['held']:.0f}" if r.get("producer") == "bus" else "")
          + (f"  ({r['error']})" if r["error"] else ""))
    for line in r.get("explain", []) if explain else []:
        print(f"        own loss: {line}")


def probed_run(cfg: Any, rate: float, seconds: float, tmp: Path, **where: str) -> dict[str, Any]:
    """:func:`run_rate` with the probes running beside it; adds ``probe`` (missed slots per
    CPU) and sorts the skipped slots and invalid rows not the simulator's: ``at_stall``
    (near a probe's late wake-up), ``at_slow`` (the others near a probe's slow work) and
    ``own`` (near neither)."""
    probes = start_probe(rate, seconds + 3.0)  # covers set-up and the run
    r: dict[str, Any] = run_rate(cfg, rate, seconds, tmp, **where)
    pr = read_probe(probes)
    r["probe"] = pr["missed"]
    events = np.asarray(r["events"])
    stalled = near_stalls(events, pr["stalls"])
    slowed = near_stalls(events, pr["slow"]) & ~stalled
    r["at_stall"], r["at_slow"] = int(stalled.sum()), int(slowed.sum())
    r["own"] = len(events) - r["at_stall"] - r["at_slow"]
    own = ~stalled & ~slowed
    r["own_skips"] = int(own[:int(r["skip_events"])].sum())  # the rest: invalid rows
    r["explain"] = [explain(float(e), str(what), pr, r["late_sends"])
                    for e, what, mine in zip(events, r["event_what"], own, strict=True) if mine]
    return r


def explain(at: float, what: str, probe: dict[str, Any],
            late_sends: list[tuple[float, float, int]]) -> str:
    """One own loss (handed out at wall time ``at``) and the nearest machine evidence:
    the probes' nearest stall and slow work, the simulator's nearest late send."""
    def nearest(items: list[tuple[float, float]]) -> str:
        if not items:
            return "none"
        t, v = min(items, key=lambda x: abs(x[0] - at))
        return f"{1e3 * (t - at):+.1f} ms ({1e3 * v:.2f} ms)"
    sends = [(stamp, by) for stamp, by, _ in late_sends]
    clock = time.strftime("%H:%M:%S", time.localtime(at)) + f"{at % 1:.3f}"[1:]
    return (f"{what} at {clock}: nearest probe stall {nearest(probe['stalls'])}, slow work "
            f"{nearest(probe['slow'])}, simulator late send {nearest(sends)}")


def slcan_rows(args: Any, cfg: Any, tmp: Path, sim_prio: int) -> None:
    """The slcan rows: each rate, with and without the adapter's time stamps, with dynid's
    reader (or python-can's own), quiet and beside ``nice 10`` burners; one line each."""
    from burners import burners

    rates = [float(x) for x in args.slcan_rates.split(",") if x.strip()]
    if not rates:
        return
    print("\nslcan on loopback (daq sim serve in a child process): rows valid of those "
          "planned; stale rows (never valid); ambiguous answers; lost SYNC slots; rec: the "
          "recorder's CPU (its whole process) per wall second and per frame read; off-fit / "
          "late: answers whose device stamp fits no cycle / stamped after their SYNC's "
          "fitted time (its SYNC reached the bus late); burn: CPU burners at nice 10")
    print(f"{'Hz':>6} {'stamps':>7} {'reader':>10} {'burn':>4} {'rows':>7} {'valid %':>8} "
          f"{'of run':>7} "
          f"{'stale':>6} {'ambig':>6} {'lost':>5} {'rec':>5} {'us/frame':>8} {'frames':>8} "
          f"{'off-fit':>7} {'late':>5} {'runq':>5} {'load':>5}")
    for n_burn in [int(x) for x in args.slcan_burners.split(",") if x.strip()]:
        for rate in rates:
            for stamps in [x.strip() for x in args.slcan_stamps.split(",") if x.strip()]:
                for reader in [x.strip() for x in args.slcan_readers.split(",") if x.strip()]:
                    opts = {"device_stamps": stamps == "on", "fast_reader": reader == "fast"}
                    log_to = (None if args.sim_log is None else Path(args.sim_log)
                              / f"serve-slcan-{rate:g}-{stamps}-{reader}-{n_burn}.log")
                    with burners(n_burn):
                        load = os.getloadavg()[0]
                        try:
                            with sim_server(args.config, rate, tmp, rt_priority=sim_prio,
                                            log_path=log_to) as where:
                                r = run_rate(cfg, rate, args.seconds, tmp, slcan_url=where,
                                             slcan_options=opts)
                        except Exception as exc:  # before the run (bring-up): say so, go on
                            print(f"{rate:>6g} {stamps:>7} {reader:>10} {n_burn:>4}  did not "
                                  f"start: {type(exc).__name__}: {exc}", flush=True)
                            continue
                    frames = max(r["frames"], 1.0)
                    per_frame = r["rec_cpu"] * r["wall"] / frames * 1e6
                    print(f"{rate:>6g} {r['mode'] if stamps == 'on' else 'off':>7} "
                          f"{reader:>10} {n_burn:>4} {r['valid_rows']:>7.0f} "
                          f"{100 * r['valid_rows'] / r['n_cycles']:>8.2f} "
                          f"{100 * r['valid_rows'] / max(r['handed'], 1.0):>7.2f} "
                          f"{r['stale']:>6.0f} "
                          f"{r['ambiguous']:>6.0f} {r['lost']:>5.0f} "
                          f"{100 * r['rec_cpu']:>4.0f}% {per_frame:>8.1f} {r['frames']:>8.0f} "
                          f"{r['off_fit']:>7.0f} {r['late_wire']:>5.0f} {r['runq']:>5.2f} "
                          f"{load:>5.2f}" + (f"  ({r['error']})" if r["error"] else ""),
                          flush=True)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=60.0, help="run length per rate (s)")
    p.add_argument("--rates", default="200,350,500,750,1000", help="comma-separated Hz")
    p.add_argument("--config", default=None, help="cell TOML (default fixtures/rh06)")
    p.add_argument("--bus-load-only", action="store_true")
    p.add_argument("--no-baseline", action="store_true",
                   help="skip the empty-loop baseline at each rate")
    p.add_argument("--link-rates", default="200,500",
                   help="comma-separated Hz to run with the simulated cell in its own process "
                        "('' for none)")
    p.add_argument("--slcan-rates", default="200",
                   help="comma-separated Hz to run over slcan on loopback too ('' for none)")
    p.add_argument("--slcan-stamps", default="on,off",
                   help="slcan rows with the adapter's Z1 time stamps asked for (on), not (off)")
    p.add_argument("--slcan-readers", default="fast",
                   help="slcan rows with dynid's reader (fast) and/or python-can's own "
                        "(python-can: the issue's 'before')")
    p.add_argument("--slcan-burners", default="0,2",
                   help="slcan rows beside this many CPU burners at nice 10 (comma-separated)")
    p.add_argument("--no-virtual", action="store_true",
                   help="skip the in-process (virtual) rows")
    p.add_argument("--no-link-check", action="store_true",
                   help="do not stop a run whose frames have not left the host a period "
                        "after they were written (DriveCell.CHECK_LINK off: setpoint_late)")
    p.add_argument("--nice", type=int, default=0,
                   help="change the process's nice value by this first (negative: privileged)")
    p.add_argument("--sync-producer", choices=("loop", "bus"), default="loop",
                   help="who sends the SYNC: the master's loop (default) or python-can's "
                        "periodic sender, the loop locked to its echo (virtual rows only: "
                        "slcan and simlink cannot echo)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="PRIO",
                   help="SCHED_FIFO priority of the SYNC loop, as cell.rt_priority on a cell PC "
                        "(default: the config's)")
    p.add_argument("--cpu-latency-us", type=int, default=None, metavar="US",
                   help="the most a CPU may take to wake during a run, as cell.cpu_latency_us "
                        "(0: CPUs poll instead of sleeping; default: the config's)")
    p.add_argument("--explain", action="store_true",
                   help="after each row, one line per own loss with the nearest probe stall, "
                        "slow work and simulator late send")
    p.add_argument("--sim-log", default=None, metavar="DIR",
                   help="append the simulated cell processes' logs (link, slcan) to files "
                        "in DIR (default: dropped)")
    p.add_argument("--sim-rt-priority", type=int, default=None, metavar="PRIO",
                   help="SCHED_FIFO priority of the simulated cell's process (link, slcan; "
                        "default: 5 below the recorder's where it has one, else unchanged)")
    args = p.parse_args(argv)
    if args.no_link_check:
        from drivers.cell.drive_cell import DriveCell

        DriveCell.CHECK_LINK = False
    rates = [float(r) for r in args.rates.split(",") if r.strip()]
    logging.basicConfig(level=logging.ERROR)  # the cell's "quick-stopped" at each end
    cfg = load_config(args.config, env={}, overrides={"cell.rt_priority": args.rt_priority,
                                                      "cell.cpu_latency_us": args.cpu_latency_us})
    print_bus_load(len(cfg.joints), cfg.heartbeat_period_ms, rates)
    if args.bus_load_only:
        return 0
    if args.nice:
        try:
            print(f"\nnice value now {os.nice(args.nice)}")
        except OSError as exc:
            print(f"\ncannot change the nice value by {args.nice}: {exc.strerror}")
    if not args.no_baseline:
        print(f"\nbaseline: an empty Python loop on absolute deadlines, {args.seconds:g} s per "
              "rate, nothing else in the process (missed: wake-ups a whole period late)")
        print(f"{'rate Hz':>8} {'missed':>7} {'late p50 us':>12} {'p99 us':>8} {'max us':>8}")
        for rate in rates:
            b = bare_loop(rate, args.seconds)
            print(f"{rate:>8g} {b['missed']:>7.0f} {b['p50_us']:>12.0f} {b['p99_us']:>8.0f} "
                  f"{b['max_us']:>8.0f}")
    print(f"\nSYNC produced by the {args.sync_producer}"
          + (" (python-can's periodic sender; held: SYNCs at which a drive held the previous "
             "setpoint)" if args.sync_producer == "bus" else ""))
    print(f"simulated cell, {len(cfg.joints)} drives, {args.seconds:g} s per rate; bus "
          "'virtual': the drives in this process; 'link': in their own process (daq sim serve "
          "--link), the recorder alone in this one; 'slcan': in their own process behind slcan")
    print("CPU: whole process (master + simulated drives + journal) / wall time; rec: the "
          "recorder alone (all but the simulated drives' threads); loop: the SYNC master "
          "thread alone")
    print("runq: s per s the process's threads waited for a CPU (taken by other processes); "
          "load: 1-min load average before the run")
    print("lost: SYNC slots skipped; invalid: cycles where a TPDO missed its deadline "
          "(an answer missing half a period after the next SYNC); jitter: |SYNC period - 1/rate|")
    print("probe: slots missed by one probe per CPU (an empty loop at the same rate, pinned, at "
          "real-time priority above the recorder's), i.e. stalls of that CPU; sim: invalid rows "
          "lacking a joint whose answer the simulator (link only) sent a period or more after "
          f"its stamp, stamped within {PROBE_WINDOW_S * 1e3:g} ms before the row; at "
          "stall: the other skips + invalid rows within "
          f"{PROBE_WINDOW_S * 1e3:g} ms of a probe wake-up late by half a period; at slow: the "
          f"others within {PROBE_WINDOW_S * 1e3:g} ms of a probe's fixed work taking "
          f"{PROBE_SLOW_FACTOR:g}x its median (a CPU slowed, not stopped); own: the rest, the "
          "recorder's own losses (how many of them skipped slots; the rest invalid rows)")
    print("stale: invalid rows holding an answer that could belong to two SYNCs; ambig: "
          "such answers (used in neither)")
    print(f"{'bus':>7} {'Hz':>6} {'received':>9} {'lost':>6} {'invalid':>8} {'stale':>6} "
          f"{'ambig':>6} {'jit p50 us':>11} "
          f"{'p99 us':>8} {'max us':>8} {'CPU':>6} {'rec':>5} {'loop':>5} {'runq':>5} "
          f"{'load':>5} {'probe':>9} {'sim':>5} {'at stall':>8} {'at slow':>7} {'own':>5}")
    sim_prio = args.sim_rt_priority
    if sim_prio is None:
        sim_prio = max(cfg.rt_priority - 5, 1) if cfg.rt_priority else 0
    if sim_prio:
        print(f"simulated cell processes (link, slcan) at SCHED_FIFO {sim_prio}")
    print("CPU latency request during each run: "
          + ("none" if cfg.cpu_latency_us is None else f"{cfg.cpu_latency_us} us"))
    best = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for rate in [] if args.no_virtual else rates:
            load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
            r = probed_run(cfg, rate, args.seconds, Path(tmp), sync_producer=args.sync_producer)
            print_row("virtual", rate, r, load, args.explain)
            if r["lost"] == 0 and r["invalid"] == 0 and not r["error"]:
                best = max(best, rate)
        for rate in [float(x) for x in args.link_rates.split(",") if x.strip()]:
            if args.sync_producer == "bus":
                break  # simlink cannot echo the master's frames: refused
            load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
            log_to = (None if args.sim_log is None
                      else Path(args.sim_log) / f"serve-link-{rate:g}.log")
            with sim_server(args.config, rate, Path(tmp), link=True,
                            rt_priority=sim_prio, log_path=log_to) as where:
                r = probed_run(cfg, rate, args.seconds, Path(tmp), link=where)
            print_row("link", rate, r, load, args.explain)
        if args.sync_producer != "bus":  # slcan cannot echo the master's frames: refused
            slcan_rows(args, cfg, Path(tmp), sim_prio)
    print(f"\nhighest rate with zero lost cycles for {args.seconds:g} s: "
          f"{best:g} Hz" if best else "\nno rate was sustained without lost cycles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
