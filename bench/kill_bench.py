"""Kill bench: ``daq record --sim`` killed with SIGKILL at N moments, then ``daq recover``.

Run: ``.venv/bin/python bench/kill_bench.py [--kills 20] [--rate 200]``. Prints; asserts
nothing (the exit status is 1 when a kill was not recoverable with at most 1 s lost or
with the wrong stop reason).

A reference recording (a 2 s Fourier trajectory plus 0.5 s rest in a private copy of the
RH06 cell) gives the wall time ``T`` from start-up to exit and the planned cycles. Then
each of the ``--kills`` runs is killed at a moment spread evenly over ``[0.03 T, T]``,
from start-up (before the journal exists) to the final session write. During each run the
journal's size is polled every 2 ms: its size when it first appears is the header (the
journal appears with its whole header); the first growth beyond that marks the first
batch (``BATCH_SECONDS`` after the first sample), which dates the first sample. The
samples the recorder had produced at the kill are estimated as ``(kill - t_first) *
rate`` (at most the planned cycles); *lost* is that estimate minus the rows recovered,
in seconds. The expected stop reason: none (no journal, nothing moved) before the journal
exists; ``recovered`` for a kill during the motion; ``completed`` once the run's end
marker is in the journal (a kill during the final write) or the session is written.
The last :data:`EVENT_KILLS` kills are placed by event instead of time: when the journal
appears (header only), and when the session's temporary file appears (the final write
under way, once at once and once 3 ms later).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daq.journal import JournalWriter, journal_path  # noqa: E402

POLL_S = 0.002
#: kills placed by event rather than by time (journal appears; final write under way)
EVENT_KILLS = 3


def _cell(d: Path, rate: float) -> Path:
    from daq.traj.fourier import FourierTrajectory
    from daq.traj.io import save_trajectory

    for f in (ROOT / "fixtures" / "rh06").iterdir():
        if f.is_file():
            shutil.copy(f, d / f.name)
    q0 = np.array([0.0, -1.5708, -0.6109, 0.0, 0.0, 0.0])
    wf = 2 * np.pi / 2.0
    save_trajectory(FourierTrajectory(wf, np.tile([0.2, -0.2], (6, 1)),
                                      np.tile([0.1, -0.05], (6, 1)), q0), d / "short.traj.json")
    return d / "cell.toml"


def _start(cfg: Path, out: Path, rate: float, locks: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "record", "--traj", "short", "--config", str(cfg),
         "--sim", "--rate", str(rate), "--rest", "0.5", "--out", str(out), "--no-progress"],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT), "DYNID_LOCK_DIR": str(locks)},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )


def _meta(path: Path) -> dict:
    return dict(json.loads(pq.read_schema(path).metadata[b"dynid"]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--rate", type=float, default=200.0)
    args = ap.parse_args()
    rate = args.rate
    with tempfile.TemporaryDirectory(prefix="dynid-kill-") as tmp_s:
        tmp = Path(tmp_s)
        cfg = _cell(tmp, rate)
        locks = tmp / "locks"
        ref_out = tmp / "ref.parquet"
        t0 = time.monotonic()
        proc = _start(cfg, ref_out, rate, locks)
        proc.wait()
        total = time.monotonic() - t0
        planned = int(_meta(ref_out)["n_cycles_planned"])
        rows_ref = pq.read_metadata(ref_out).num_rows
        print(f"reference: exit {proc.returncode}, {total:.2f} s wall, {rows_ref} rows of "
              f"{planned} planned at {rate:g} Hz")
        print(f"{'#':>2} {'kill at s':>9} {'journal':>7} {'rows':>5} {'expected':>8} "
              f"{'lost s':>6} {'stop reason':<12} {'verdict'}")
        bad = 0
        n_timed = max(1, args.kills - EVENT_KILLS)
        plan: list[tuple[str, float]] = [
            ("t", total * (0.03 + 0.97 * i / max(1, n_timed - 1))) for i in range(n_timed)]
        # and moments found by event: the journal's first appearance (header only), the
        # session's temporary file (the final write under way)
        plan += [("journal", 0.0), ("final", 0.0), ("final", 0.003)][: args.kills - n_timed]
        for i, (when, moment) in enumerate(plan):
            out = tmp / f"k{i}.parquet"
            j = journal_path(out)
            start = time.monotonic()
            p = _start(cfg, out, rate, locks)
            first_batch: float | None = None
            header_bytes: int | None = None  # the journal appears with its whole header
            while p.poll() is None:
                if when == "t" and time.monotonic() - start >= moment:
                    break
                if when == "journal" and j.exists():
                    break
                if when == "final" and any(".journal.arrows." not in f.name
                                           for f in tmp.glob(f".{out.name}.*.tmp")):
                    time.sleep(moment)
                    break
                if first_batch is None and j.exists():
                    try:
                        size = j.stat().st_size
                    except FileNotFoundError:  # removed after the session was written
                        break
                    if header_bytes is None:
                        header_bytes = size
                    elif size > header_bytes:
                        first_batch = time.monotonic()
                time.sleep(POLL_S)
            kill_t = time.monotonic()
            moment = kill_t - start
            exited = p.poll()  # ended on its own before the kill (None: killed)
            p.send_signal(signal.SIGKILL)
            p.wait()
            had_journal = j.exists()
            if had_journal:
                rc = subprocess.run([sys.executable, "-m", "daq.cli", "recover", str(j)],
                                    cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                                    capture_output=True, text=True)
                if rc.returncode != 0:
                    print(f"{i:>2} {moment:9.2f} recover failed: {rc.stderr.strip()}")
                    bad += 1
                    continue
            if out.exists():
                meta = _meta(out)
                rows = pq.read_metadata(out).num_rows
                reason = meta["stop_reason"]
            else:
                rows, reason = 0, "-"
            if first_batch is None:
                expected = 0 if rows == 0 else rows  # killed before the first batch
            else:
                t_first = first_batch - JournalWriter.BATCH_SECONDS
                expected = min(planned, int((kill_t - t_first) * rate))
            if reason == "completed":
                expected = planned
            lost = max(0, expected - rows) / rate
            if not had_journal and not out.exists():
                want = "-"
            elif reason == "completed":
                want = "completed"
            else:
                want = "recovered"
            ok = lost <= 1.0 and reason == want
            if exited not in (None, 0):  # it failed by itself: the bench measured nothing
                ok, reason = False, f"exit {exited}"
            bad += not ok
            label = "" if when == "t" else f" (at {when})"
            print(f"{i:>2} {moment:9.2f} {'yes' if had_journal else 'no':>7} {rows:>5} "
                  f"{expected:>8} {lost:6.2f} {reason:<12} {'ok' if ok else 'FAIL'}{label}")
        print(f"{args.kills - bad} of {args.kills} kills recoverable with <= 1 s lost and "
              "the right stop reason")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
