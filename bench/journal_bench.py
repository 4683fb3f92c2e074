"""How far the journal writer falls behind a SYNC loop's cycles (printed, never asserted).

Run: ``.venv/bin/python bench/journal_bench.py [--rate 1000] [--cycles 3000] [--repeat 3]``

Appends ``--cycles`` six-joint cycles to a :class:`daq.journal.JournalWriter` at
``--rate`` Hz (a busy-wait for each slot, as a SYNC loop's producer would) and samples
the backlog (cycles appended but not yet written) every 0.1 s. Prints the largest
backlog in cycles and in seconds, per repeat. A writer that keeps up holds at most about
two batches (:attr:`JournalWriter.BATCH_SECONDS` each); the tests check the behaviour
that makes it so (``append`` never waits, a bounded wait per batch), this script the
figure on the machine it runs on.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daq.journal import JournalWriter  # noqa: E402
from tests.daq.helpers import fake_samples  # noqa: E402


def run(rate: float, cycles: int) -> tuple[int, float]:
    """Largest backlog (cycles) and the whole run's wall time (s)."""
    samples = fake_samples(cycles)
    every = max(1, round(rate * 0.1))
    backlog: list[int] = []
    with tempfile.TemporaryDirectory() as tmp:
        with JournalWriter(Path(tmp) / "b.journal.arrows", 6, rate) as w:
            t0 = time.perf_counter()
            for k, s in enumerate(samples):
                while time.perf_counter() < t0 + k / rate:
                    pass
                w.append(s)
                if k % every == every - 1:
                    backlog.append(k + 1 - w.rows_written)
        wall = time.perf_counter() - t0
    return max(backlog), wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1000.0, help="cycles per second")
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    batch = max(1, round(a.rate * JournalWriter.BATCH_SECONDS))
    print(f"journal writer at {a.rate:g} Hz, {a.cycles} cycles, batches of {batch} rows")
    worst = []
    for r in range(a.repeat):
        most, wall = run(a.rate, a.cycles)
        worst.append(most)
        print(f"  run {r + 1}: largest backlog {most} cycles ({most / a.rate * 1e3:.0f} ms), "
              f"run {wall:.2f} s")
    print(f"largest backlog over {a.repeat} runs: {max(worst)} cycles "
          f"({max(worst) / a.rate * 1e3:.0f} ms; median {int(np.median(worst))})")


if __name__ == "__main__":
    main()
