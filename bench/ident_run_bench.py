"""Wall time and peak memory of ``ident run`` for 1, 5 and 10 minutes of data at 500 Hz.

Usage::

    .venv/bin/python bench/ident_run_bench.py [--minutes 1 5 10] [--rate 500] [--plots]
        [--fixed threshold]

Per size it runs ``ident run`` with a fixed friction model (``--fixed``, default
``threshold``, the former default) and with the default ``--friction auto``,
``--repeat`` times each (alternating; the least CPU time of each counts), and prints
both CPU times (wall time beside: on the shared cell PC wall time says more about the
neighbours), their ratio (target: auto at most 1.3x the fixed run) and each against the
bare pinocchio regressor over the same samples (``computeJointTorqueRegressor`` in a
loop, nothing else; target: toward 3x).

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
t0, c0 = time.perf_counter(), time.process_time()
from ident.cli import main
code = main(sys.argv[1:])
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
# VmHWM is this process's own high-water mark; ru_maxrss is not: Linux folds the
# forking parent's peak (the bench, which just simulated the session) into it at exec
hwm_kb = next(int(line.split()[1]) for line in open("/proc/self/status")
              if line.startswith("VmHWM:"))
print(json.dumps({"code": code, "wall_s": wall, "cpu_s": cpu, "max_rss_mb": hwm_kb / 1024}))
"""


def _make_session(path: Path, minutes: float, rate: float) -> float:
    sys.path.insert(0, str(ROOT))
    from tests.ident import simdata

    t0 = time.perf_counter()
    sim = simdata.sim_robot()
    simdata.write(path, sim, 1, duration=60.0 * minutes, rate_hz=rate, noise=0.01)
    return time.perf_counter() - t0


def _bare_regressor_s(samples: int) -> float:
    """Seconds of pinocchio's joint torque regressor alone over ``samples`` states."""
    import numpy as np
    import pinocchio as pin

    sys.path.insert(0, str(ROOT))
    from tests.ident import simdata

    sim = simdata.sim_robot()
    rng = np.random.default_rng(0)
    q, dq, ddq = (rng.uniform(-1, 1, size=(samples, sim.n)) for _ in range(3))
    data = sim.model.createData()
    reg = pin.computeJointTorqueRegressor
    t0 = time.process_time()
    for k in range(samples):
        reg(sim.model, data, q[k], dq[k], ddq[k])
    return time.process_time() - t0


def _child(session: Path, out: Path, plots: bool, friction: str | None) -> dict | None:
    cmd = [sys.executable, "-c", CHILD, "run", str(session), "--out", str(out), "--quiet"]
    if friction:
        cmd += ["--friction", friction]
    if not plots:
        cmd.append("--no-plots")
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
    if proc.returncode != 0 or not proc.stdout.strip():
        print(f"  failed ({friction or 'auto'}): {proc.stderr.strip()[-300:]}")
        return None
    rep: dict = json.loads(proc.stdout.strip().splitlines()[-1])
    return rep


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[1.0, 5.0, 10.0])
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--plots", action="store_true", help="also draw the figures")
    ap.add_argument("--fixed", default="threshold",
                    help="the fixed friction model to compare auto with")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs of each, alternating; the least CPU time counts (a shared "
                         "machine only ever adds time)")
    args = ap.parse_args()
    print(f"ident run bench: {args.rate:g} Hz, OLS + WLS + WLS-GA (60 x 120), one process each")
    print("times are CPU seconds of each process (the cell PC is shared: wall time in "
          "parentheses)")
    print(f"{'minutes':>7}  {'samples':>8}  {'fixed s':>14}  {'auto s':>14}  {'auto/fixed':>10}"
          f"  {'bare s':>6}  {'fixed/bare':>10}  {'auto/bare':>9}  {'peak MB':>8}  {'gen s':>6}")
    peaks: list[float] = []
    with tempfile.TemporaryDirectory(prefix="ident_bench_") as tmp:
        for minutes in args.minutes:
            session = Path(tmp) / f"s{minutes:g}.parquet"
            gen = _make_session(session, minutes, args.rate)
            samples = round(minutes * 60 * args.rate)
            fixed = auto = None
            for i in range(max(1, args.repeat)):  # alternating: a busy spell hits both
                f = _child(session, Path(tmp) / f"fixed{minutes:g}_{i}", args.plots, args.fixed)
                a = _child(session, Path(tmp) / f"auto{minutes:g}_{i}", args.plots, None)
                if f is not None and (fixed is None or f["cpu_s"] < fixed["cpu_s"]):
                    fixed = f
                if a is not None and (auto is None or a["cpu_s"] < auto["cpu_s"]):
                    auto = a
            if fixed is None or auto is None:
                continue
            bare = min(_bare_regressor_s(samples) for _ in range(max(1, args.repeat)))
            fw, aw = fixed["cpu_s"], auto["cpu_s"]
            peak = max(fixed["max_rss_mb"], auto["max_rss_mb"])
            print(f"{minutes:7g}  {samples:8d}  {fw:6.2f} ({fixed['wall_s']:5.1f})"
                  f"  {aw:6.2f} ({auto['wall_s']:5.1f})  {aw / fw:10.2f}"
                  f"  {bare:6.2f}  {fw / bare:10.2f}  {aw / bare:9.2f}  {peak:8.1f}  {gen:6.1f}")
            peaks.append(float(peak))
    if len(peaks) > 1:
        print(f"peak RSS spread over the sizes: {max(peaks) - min(peaks):.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
