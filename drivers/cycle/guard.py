"""Last line of defence before a setpoint reaches the bus.

:class:`SetpointGuard` checks every commanded joint vector against the joint position,
velocity and acceleration limits, using finite differences over the cycle time ``dt``
and the setpoints already accepted (starting from the measured positions at rest, set
by :meth:`SetpointGuard.reset`). A refused setpoint raises :class:`UnsafeSetpoint` and
changes nothing, so the caller never sends it.
"""

from __future__ import annotations

import numpy as np

from drivers.errors import ConfigurationError, UnsafeSetpoint

__all__ = ["SetpointGuard"]


class SetpointGuard:
    """Checks ``q_cmd`` (n,) rad before every send.

    :param q_min, q_max: (n,) position limits, rad.
    :param dq_max: (n,) velocity limits, rad/s (> 0).
    :param ddq_max: (n,) acceleration limits, rad/s^2 (> 0).
    :param dt: cycle time, s.
    :param tol: relative tolerance on the velocity and acceleration limits (rounding of
        finite differences); positions get none.
    """

    def __init__(
        self,
        q_min: np.ndarray,
        q_max: np.ndarray,
        dq_max: np.ndarray,
        ddq_max: np.ndarray,
        dt: float,
        *,
        tol: float = 0.01,
    ) -> None:
        arrays = [np.array(a, dtype=np.float64, ndmin=1) for a in (q_min, q_max, dq_max, ddq_max)]
        n = arrays[0].shape[0]
        if any(a.shape != (n,) for a in arrays):
            raise ConfigurationError("setpoint guard limits must all have the same shape (n,)")
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ConfigurationError("setpoint guard limits must be finite numbers")
        if np.any(arrays[0] >= arrays[1]):
            raise ConfigurationError("setpoint guard needs q_min < q_max for every joint")
        if np.any(arrays[2] <= 0) or np.any(arrays[3] <= 0):
            raise ConfigurationError(
                "setpoint guard needs positive velocity and acceleration limits"
            )
        if not (dt > 0 and np.isfinite(dt)):
            raise ConfigurationError(f"setpoint guard cycle time must be positive, got {dt!r}")
        for a in arrays:
            a.setflags(write=False)
        self.q_min, self.q_max, self.dq_max, self.ddq_max = arrays
        self.dt = float(dt)
        self.tol = float(tol)
        self._q_prev: np.ndarray | None = None
        self._dq_prev = np.zeros(n)

    @property
    def n(self) -> int:
        return int(self.q_min.shape[0])

    @property
    def last(self) -> np.ndarray | None:
        """The last accepted setpoint (n,), or ``None`` before :meth:`reset`."""
        return None if self._q_prev is None else self._q_prev.copy()

    def reset(self, q0: np.ndarray, dq0: np.ndarray | None = None) -> None:
        """Start a new stream from the measured position ``q0`` (n,) and velocity (default rest)."""
        q = np.array(q0, dtype=np.float64, ndmin=1)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            raise UnsafeSetpoint(f"guard reset needs {self.n} finite joint positions, got {q!r}")
        self._q_prev = q
        self._dq_prev = np.zeros(self.n) if dq0 is None else np.array(dq0, dtype=np.float64)

    def check(self, q_cmd: np.ndarray) -> None:
        """Accept ``q_cmd`` (n,) rad or raise :class:`UnsafeSetpoint` (state unchanged then)."""
        q = np.array(q_cmd, dtype=np.float64, ndmin=1)
        if q.shape != (self.n,):
            raise UnsafeSetpoint(f"setpoint has shape {q.shape}, expected ({self.n},)")
        bad = ~np.isfinite(q)
        if bad.any():
            j = int(np.argmax(bad))
            raise UnsafeSetpoint(f"setpoint of joint {j + 1} is not a number ({q[j]})", joint=j)
        out = (q < self.q_min) | (q > self.q_max)
        if out.any():
            j = int(np.argmax(out))
            raise UnsafeSetpoint(
                f"setpoint of joint {j + 1} is {q[j]:.6g} rad, outside "
                f"[{self.q_min[j]:.6g}, {self.q_max[j]:.6g}] rad",
                joint=j,
            )
        if self._q_prev is None:
            raise UnsafeSetpoint("setpoint guard was never reset to the measured position")
        dq = (q - self._q_prev) / self.dt
        fast = np.abs(dq) > self.dq_max * (1.0 + self.tol)
        if fast.any():
            j = int(np.argmax(fast))
            raise UnsafeSetpoint(
                f"setpoint of joint {j + 1} moves at {dq[j]:.6g} rad/s, beyond the "
                f"{self.dq_max[j]:.6g} rad/s limit",
                joint=j,
            )
        ddq = (dq - self._dq_prev) / self.dt
        hard = np.abs(ddq) > self.ddq_max * (1.0 + self.tol)
        if hard.any():
            j = int(np.argmax(hard))
            raise UnsafeSetpoint(
                f"setpoint of joint {j + 1} accelerates at {ddq[j]:.6g} rad/s^2, beyond the "
                f"{self.ddq_max[j]:.6g} rad/s^2 limit",
                joint=j,
            )
        self._q_prev = q
        self._dq_prev = dq
