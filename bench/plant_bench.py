"""plant bench: the simulated cell's SYNC handler time with the physical plant, and TPDO silences.

Run: ``.venv/bin/python bench/plant_bench.py [--seconds 20] [--link-seconds 600]``.
Prints; asserts nothing.

1. ``in-process``: a :class:`drivers.sim.cell.SimCell` (six drives, the RH06 plant of
   the fixture cell, preset ``ideal`` then ``realistic``) on a private ``virtual``
   channel, a raw python-can master in this process sending six RPDOs and a SYNC at
   ``--rate`` on absolute deadlines for ``--seconds``; printed: the handler's time per
   SYNC (p50 / p99 / max, from :meth:`SimCell.handler_times`: lock wait, six setpoints,
   the plant's substeps, six TPDOs), its share of the period, the longest garbage
   collection in the process (``gc.callbacks``) and the cycles whose six TPDOs had not
   all arrived when the next was due. Each row quiet, then beside two burners
   (``nice -n 10`` processes spinning an empty loop, started and stopped here).
2. ``link``: ``daq sim serve --link`` in a child process (beside two burners), the same
   raw master over a :mod:`drivers.bus.simlink` for ``--link-seconds``; printed:
   the number of 10-cycle TPDO silences (a drive without a TPDO for 10 consecutive
   cycles, what stops a recording with "sent no TPDO for 10 cycles"), the longest
   silence, and the child's own handler figures (its closing log line: of the handlers
   slower than 10 ms, how much was lock wait, CPU, and time off the CPU).
   ``--sim-rt-priority PRIO`` runs that child under SCHED_FIFO.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import re
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daq.config import load_config  # noqa: E402
from daq.sim_serve import make_sim_cell  # noqa: E402
from drivers.bus import open_bus  # noqa: E402
from drivers.sim.bench import _sdo_write  # noqa: E402
from drivers.sim.statemachine import CSP  # noqa: E402
from drivers.spec import BusSpec  # noqa: E402

SILENCE_CYCLES = 10


@contextlib.contextmanager
def burners(n: int) -> Iterator[list[int]]:
    """``n`` ``nice -n 10`` processes spinning; stopped by their pids on exit."""
    procs = [subprocess.Popen(["nice", "-n", "10", sys.executable, "-c", "while True: pass"])
             for _ in range(n)]
    try:
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            p.wait()


class GcWatch:
    """The longest garbage collection while installed (s)."""

    def __init__(self) -> None:
        self.longest = 0.0
        self.count = 0
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.count += 1
            self.longest = max(self.longest, time.perf_counter() - self._t0)


def _bring_up(bus: can.BusABC, node_ids: list[int], rate: float) -> None:
    for nid in node_ids:
        _sdo_write(bus, nid, 0x6060, CSP, 1)
        _sdo_write(bus, nid, 0x1006, round(1e6 / rate), 4)
        _sdo_write(bus, nid, 0x6072, 3000, 2)
        for cw in (0x06, 0x07, 0x0F):
            _sdo_write(bus, nid, 0x6040, cw, 2)
        bus.send(can.Message(arbitration_id=0, is_extended_id=False, data=bytes([1, nid])))


def drive_master(bus: can.BusABC, targets: list[int], rate: float,
                 seconds: float) -> dict[str, Any]:
    """Six RPDOs (hold ``targets``) + SYNC per cycle on absolute deadlines; per-drive TPDO
    silences (consecutive cycles without one). A cycle whose SYNC this master sent more
    than half a period late is the master's loss, not the simulator's: counted apart
    (``master_late``) and neither ending nor lengthening a silence."""
    ids = [0x181 + i for i in range(len(targets))]
    n = round(rate * seconds)
    late = 0
    run = dict.fromkeys(ids, 0)
    longest = 0
    silences = 0
    pace = threading.Event()
    master_late = 0
    t0 = time.perf_counter()
    for k in range(n):
        due = t0 + (k + 1) / rate
        own = time.perf_counter() - (due - 1.0 / rate) > 0.5 / rate
        master_late += own
        for i, c in enumerate(targets):
            bus.send(can.Message(arbitration_id=0x201 + i, is_extended_id=False,
                                 data=struct.pack("<iH", c, 0x0F)))
        bus.send(can.Message(arbitration_id=0x80, is_extended_id=False, data=b""))
        seen: set[int] = set()
        while len(seen) < len(ids):
            r = bus.recv(max(0.0, due - time.perf_counter()))
            if r is None:
                break
            if r.arbitration_id in run:
                seen.add(r.arbitration_id)
        late += len(seen) < len(ids)
        for cob in ids if not own else ():
            if cob in seen:
                run[cob] = 0
            else:
                run[cob] += 1
                longest = max(longest, run[cob])
                silences += run[cob] == SILENCE_CYCLES
        rest = due - time.perf_counter()
        if rest > 0:
            pace.wait(rest)  # the master's cycle clock
    return {"cycles": n, "late": late, "silences": silences, "longest": longest,
            "master_late": master_late}


def in_process(cfg: Any, preset: str, rate: float, seconds: float) -> dict[str, Any]:
    import dataclasses

    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, preset=preset))
    channel = f"plantbench-{uuid.uuid4().hex[:8]}"
    watch = GcWatch()
    gc.callbacks.append(watch)
    try:
        with (make_sim_cell(cfg, BusSpec("virtual", channel)) as cell,
              can.Bus(interface="virtual", channel=channel) as bus):
            _bring_up(bus, [j.node_id for j in cfg.joints], rate)
            targets = [d.position_counts for d in cell.drives]
            gc.freeze()  # as a recorder's SYNC loop does (drivers.realtime)
            m = drive_master(bus, targets, rate, seconds)
            h = cell.handler_times()[-m["cycles"]:]
    finally:
        gc.unfreeze()
        gc.callbacks.remove(watch)
    wall = h[:, 0]
    slow = wall > 0.010
    off = np.maximum(wall - h[:, 1] - h[:, 2], 0.0)
    m.update(p50=np.percentile(wall, 50), p99=np.percentile(wall, 99), max=wall.max(),
             gc_max=watch.longest, gc_n=watch.count, slow=int(slow.sum()),
             slow_lock=h[slow, 1].sum(), slow_cpu=h[slow, 2].sum(), slow_off=off[slow].sum())
    return m


def link(cfg_path: str | None, preset: str, rate: float, seconds: float,
         tmp: Path, rt_priority: int = 0) -> dict[str, Any]:
    ready = tmp / "port"
    log = tmp / "serve.log"
    cmd = [str(Path(sys.executable).parent / "daq"), "sim", "serve", "--link", "--rate",
           f"{rate:g}", "--sim-preset", preset, "--ready-file", str(ready)]
    if cfg_path:
        cmd += ["--config", cfg_path]
    def realtime() -> None:  # in the child, before exec: its threads inherit the policy
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))

    with log.open("wb") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err,
                                preexec_fn=realtime if rt_priority else None)
    try:
        deadline = time.monotonic() + 60.0
        pace = threading.Event()
        while not ready.exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"daq sim serve did not start (exit {proc.poll()})")
            pace.wait(0.05)
        port = int(ready.read_text())
        bus = open_bus(BusSpec("simlink", f"127.0.0.1:{port}"))
        try:
            node_ids = [j.node_id for j in load_config(cfg_path, env={}).joints]
            _bring_up(bus, node_ids, rate)
            # the drives' positions, from a first SYNC's TPDOs
            bus.send(can.Message(arbitration_id=0x80, is_extended_id=False, data=b""))
            got: dict[int, int] = {}
            end = time.monotonic() + 2.0
            while len(got) < len(node_ids) and time.monotonic() < end:
                r = bus.recv(0.1)
                if r is not None and 0x181 <= r.arbitration_id < 0x181 + len(node_ids):
                    got[r.arbitration_id - 0x181] = struct.unpack("<i", bytes(r.data[:4]))[0]
            targets = [got.get(i, 0) for i in range(len(node_ids))]
            m = drive_master(bus, targets, rate, seconds)
        finally:
            bus.shutdown()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    text = log.read_text(errors="replace")
    found = re.search(r"simulated cell: \d+ SYNCs served, (.*)", text)
    m["child"] = found[1] if found else "no figures (see the child's log)"
    return m


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rate", type=float, default=500.0, help="SYNC rate (Hz)")
    p.add_argument("--seconds", type=float, default=20.0, help="each in-process row (s)")
    p.add_argument("--link-seconds", type=float, default=600.0,
                   help="the link run beside two burners (s; 0: none)")
    p.add_argument("--presets", default="ideal,realistic")
    p.add_argument("--config", default=None, help="cell TOML (default fixtures/rh06)")
    p.add_argument("--sim-rt-priority", type=int, default=0, metavar="PRIO",
                   help="run the link child under SCHED_FIFO at PRIO, as hardware drives are "
                        "never preempted by the PC's processes (0: unchanged)")
    p.add_argument("--no-in-process", action="store_true", help="only the link run")
    args = p.parse_args(argv)
    cfg = load_config(args.config, env={})
    presets = [s for s in args.presets.split(",") if s]
    period_us = 1e6 / args.rate
    print(f"SYNC handler of the simulated cell at {args.rate:g} Hz ({period_us:.0f} us period), "
          f"{len(cfg.joints)} drives, plant at {cfg.sim.plant_rate_hz:g} Hz, "
          f"{args.seconds:g} s per row; cpus {os.cpu_count()}")
    print(f"{'preset':>10} {'load':>10} {'p50 us':>8} {'p99 us':>8} {'max us':>8} "
          f"{'p50 %':>6} {'late':>6} {'silences':>8} {'gc max ms':>9}  "
          "handlers > 10 ms: count, lock / cpu / off-cpu ms")
    for preset in presets if not args.no_in_process else []:
        for n_burn in (0, 2):
            with burners(n_burn) if n_burn else contextlib.nullcontext():
                r = in_process(cfg, preset, args.rate, args.seconds)
            print(f"{preset:>10} {('2 burners' if n_burn else 'quiet'):>10} "
                  f"{r['p50'] * 1e6:>8.0f} {r['p99'] * 1e6:>8.0f} {r['max'] * 1e6:>8.0f} "
                  f"{100 * r['p50'] * args.rate:>5.1f}% {r['late']:>6} {r['silences']:>8} "
                  f"{r['gc_max'] * 1e3:>9.2f}  {r['slow']:>4} {r['slow_lock'] * 1e3:.0f} / "
                  f"{r['slow_cpu'] * 1e3:.0f} / {r['slow_off'] * 1e3:.0f}")
    if args.link_seconds > 0:
        rt = f", SCHED_FIFO {args.sim_rt_priority}" if args.sim_rt_priority else ""
        print(f"\ndaq sim serve --link in its own process{rt}, two nice-10 burners, "
              f"{args.link_seconds:g} s at {args.rate:g} Hz")
        for preset in presets[-1:]:
            with tempfile.TemporaryDirectory() as d, burners(2):
                r = link(args.config, preset, args.rate, args.link_seconds, Path(d),
                         args.sim_rt_priority)
            print(f"{preset}: {r['cycles']} cycles, {r['late']} late ({r['master_late']} "
                  "of them the master's own, sent half a period late), "
                  f"{r['silences']} silences of {SILENCE_CYCLES} cycles (longest "
                  f"{r['longest']} cycles)\n  the child's SYNC handler: {r['child']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
