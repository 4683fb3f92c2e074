"""A stand-in for ``drivers.cell.drive_cell.DriveCell`` that needs no bus: the recorder's own logic
(phases, journal, stop reasons, session after a fault) is tested against it; the real
cell is tested in test_record_sim.py."""

from __future__ import annotations

import threading
import types
from typing import Any

import numpy as np

from drivers import errors as de

from .helpers import FakeSample


class FakeCell:
    """Follows every setpoint exactly; ``fault_at`` raises ``fault`` after that cycle's sample;
    ``drop`` cycles have drive 2 silent; ``crash_at`` makes positions NaN (our code must cope)."""

    def __init__(self, bus, joints, eds, *, guard, heartbeat_period_ms, candump=None,
                 supervision=None, q0=None, fault_at=None, fault=None, drop=(),
                 on_run=None) -> None:
        self.n = len(joints)
        self.guard = guard
        self.q = np.zeros(self.n) if q0 is None else np.array(q0, float)
        self.fault_at = fault_at
        self.fault = fault
        self.drop = set(drop)
        self.stop = threading.Event()
        self.stop_reason = ""
        self.quick_stops = 0
        self.shutdowns = 0
        self.sent: list[np.ndarray] = []
        self.on_run = on_run
        self.started = False
        #: the settings the recorder sets on a real cell's SYNC loop
        self.loop = types.SimpleNamespace(RT_PRIORITY=0, CPU_LATENCY_US=None, master_stall=None)

    def __enter__(self) -> FakeCell:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.shutdown()

    def connect(self) -> None:
        pass

    def positions(self) -> np.ndarray:
        return self.q.copy()

    def start(self, rate_hz: float) -> None:
        self.started = True

    def request_stop(self, reason: str) -> None:
        self.stop_reason = reason
        self.stop.set()

    def quick_stop_all(self) -> None:
        self.quick_stops += 1

    def shutdown(self) -> None:
        self.shutdowns += 1

    def run(self, setpoints, n_cycles, on_sample, rate_hz, progress=None) -> dict:
        self.guard.reset(self.q)
        if self.on_run is not None:
            self.on_run(self)
        for k in range(n_cycles):
            if self.stop.is_set():
                self.quick_stop_all()
                raise de.StopRequested(f"stop requested: {self.stop_reason}")
            q_cmd = np.asarray(setpoints(k), float)
            self.guard.check(q_cmd)
            self.sent.append(q_cmd)
            self.q = q_cmd.copy()
            valid = np.ones(self.n, bool)
            q = self.q.copy()
            tau = np.sin(q) * 10
            cur = tau / 10
            enc = np.round(q * 1e5)
            status = np.full(self.n, float(0x1237))
            if k in self.drop:
                valid[1] = False
                for a in (q, tau, cur, enc, status):
                    a[1] = np.nan
            on_sample(FakeSample(k, k / rate_hz, q_cmd, q, enc, cur, tau, status, valid))
            if self.fault_at is not None and k == self.fault_at:
                self.quick_stop_all()
                raise self.fault
        return {"cycles": n_cycles}
