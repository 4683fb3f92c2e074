"""Wall time and peak memory of ``ident run`` for 1, 5 and 10 minutes of data at 500 Hz.

Usage::

    .venv/bin/python bench/ident_run_bench.py [--minutes 1 5 10] [--rate 500] [--plots]

Each session is simulated (pinocchio ``rnea`` plus rotor and friction terms, a
fifth-order Fourier trajectory, 1 % torque noise), then ``ident run`` (OLS, WLS,
WLS-GA with the paper's GA settings) runs in a fresh Python process that reports
its own wall time and peak resident memory (``VmHWM`` of ``/proc/self/status``;
not ``resource.getrusage``'s ``ru_maxrss``, into which Linux carries the forking
parent's peak: this parent has just simulated the session, so the old figures grew
with the session length by themselves). Targets: memory that does not grow with the
session length (the file is validated, then preprocessed, regressed and accumulated
block by block, one Parquet row group at a time: no ``(N, n)`` array of the session
is held), 10 minutes under 30 s. The last line prints the spread of peak memory.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import json, sys, time
t0 = time.perf_counter()
from ident.cli import main
code = main(sys.argv[1:])
wall = time.perf_counter() - t0
# VmHWM is this process's own high-water mark; ru_maxrss is not: Linux folds the
# forking parent's peak (the bench, which just simulated the session) into it at exec
hwm_kb = next(int(line.split()[1]) for line in open("/proc/self/status")
              if line.startswith("VmHWM:"))
print(json.dumps({"code": code, "wall_s": wall, "max_rss_mb": hwm_kb / 1024}))
"""


def _make_session(path: Path, minutes: float, rate: float) -> float:
    sys.path.insert(0, str(ROOT))
    from tests.ident import simdata

    t0 = time.perf_counter()
    sim = simdata.sim_robot()
    simdata.write(path, sim, 1, duration=60.0 * minutes, rate_hz=rate, noise=0.01)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[1.0, 5.0, 10.0])
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--plots", action="store_true", help="also draw the figures")
    args = ap.parse_args()
    print(f"ident run bench: {args.rate:g} Hz, OLS + WLS + WLS-GA (60 x 120), one process each")
    print(f"{'minutes':>7}  {'samples':>8}  {'wall s':>7}  {'peak RSS MB':>11}  {'gen s':>6}")
    peaks: list[float] = []
    with tempfile.TemporaryDirectory(prefix="ident_bench_") as tmp:
        for minutes in args.minutes:
            session = Path(tmp) / f"s{minutes:g}.parquet"
            gen = _make_session(session, minutes, args.rate)
            cmd = [sys.executable, "-c", CHILD, "run", str(session), "--out",
                   str(Path(tmp) / f"out{minutes:g}"), "--quiet"]
            if not args.plots:
                cmd.append("--no-plots")
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
            if proc.returncode != 0 or not proc.stdout.strip():
                print(f"{minutes:7g}  failed: {proc.stderr.strip()[-300:]}")
                continue
            rep = json.loads(proc.stdout.strip().splitlines()[-1])
            samples = round(minutes * 60 * args.rate)
            print(f"{minutes:7g}  {samples:8d}  {rep['wall_s']:7.2f}  {rep['max_rss_mb']:11.1f}"
                  f"  {gen:6.1f}")
            peaks.append(float(rep["max_rss_mb"]))
    if len(peaks) > 1:
        print(f"peak RSS spread over the sizes: {max(peaks) - min(peaks):.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
