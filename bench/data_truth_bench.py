"""Data-truth bench: does a disturbed recording identify as well as a quiet one?

Run: ``.venv/bin/python bench/data_truth_bench.py [--periods 1] [--stall ...]``
(takes a few minutes: three recordings of ``fourier5`` on the simulated cell and one
``ident run --methods wls`` each). Prints; asserts nothing.

Recordings (``daq record --sim --traj fourier5``, each in a subprocess, as a user runs it):

* ``quiet``: nothing else started by this bench;
* ``loaded``: two CPU-burning background processes at ``nice 10`` run for the whole
  recording (this bench starts them and always stops them, also on Ctrl-C or an error);
* ``stalled``: the master's SYNC loop sleeps (``--inject master_stall:...``).

For each it prints the session's timing block (``t_source``, skipped SYNC slots, stamp
jitter, stale rows) and ``ident run`` training RMS per joint, then the ratio of each
disturbed run's RMS to the quiet one's per joint (goal: <= 1.2 on every joint).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
GOAL = 1.2

_BURN = "while True: pass"


@contextlib.contextmanager
def burners(count: int, nice: int) -> Iterator[list[subprocess.Popen[bytes]]]:
    """``count`` CPU-burning child processes at ``nice``; killed (by pid) on the way out."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for _ in range(count):
            procs.append(subprocess.Popen(
                [sys.executable, "-c", _BURN],
                preexec_fn=lambda: os.nice(nice),
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def record(out: Path, periods: int, inject: list[str]) -> None:
    cmd = [str(BIN / "daq"), "record", "--sim", "--traj", "fourier5", "--periods",
           str(periods), "--out", str(out), "--no-progress"]
    for fault in inject:
        cmd += ["--inject", fault]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"daq record failed ({done.returncode}): {done.stderr.strip()}")


def identify(session: Path, out: Path) -> list[float]:
    cmd = [str(BIN / "ident"), "run", str(session), "--methods", "wls", "--no-plots",
           "--quiet", "--phase", "trajectory", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"ident run failed ({done.returncode}): {done.stderr.strip()}")
    result = json.loads((out / "result.json").read_text())
    return [float(x) for x in result["methods"]["wls"]["train_rms"]]


def timing(session: Path) -> dict[str, object]:
    import pyarrow.parquet as pq

    meta = json.loads(pq.read_schema(session).metadata[b"dynid"])
    return dict(meta.get("timing") or {"t_source": meta.get("t_source", "?")})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=1, help="fourier5 periods per recording")
    ap.add_argument("--stall", default="master_stall:at=400:every=400:ms=50",
                    help="the injected master stall (default: 50 ms every 400 cycles)")
    ap.add_argument("--burners", type=int, default=2, help="background CPU burners")
    ap.add_argument("--nice", type=int, default=10, help="their nice value")
    args = ap.parse_args()
    rms: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="dynid-truth-") as tmp:
        d = Path(tmp)
        runs = [("quiet", [], 0), ("loaded", [], args.burners), ("stalled", [args.stall], 0)]
        for name, inject, n_burn in runs:
            session = d / f"{name}.parquet"
            with burners(n_burn, args.nice):
                record(session, args.periods, inject)
            rms[name] = identify(session, d / f"ident_{name}")
            tb = timing(session)
            jit = tb.get("stamp_jitter_s") or {}
            print(f"{name:8s} t_source={tb.get('t_source')} "
                  f"skipped_sync_slots={tb.get('skipped_sync_slots')} "
                  f"stale_rows={tb.get('stale_rows')} "
                  f"jitter p50/p99/max={jit.get('p50', 0):.2e}/{jit.get('p99', 0):.2e}/"
                  f"{jit.get('max', 0):.2e} s", flush=True)
            print(f"{'':8s} train RMS (N·m): " + " ".join(f"{x:7.3f}" for x in rms[name]),
                  flush=True)
    quiet = rms["quiet"]
    worst = 0.0
    for name in ("loaded", "stalled"):
        ratios = [b / a if a > 0 else float("inf") for a, b in zip(quiet, rms[name], strict=True)]
        worst = max(worst, *ratios)
        print(f"{name:8s} / quiet:    " + " ".join(f"{r:7.3f}" for r in ratios))
    print(f"worst ratio {worst:.3f} (goal <= {GOAL}): {'met' if worst <= GOAL else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
