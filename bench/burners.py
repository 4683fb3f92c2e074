"""CPU burners for the benches: busy processes at a lower priority, started and stopped by pid."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def burners(n: int, nice: int = 10) -> Iterator[list[int]]:
    """``n`` processes spinning an empty loop under ``nice -n NICE``; yields their pids,
    always ends them (SIGTERM, then SIGKILL), each by its own pid."""
    procs = [subprocess.Popen(["nice", "-n", str(nice), sys.executable, "-c", "while True: pass"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for _ in range(n)]
    try:
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
