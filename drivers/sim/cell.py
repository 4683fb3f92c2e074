"""The simulated robot cell: n :class:`SimDrive` peers and the robot's physics on one bus.

:class:`SimCell` opens its OWN python-can bus on ``bus.channel`` (normally the
``virtual`` interface, where the master opens another instance of the same channel)
and serves SYNC: on every SYNC frame it latches each drive's setpoint, steps the
physics by the SYNC period, writes the actual values into each drive and sends the
drives' TPDOs. All of that runs in canopen's notifier thread under one lock; nothing
in it blocks or sleeps.

SYNC period: 0x1006 (communication cycle period, µs) once the master wrote it, else
0x60C2 (interpolation time period) once written, else the time between SYNC frames.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import canopen
import numpy as np

from drivers.bus import open_bus
from drivers.sim.drive import SimDrive
from drivers.sim.errors import SimError
from drivers.sim.faults import FaultPlan
from drivers.sim.physics import Physics, PhysicsState, ServoPhysics
from drivers.sim.plant import DriveInputs
from drivers.sim.truth_buffer import TruthBuffer, TruthSample
from drivers.spec import BusSpec, JointSpec
from ident.errors import DynidError

__all__ = ["SimCell", "TruthBuffer", "TruthSample"]

logger = logging.getLogger(__name__)


class SimCell:
    """Simulated CiA 402 drives of one robot on a CAN bus (see module docstring).

    :param bus: where to open the cell's own bus (interface and channel).
    :param joints: one :class:`JointSpec` per drive, in joint order.
    :param eds: the default EDS of every drive, or one EDS per drive
        (a JointSpec's own ``eds`` wins).
    :param physics: default :class:`ServoPhysics` (servo lag, no load).
    :param faults: faults to inject at given SYNC counts.
    :param q0: start position (n,) rad, default zeros.
    :param truth_capacity: how many :class:`TruthSample` :attr:`truth` keeps (ring buffer).
    """

    MAX_MEASURED_DT_S: float = 0.1  #: a longer gap between SYNCs is a pause, not a period
    MAX_LOGGED_ERRORS: int = 5  #: failing SYNCs logged with a traceback (then only counted)
    #: after a SYNC's stamp, when the first drive's answer is on the wire (s); the
    #: answers carry that time as their stamp, each next one a frame later
    ANSWER_LATENCY_S: float = 100e-6
    NOTIFIER_CYCLE_S: float = 0.05  #: receive-thread wake-up; bounds how long shutdown waits
    HANDLER_HISTORY: int = 1 << 16  #: SYNC handler times kept (:meth:`handler_times`)

    def __init__(
        self,
        bus: BusSpec,
        joints: Sequence[JointSpec],
        eds: Path | str | Sequence[Path | str],
        *,
        physics: Physics | None = None,
        faults: FaultPlan | None = None,
        q0: np.ndarray | None = None,
        seed: int = 0,
        truth_capacity: int = 100_000,
    ) -> None:
        self.joints = tuple(joints)
        n = len(self.joints)
        if n == 0:
            raise SimError("a simulated cell needs at least one joint")
        if isinstance(eds, str | Path):
            eds_list: list[Path | str] = [eds] * n
        else:
            eds_list = list(eds)
            if len(eds_list) != n:
                raise SimError(f"{len(eds_list)} EDS files given for {n} drives")
        self.physics: Physics = physics if physics is not None else ServoPhysics(n)
        n_phys = getattr(self.physics, "n_joints", n)
        if n_phys != n:
            raise SimError(f"the physics has {n_phys} joints, the cell {n} drives")
        self.faults = faults if faults is not None else FaultPlan([])
        self.lock = threading.RLock()
        self.truth = TruthBuffer(n, truth_capacity)
        self.sync_count = 0  #: SYNC frames served
        self.sync_errors = 0  #: SYNCs whose processing raised (logged)
        self._handler_s = np.zeros((self.HANDLER_HISTORY, 3))
        self._last_sync_ts: float | None = None
        self._t = 0.0
        self._closed = False
        self._sync_subs: set[int] = set()
        if bus.interface.strip().lower() == "virtual":  # keep the answers' wire times
            bus = dataclasses.replace(bus, options={**bus.options, "preserve_timestamps": True})
        # a frame's duration on the wire, 8 data bytes, no stuffing: spaces the answers
        self._frame_s = (47 + 64) / float(bus.bitrate or 1_000_000)
        try:  # through the registry: the same (lean) virtual bus the master opens
            self._bus = open_bus(bus)
        except DynidError as exc:
            raise SimError(
                f"cannot open the simulated cell's bus {bus.interface}:{bus.channel}: {exc}"
            ) from exc
        self.network = canopen.Network(self._bus)
        self.network.NOTIFIER_CYCLE = self.NOTIFIER_CYCLE_S
        self.network.connect()
        self.drives: list[SimDrive] = []
        try:
            for k, spec in enumerate(self.joints):
                path = spec.eds if spec.eds is not None else eds_list[k]
                self.drives.append(
                    SimDrive(
                        self.network,
                        spec.node_id,
                        path,
                        spec,
                        lock=self.lock,
                        on_sync_cobid=self._resubscribe_sync,
                        seed=seed,
                        bitrate=bus.bitrate,
                    )
                )
            q_start = np.zeros(n) if q0 is None else np.asarray(q0, float).reshape(n)
            self.state: PhysicsState = self.physics.reset(q_start)
            for k, d in enumerate(self.drives):
                d.set_initial(float(self.state.q[k]))
                d.update(float(self.state.q[k]), 0.0, float(self.state.tau_measured[k]))
            self._resubscribe_sync()
            for d in self.drives:
                d.boot()
        except BaseException:
            self.shutdown()
            raise

    # ------------------------------------------------------------------ public
    def __enter__(self) -> SimCell:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    def shutdown(self) -> None:
        """Stop every drive and close the bus; idempotent."""
        if self._closed:
            return
        self._closed = True
        for d in self.drives:
            d.shutdown()
        with self.lock:
            for cob in list(self._sync_subs):
                self._unsub(cob)
        try:
            self.network.disconnect()
        except Exception as exc:  # closing anyway: keep the cause in the log only
            logger.debug("simulated cell bus did not close cleanly: %s", exc)

    @property
    def bus_port(self) -> int | None:
        """The port the cell's bus listens on, where it is a listening link (``simlink``
        with ``listen``: :mod:`drivers.bus.simlink`); else None."""
        port = getattr(self._bus, "port", None)
        return int(port) if isinstance(port, int) else None

    def send_error_frame(self, kind: str) -> None:
        """Put an error frame on the bus as a SocketCAN controller reports one to its
        socket (``"bus_off"`` or ``"error_passive"``; :func:`drivers.bus.health.error_frame`)."""
        from drivers.bus.health import error_frame

        with self.network.send_lock:
            self._bus.send(error_frame(kind))

    def drive(self, node_id: int) -> SimDrive:
        """The drive with CANopen ``node_id``."""
        for d in self.drives:
            if d.node_id == node_id:
                return d
        raise KeyError(node_id)

    def true_parameters(self) -> dict[str, dict[str, float]]:
        """The physics' true parameters ``{joint: {m, mx, ..., fv}}`` (empty without a robot)."""
        get = getattr(self.physics, "true_parameters", None)
        return (get() if get is not None else None) or {}

    def truth_arrays(self) -> dict[str, np.ndarray]:
        """The truth ring buffer stacked, oldest first (see :meth:`TruthBuffer.arrays`)."""
        return self.truth.arrays()

    # ------------------------------------------------------------------ SYNC
    def _resubscribe_sync(self) -> None:
        wanted = set()
        for d in self.drives:
            cob = d._read(0x1005, 0) if 0x1005 in d.od else 0x80
            wanted.add(cob & 0x7FF)
        for cob in self._sync_subs - wanted:
            self._unsub(cob)
        for cob in wanted - self._sync_subs:
            self.network.subscribe(cob, self._on_sync)
        self._sync_subs = wanted

    def _unsub(self, cob: int) -> None:
        with contextlib.suppress(KeyError, ValueError):
            self.network.unsubscribe(cob, self._on_sync)
        self._sync_subs.discard(cob)

    def _period(self, timestamp: float) -> float:
        d0 = self.drives[0]
        store = d0.node.data_store
        if 0x1006 in store and 0x1006 in d0.od:
            us = d0._read(0x1006, 0)
            if us > 0:
                return us * 1e-6
        if 0x60C2 in store and 0x60C2 in d0.od:
            value, exponent = d0._read(0x60C2, 1), d0._read(0x60C2, 2)
            if value > 0:
                return float(value * 10.0**exponent)
        last, self._last_sync_ts = self._last_sync_ts, timestamp
        if last is None:
            return 0.0
        dt = timestamp - last
        return dt if 0.0 < dt <= self.MAX_MEASURED_DT_S else 0.0

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._closed:
            return
        t0, c0 = time.perf_counter(), time.thread_time()
        with self.lock:
            t1 = time.perf_counter()
            self.sync_count += 1
            k = self.sync_count
            try:
                self._cycle(k, timestamp)
            except Exception:  # canopen would swallow it: say what broke, keep serving
                self.sync_errors += 1
                if self.sync_errors <= self.MAX_LOGGED_ERRORS:
                    logger.exception("simulated cell: SYNC %d failed", k)
            row = self._handler_s[(k - 1) % len(self._handler_s)]
            row[0] = time.perf_counter() - t0
            row[1] = t1 - t0
            row[2] = time.thread_time() - c0

    def handler_times(self) -> np.ndarray:
        """``(N, 3)`` seconds of the last (up to :attr:`HANDLER_HISTORY`) SYNCs, oldest
        first: how long each took to serve (wall), of which waiting for the cell's lock,
        and the CPU time its thread used (wall - lock - CPU: the thread was not running,
        preempted or stalled)."""
        with self.lock:
            n, ring = self.sync_count, self._handler_s
            if n <= len(ring):
                return ring[:n].copy()
            i = n % len(ring)
            return np.concatenate([ring[i:], ring[:i]])

    def _cycle(self, k: int, timestamp: float) -> None:
        self.faults.fire(k, self)
        dt = self._period(timestamp)
        drives = self.drives
        q_cmd = np.array([d.setpoint(dt) for d in drives])
        step_driven = getattr(self.physics, "step_driven", None)
        if step_driven is not None:  # a plant: the drives' offsets, power and limits act on it
            v_off, tau_off, powered, limit = zip(*(d.drive_inputs() for d in drives),
                                                 strict=True)
            st = step_driven(q_cmd, dt, DriveInputs(np.array(v_off), np.array(tau_off),
                                                    np.array(powered), np.array(limit)))
        else:
            st = self.physics.step(q_cmd, dt)
        self.state = st
        self._t += dt
        q_read = st.q if st.q_measured is None else st.q_measured
        q, dq, tau = q_read.tolist(), st.dq.tolist(), st.tau_measured.tolist()
        for i, d in enumerate(drives):
            d.update(q[i], dq[i], tau[i])
        self.truth.append(k, self._t, st.q, st.dq, st.ddq, st.tau)
        wire = timestamp + self.ANSWER_LATENCY_S  # a hardware drive answers in time
        latch_us = round(self._t * 1e6) & 0xFFFFFFFF  # the drives' clock: SYNC-slaved
        frames: list[tuple[int, bytes]] = []
        for d in drives:
            d.latch_us = latch_us
            d.on_sync()
            d.send_tpdos(out=frames)
        # every drive answers at once; arbitration puts the lowest COB-ID on the wire first
        frames.sort(key=lambda f: f[0])
        for cob_id, data in frames:
            drives[0].send_stamped(cob_id, data, wire)
            wire += self._frame_s
