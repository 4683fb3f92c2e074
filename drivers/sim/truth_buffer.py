"""What really happened at each SYNC, kept in a preallocated ring buffer for tests."""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np

__all__ = ["TruthBuffer", "TruthSample"]


class TruthSample(NamedTuple):
    """One SYNC: its 1-based index, time ``t`` (s) and ``q, dq, ddq, tau_true`` (n,) SI."""

    sync_index: int
    t: float
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tau_true: np.ndarray


class TruthBuffer:
    """The last ``capacity`` samples of ``n`` joints (oldest dropped first); thread-safe.

    Memory: ``capacity * (4 n + 2) * 8`` bytes, allocated and written once here: ``np.zeros``
    memory is only mapped, and the page faults (a 2 MB huge page zeroed each) would
    otherwise fall on SYNCs; the first one alone took 6 ms measured.
    """

    def __init__(self, n: int, capacity: int = 100_000) -> None:
        if capacity < 1:
            raise ValueError("truth capacity must be at least 1")
        self.n, self.capacity = n, capacity
        self._index = np.full(capacity, 0, dtype=np.int64)  # full, not zeros: see above
        self._t = np.full(capacity, 0.0)
        self._x = np.full((4, capacity, n), 0.0)  # q, dq, ddq, tau
        self._count = 0  # samples ever appended
        self._lock = threading.Lock()

    def append(
        self, sync_index: int, t: float, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
        tau: np.ndarray,
    ) -> None:  # fmt: skip
        with self._lock:
            i = self._count % self.capacity
            self._index[i], self._t[i] = sync_index, t
            x = self._x
            x[0, i], x[1, i], x[2, i], x[3, i] = q, dq, ddq, tau
            self._count += 1

    def __len__(self) -> int:
        return min(self._count, self.capacity)

    def __getitem__(self, k: int) -> TruthSample:
        with self._lock:
            n = min(self._count, self.capacity)
            if not -n <= k < n:
                raise IndexError(k)
            k %= n
            i = (self._count - n + k) % self.capacity
            x = self._x
            return TruthSample(int(self._index[i]), float(self._t[i]), x[0, i].copy(),
                               x[1, i].copy(), x[2, i].copy(), x[3, i].copy())  # fmt: skip

    def arrays(self) -> dict[str, np.ndarray]:
        """Oldest first: ``sync_index, t`` (N,) and ``q, dq, ddq, tau_true`` (N, n), copies."""
        with self._lock:
            n = min(self._count, self.capacity)
            order = (np.arange(n) + self._count - n) % self.capacity
            x = self._x[:, order]
            return {"sync_index": self._index[order], "t": self._t[order], "q": x[0],
                    "dq": x[1], "ddq": x[2], "tau_true": x[3]}  # fmt: skip

    def clear(self) -> None:
        with self._lock:
            self._count = 0
