"""Position servo lag: a critically damped second-order tracking filter per joint.

``q'' = w^2 (r(t) - q) - 2 w q'`` with ``w = 2*pi*bandwidth``. Like a CSP drive, the
reference ``r(t)`` is interpolated linearly from the previous setpoint to the new one
over the SYNC period (first-order hold), and each step is integrated exactly (closed
form), so the result does not depend on how finely the period is cut. Ramp lag in
steady state: ``2 / w`` seconds (plus the one-period interpolation delay).
"""

from __future__ import annotations

import numpy as np

__all__ = ["ServoFilter"]


class ServoFilter:
    """Vectorised tracking filter for ``n`` joints; state ``q, dq`` (rad, rad/s)."""

    def __init__(self, n: int, bandwidth_hz: float | np.ndarray) -> None:
        bw = np.broadcast_to(np.asarray(bandwidth_hz, dtype=float), (n,)).copy()
        if np.any(bw <= 0.0) or not np.all(np.isfinite(bw)):
            raise ValueError("servo bandwidth must be positive and finite")
        self.n = n
        self.omega = 2.0 * np.pi * bw
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self._r = np.zeros(n)

    def reset(self, q0: np.ndarray) -> None:
        """At rest at ``q0`` (n,) with the reference there too."""
        self.q = np.array(q0, dtype=float).reshape(self.n)
        self.dq = np.zeros(self.n)
        self.ddq = np.zeros(self.n)
        self._r = self.q.copy()

    def step(self, r1: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance by ``dt`` s while the reference ramps to ``r1`` (n,); returns ``q, dq, ddq``."""
        r1 = np.asarray(r1, dtype=float)
        w = self.omega
        if dt <= 0.0:
            self._r = r1.copy()
            self.ddq = w * w * (r1 - self.q) - 2.0 * w * self.dq
            return self.q.copy(), self.dq.copy(), self.ddq.copy()
        v = (r1 - self._r) / dt
        # x = q - r(t) + 2 v / w obeys the homogeneous equation x'' + 2 w x' + w^2 x = 0
        x0 = self.q - self._r + 2.0 * v / w
        xd0 = self.dq - v
        b = xd0 + w * x0
        decay = np.exp(-w * dt)
        x = (x0 + b * dt) * decay
        xd = (b - w * (x0 + b * dt)) * decay
        self.q = r1 - 2.0 * v / w + x
        self.dq = v + xd
        self.ddq = w * w * (r1 - self.q) - 2.0 * w * self.dq
        self._r = r1.copy()
        return self.q.copy(), self.dq.copy(), self.ddq.copy()
