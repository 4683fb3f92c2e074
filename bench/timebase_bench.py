"""Cost of the time-base check and repair (printed, never asserted).

Run: ``.venv/bin/python bench/timebase_bench.py [--samples 100000] [--repeat 3]``

Writes a 500 Hz six-joint session of ``--samples`` rows (±15 % stamp jitter around
the grid), with and without a ``cycle`` column, streams it with
:func:`ident.session.stream.open_session` and times
:func:`ident.session.scan.scan_session` (its three passes) and one streamed pass of the
repaired times (what every later preprocessing pass pays on top), per 100k samples.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ident.model.robot import load_robot  # noqa: E402
from ident.prep.preprocess import nominal_period  # noqa: E402
from ident.session.files import write_session  # noqa: E402
from ident.session.scan import scan_session  # noqa: E402
from ident.session.stream import open_session  # noqa: E402

RATE = 500.0


def _session(path: Path, n: int, cycle: bool) -> None:
    """Smooth motion (no dynamics needed: the scan reads q, tau and times)."""
    rng = np.random.default_rng(0)
    robot = load_robot()
    k = np.arange(n)
    ts = k / RATE
    mid = (np.asarray(robot.q_min) + np.asarray(robot.q_max)) / 2
    cols: dict[str, np.ndarray] = {
        "t": ts + rng.uniform(-0.15, 0.15, n) / RATE,
    }
    cols["t"] -= cols["t"][0]
    for j in range(robot.n):
        cols[f"q{j + 1}"] = mid[j] + 0.3 * np.sin(2 * np.pi * 0.1 * (j + 1) * ts)
    for j in range(robot.n):
        cols[f"tau{j + 1}"] = 10 * np.cos(2 * np.pi * 0.1 * (j + 1) * ts)
    if cycle:
        cols["cycle"] = k
    meta = {"format": "dynid.session/1", "joints": [{"name": nm} for nm in robot.joint_names],
            "rate_hz": RATE}
    write_session(path, pd.DataFrame(cols), meta)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    robot = load_robot()
    per = 100_000 / args.samples
    with tempfile.TemporaryDirectory() as tmp:
        for cycle in (False, True):
            path = Path(tmp) / f"s{cycle}.parquet"
            _session(path, args.samples, cycle)
            src = open_session(path, robot)
            period = nominal_period(src)
            best, stream = np.inf, np.inf
            scan = None
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                scan = scan_session(src, period, 3.5, 0.01)
                best = min(best, time.perf_counter() - t0)
                t0 = time.perf_counter()
                for _b in scan.source.batches(data=False):
                    pass
                t1 = time.perf_counter()
                for _b in src.batches(data=False):
                    pass
                stream = min(stream, (t1 - t0) - (time.perf_counter() - t1))
            assert scan is not None
            tb = scan.time_base
            print(f"time base {'cycle' if cycle else 'stamps'}: {args.samples} samples, "
                  f"method {tb['method']}, scan {best * per:.3f} s per 100k samples, "
                  f"repaired times cost {max(stream, 0.0) * per * 1e3:.1f} ms per 100k per "
                  f"pass; jitter p99 {tb['jitter_before']['p99_pct']:.3g} % -> "
                  f"{tb['jitter_after']['p99_pct']:.3g} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
