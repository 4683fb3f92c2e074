"""``daq record``: drive the robot along a trajectory and record every SYNC cycle.

Order of work (nothing reaches a bus before step 3):

1. :func:`prepare` loads the robot and the trajectory, repeats it ``periods`` times,
   checks it against the cell's limits with the configured margin, and refuses an
   output that exists (journal included) unless ``force``.
2. with ``sim`` a :class:`drivers.sim.cell.SimCell` is started in this process on a
   private ``virtual`` channel; otherwise the configured bus is used.
3. :func:`record` brings the drives up, reads the pose, plans a slow quintic move to
   the trajectory's start (``approach_speed`` of the velocity limits), checks it, and
   runs *approach + trajectory + rest* as one setpoint stream in
   :meth:`drivers.cell.drive_cell.DriveCell.run` (whose :class:`drivers.cycle.guard.SetpointGuard`
   checks every setpoint once more).
   With feed-forward (:mod:`daq.feedforward`) the cell maps 0x60B2 into every RPDO1
   and, once the drives' rated torques are known (:meth:`DriveCell.start`, before any
   motion), the offsets of the whole stream are planned at the commanded state in one
   vectorised call; each row's offset goes to the journal with it (``tau_ff{i}``,
   ``ff_clipped{i}``).
4. every cycle goes to the journal (:mod:`daq.journal`) as it arrives; at the end, and
   after any fault, the journal becomes the session (:mod:`daq.session_writer`) with
   ``stop_reason``/``stop_detail`` in its metadata; the journal is removed only after
   the session is safely written.

Stop reasons: ``completed``, ``heartbeat_lost``, ``emergency``, ``drive_fault``,
``following_error``, ``master_stalled``, ``foreign_master`` (a SYNC this master did not
send: another master on the bus), ``torque_clipped``, ``bus_off``, ``bus_error_passive``,
``bus_error``, ``stop_requested`` (Ctrl-C, SIGTERM or
:meth:`Recording.request_stop`), ``unsafe_setpoint``, ``drive_error``, ``error`` (a
crash in our own code), ``interrupted`` (a KeyboardInterrupt that escaped the cell),
``journal_failed`` (the disk stopped taking samples: the motion is stopped rather than
recorded without being kept).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from daq.errors import InputError, JournalError
from daq.journal import Phase
from daq.journal_format import CYCLE_KEY, CYCLE_SYNC_SLOT
from daq.record_meta import feedforward_meta, jsonable, session_meta, sim_meta
from daq.record_plan import (
    Plan,
    RecordRequest,
    build_states,
    build_stream,
    prepare,
    sim_rest_pose,
    truth_path,
)
from daq.record_result import STOP_REASONS, RecordResult, raise_for, stop_reason_for
from daq.session_writer import session_from_journal
from daq.stop_signals import shield_signals
from drivers.spec import BusSpec
from ident.kit.atomic import write_text_atomic

__all__ = [
    "STOP_REASONS",
    "Plan",
    "RecordRequest",
    "RecordResult",
    "Recording",
    "build_stream",
    "prepare",
    "raise_for",
    "record",
    "sim_rest_pose",
    "stop_reason_for",
    "truth_path",
]

log = logging.getLogger(__name__)


_sim_channels = itertools.count()


# --------------------------------------------------------------------------- recording


class _Progress:
    """tqdm on stderr: cycles done, elapsed/remaining, lost cycles."""

    EVERY = 20

    def __init__(self, total: int, enabled: bool) -> None:
        self.bar: Any = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="cyc", file=sys.stderr, mininterval=0.5,
                            dynamic_ncols=True, leave=True)
        self.pending = 0

    def step(self, lost: int) -> None:
        if self.bar is None:
            return
        self.pending += 1
        if self.pending >= self.EVERY:
            self.bar.update(self.pending)
            self.bar.set_postfix(lost=lost, refresh=False)
            self.pending = 0

    def close(self) -> None:
        if self.bar is not None:
            self.bar.update(self.pending)
            self.bar.close()


class _WithFeedforward:
    """A cycle sample with the feed-forward its setpoint was sent with (for the journal)."""

    __slots__ = ("_s", "ff_clipped", "tau_ff")

    def __init__(self, sample: Any, tau_ff: np.ndarray, clipped: np.ndarray) -> None:
        self._s = sample
        self.tau_ff = tau_ff
        self.ff_clipped = clipped

    def __getattr__(self, name: str) -> Any:
        return getattr(self._s, name)


class Recording:
    """One run of ``daq record`` (used by :func:`record`; tests drive it directly).

    :meth:`request_stop` may be called from any thread or a signal handler: the
    cell comes to a controlled stop and the session is saved with
    ``stop_reason = "stop_requested"``.
    """

    def __init__(self, plan: Plan, cell_factory: Callable[..., Any] | None = None) -> None:
        self.plan = plan
        #: builds the drive cell: ``factory(bus, joints, eds, *, guard, heartbeat_period_ms,
        #: candump)``; default :class:`drivers.cell.drive_cell.DriveCell`
        self.cell_factory = cell_factory
        self.cell: Any = None
        self.sim: Any = None
        self._stop_reason: str | None = None
        self._started = threading.Event()
        self._lost = 0
        self._invalid = 0
        self._last_cycle: int | None = None
        self._torque_chains: list[dict[str, Any]] = []
        self._last_t = math.inf
        self.n_cycles = 0
        self._samples = 0
        self._t0_wall: float | None = None  # time.time() at the session's t = 0
        self._last_phase: int | None = None
        #: the feed-forward of this run's stream (daq.feedforward.FeedforwardPlan), or None
        self.ff_plan: Any = None
        #: per joint: its drive took the feed-forward's velocity offset 0x60B1 (RPDO2)
        self._velocity_joints: list[bool] = []
        #: the commanded stream of the last run, ``(q, dq, ddq)`` each (N, n) (planned)
        self.stream: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.on_cycle: Callable[[Any], None] | None = None  # test hook, after journaling
        #: one line for the user while stopping (a further Ctrl-C); default: a warning
        self.notify: Callable[[str], None] = log.warning

    # -- control ----------------------------------------------------------------------

    def request_stop(self, reason: str = "stop requested") -> None:
        self._stop_reason = reason
        cell = self.cell
        if cell is not None:
            cell.request_stop(reason)

    def wait_started(self, timeout: float | None = None) -> bool:
        """Block until the first sample was recorded."""
        return self._started.wait(timeout)

    # -- the run ----------------------------------------------------------------------

    def _bus(self) -> BusSpec:
        cfg = self.plan.request.config
        if not self.plan.request.sim:
            return cfg.bus
        channel = f"dynid-sim-{os.getpid()}-{next(_sim_channels)}"
        return BusSpec(interface="virtual", channel=channel, bitrate=cfg.bus.bitrate)

    def _start_sim(self, stack: contextlib.ExitStack, bus: BusSpec) -> None:
        from daq.sim_serve import make_sim_cell

        req = self.plan.request
        if req.sim_q0 is not None:
            q0 = np.asarray(req.sim_q0, float)
        elif req.sim_at_start:
            q0 = np.asarray(self.plan.trajectory.start_pose, float)
        else:
            q0 = sim_rest_pose(self.plan.limits.with_margin(req.config.margin))
        sim = make_sim_cell(req.config, bus, inject=req.inject, q0=q0, seed=req.sim_seed)
        self.sim = stack.enter_context(sim)

    def _write_truth(self, res: RecordResult) -> None:
        """``<out>.truth.json``: the simulator's true parameters (result-contract order) and
        its per-SYNC truth (``sync_index``, ``t``, ``q``, ``tau_true`` (N, n)) as lists, and the
        standard deviation of the simulated torque measurement noise ``tau_noise_nm`` (n,)."""
        truth = self.plan.truth
        if self.sim is None or truth is None or res.truth is None:
            return
        from drivers.sim.truth import CONTRACT_NAMES

        data: dict[str, Any] = {
            "format": "dynid.truth/1",
            "source": "drivers.sim",
            "parameter_order": list(CONTRACT_NAMES),
            "joint_names": list(self.plan.request.config.joint_names),
        }
        try:
            data["joints"] = jsonable(self.sim.true_parameters())
            noise = getattr(self.sim.physics, "torque_noise_nm", None)
            if noise is not None:
                data["tau_noise_nm"] = jsonable(noise)
            arrays = self.sim.truth_arrays()
            data["samples"] = {k: jsonable(arrays[k]) for k in ("sync_index", "t", "q",
                                                                 "tau_true")}
        except Exception as exc:  # truth is a test aid: never lose the session over it
            log.warning("cannot read the simulator's truth: %s", exc)
        try:
            write_text_atomic(truth, json.dumps(data))
        except OSError as exc:  # never a 0-byte truth file, never the session lost over it
            res.truth = None
            res.stop_detail += f" (truth file not written: {exc.strerror or exc})"
            log.warning("%s: truth file not written: %s", truth, exc)

    def _acknowledge(self, reason: str) -> None:
        """A further signal while stopping: say so, change nothing."""
        self.notify(f"{reason}: already stopping, saving {self._samples} samples…")

    def run(self) -> RecordResult:
        """Record; never raises for a drive fault (the result says how it ended).

        Raises :class:`daq.lock.CellLocked` when another recorder holds the bus or the
        output (before anything is sent) and :class:`InputError` for bad input found
        after the bus is up (an approach beyond a limit): the drives are then stopped,
        nothing moved, and the header-only journal is removed. SIGINT/SIGTERM are a
        controlled stop for the whole run; further ones are acknowledged
        (:attr:`notify`) but cannot interrupt the stop or the save.
        """
        with shield_signals(self.request_stop, self._acknowledge):
            return self._run()

    def _run(self) -> RecordResult:
        from daq.journal import JournalWriter
        from daq.limits import check_setpoints, check_trajectory
        from daq.lock import hold, hold_bus, output_lock_path
        from daq.record_plan import check_existing_outputs
        from daq.traj.quintic import point_to_point
        from drivers.cycle.guard import SetpointGuard

        plan = self.plan
        req = plan.request
        cfg = req.config
        lim = plan.limits
        bus = self._bus()
        dt = 1.0 / cfg.rate_hz
        error: BaseException | None = None
        stop_reason = "completed"
        stop_detail = ""
        n = len(cfg.joints)
        with contextlib.ExitStack() as stack:
            # one recorder per output and per bus channel, before any frame is sent
            stack.enter_context(hold(output_lock_path(req.out), f"{req.out}"))
            stack.enter_context(hold_bus(bus))
            check_existing_outputs(Path(req.out), plan.journal, force=req.force)
            # the journal (header fsynced) exists before the bus opens: a kill from here
            # on leaves a journal 'daq recover' reads
            journal = JournalWriter(
                plan.journal, n, cfg.rate_hz,
                header={"session": session_meta(plan, bus),
                        "joint_names": list(cfg.joint_names),
                        CYCLE_KEY: CYCLE_SYNC_SLOT},
            )
            stack.callback(journal.close)
            try:
                if req.sim:
                    self._start_sim(stack, bus)
                guard = SetpointGuard(lim.q_min, lim.q_max, lim.dq_max, lim.ddq_max, dt)
                factory = self.cell_factory
                if factory is None:
                    from drivers.cell.drive_cell import DriveCell

                    factory = DriveCell
                # the SYNC from the bus (drivers.cycle.echo_loop): asked only when set, so
                # cell factories without it keep working
                producer: dict[str, Any] = ({} if cfg.sync_producer == "loop"
                            else {"sync_producer": cfg.sync_producer})
                if plan.feedforward is not None:  # RPDO1 carries 0x60B2 (asked only then)
                    producer["torque_offset"] = True
                if cfg.positions_only:  # asked for explicitly (drivers without torque)
                    producer["positions_only"] = True
                self.cell = stack.enter_context(
                    factory(
                        bus,
                        cfg.joints,
                        cfg.eds,
                        guard=guard,
                        heartbeat_period_ms=cfg.heartbeat_period_ms,
                        candump=req.candump,
                        supervision=cfg.supervision,
                        **producer,
                    )
                )
                # the cell's own timeout is a class attribute: the config's wins
                self.cell.HEARTBEAT_TIMEOUT_S = cfg.heartbeat_timeout_ms / 1000.0
                loop = self.cell.loop  # the cell's SYNC loop: its settings, the config's
                loop.RT_PRIORITY = cfg.rt_priority
                loop.CPU_LATENCY_US = cfg.cpu_latency_us
                self.cell.listen_rate_hz = cfg.rate_hz  # the window before its first frame
                if self._stop_reason is not None:
                    self.cell.request_stop(self._stop_reason)
                self.cell.connect()
                if req.inject:
                    from drivers.sim.faults import MasterStall

                    stall = MasterStall.parse(",".join(req.inject))
                    if stall:
                        loop.master_stall = stall
                q_now = np.asarray(self.cell.positions(), dtype=float)
                approach = point_to_point(q_now, plan.trajectory.start_pose, lim,
                                          cfg.approach_speed)
                rep = check_trajectory(approach, lim, margin=0.0, rate_hz=cfg.rate_hz)
                rep.raise_if_violated()
                q_cmd, dq_cmd, ddq_cmd, phases = build_states(
                    approach, plan.trajectory, req.rest_s, cfg.rate_hz)
                check_setpoints(q_cmd, dt, lim)
                self.stream = (q_cmd, dq_cmd, ddq_cmd)
                self.n_cycles = len(q_cmd)
                # known after connect: where t comes from (a drive's 0x1013 latch time),
                # in the journal before the first SYNC (the header was written earlier)
                journal.mark_start({
                    "t_source": str(getattr(self.cell, "t_source", "master_clock")),
                    "n_cycles_planned": self.n_cycles})
                tau_ff_model = None
                if plan.feedforward is not None:  # the model over the whole stream, before
                    # the drives are enabled (nothing ticks the master heartbeat meanwhile)
                    from daq.feedforward import model_torque, plan_feedforward

                    tau_ff_model = model_torque(plan.feedforward.model, q_cmd, dq_cmd, ddq_cmd)
                self.cell.start(cfg.rate_hz)
                ff = None
                if plan.feedforward is not None:  # the drives' rated torques are known now
                    drives = getattr(self.cell, "drives", None)
                    joints = [d.joint for d in drives] if drives else list(cfg.joints)
                    ff = self.ff_plan = plan_feedforward(
                        plan.feedforward.model, q_cmd, dq_cmd, ddq_cmd, joints,
                        req.ff_settings.limits(n), tau=tau_ff_model)
                    self.cell.torque_offsets = ff.raw
                    log.info("feed-forward planned: %s", ff.summary())
                    mapped = getattr(self.cell, "velocity_drives", None)
                    self._velocity_joints = list(mapped()) if mapped is not None else []
                    if any(self._velocity_joints):  # 0x60B1 where the drive has it
                        from daq.feedforward import velocity_raw

                        self.cell.velocity_offsets = velocity_raw(dq_cmd, joints,
                                                                  self._velocity_joints)
                chains = getattr(self.cell, "torque_chains", None)
                self._torque_chains = list(chains()) if chains is not None else []
                progress = _Progress(self.n_cycles, req.progress)
                stack.callback(progress.close)
                last = len(phases) - 1
                jw = journal
                # a loop that sends the SYNC skips slots when late, and ``cycle`` (the slot
                # of the SYNC grid) steps over them; the bus's sender keeps them all (each
                # is a row), late ones are only late: lost = the gaps in ``cycle``

                def on_sample(s: Any) -> None:
                    k = int(s.cycle)
                    # rows are SYNCs, the phases belong to setpoints: with the SYNC from the
                    # bus a late master's held setpoints make the two differ
                    sp = int(getattr(s, "setpoint_index", k))
                    row = min(max(sp, 0), last)
                    phase = int(phases[row])
                    jw.append(s if ff is None else
                              _WithFeedforward(s, ff.tau_ff[row], ff.clipped[row]), phase)
                    if self._samples == 0:
                        self._t0_wall = time.time() - float(s.t)
                    self._samples += 1
                    self._last_phase = phase
                    if self._last_cycle is not None and k > self._last_cycle + 1:
                        self._lost += k - self._last_cycle - 1  # lost cycles, skipped slots
                    self._last_cycle, self._last_t = k, float(s.t)
                    if not bool(np.all(s.valid)):
                        self._invalid += 1
                    self._started.set()
                    progress.step(self._lost + self._invalid)
                    if self.on_cycle is not None:
                        self.on_cycle(s)

                self.cell.run(lambda k: q_cmd[k], self.n_cycles, on_sample, cfg.rate_hz)
            except InputError:
                if self._samples == 0:  # nothing recorded, nothing moved: bad input
                    journal.close()
                    plan.journal.unlink(missing_ok=True)
                    raise
                error = sys.exc_info()[1]
            except (Exception, KeyboardInterrupt) as exc:
                error = exc
            if error is not None:
                stop_reason = stop_reason_for(error)
                stop_detail = str(error) or type(error).__name__
                ours = ("error", "interrupted", "unsafe_setpoint", "journal_failed")
                if stop_reason in ours and self.cell is not None:
                    # DriveCell stops on its own faults; for ours we do it here
                    with contextlib.suppress(Exception):
                        self.cell.quick_stop_all()
                if stop_reason == "error":  # a bug: the traceback with -vv (the CLI
                    # prints one sentence; the session is kept either way)
                    log.info("recording crashed", exc_info=error)
            # how the run ended, in the journal before the session is written: a kill
            # during the final write still recovers with this reason
            journal.close(end={"stop_reason": stop_reason, "stop_detail": stop_detail,
                               "n_cycles_planned": self.n_cycles})
            # ExitStack closes: progress, cell, sim, locks (the journal is closed)
        if error is not None and not isinstance(error, Exception):
            log.warning("recording interrupted: %s", stop_detail)
        res = self._finish(journal, stop_reason, stop_detail, error)
        self._write_truth(res)
        return res

    def _drive_warnings(self) -> list[dict[str, Any]]:
        """What the cell kept as warnings (EMCY warnings, supervision it lacks), JSON-ready
        in the contract's shape: ``joint``, ``t`` (s on the session's time base, negative
        before the first sample, null without one), ``code`` (``"0x…"``, null where the
        warning is not an EMCY), ``text``; the cell's other fields (``node_id``, ``kind``,
        ``register_bits`` ...) ride along."""
        kept = getattr(self.cell, "warnings", None) or []
        joint_of = {j.node_id: j.name for j in self.plan.request.config.joints}
        out = []
        for w in kept:
            entry = dict(w)
            wall = entry.pop("time", None)
            code = entry.get("code")
            entry["joint"] = joint_of.get(entry.get("node_id"))  # type: ignore[arg-type]
            entry["t"] = (round(float(wall) - self._t0_wall, 6)
                          if wall is not None and self._t0_wall is not None else None)
            entry["code"] = f"0x{int(code):04X}" if isinstance(code, int) else None
            out.append(jsonable(entry))
        return out

    def _finish(
        self, journal: Any, stop_reason: str, stop_detail: str, error: BaseException | None
    ) -> RecordResult:
        plan = self.plan
        out = Path(plan.request.out)
        res = RecordResult(out=out, rows=0, stop_reason=stop_reason, stop_detail=stop_detail,
                           error=error, truth=plan.truth if self.sim is not None else None,
                           n_cycles_planned=self.n_cycles, lost_cycles=self._lost,
                           invalid_rows=self._invalid,
                           phase_at_stop=None if self._last_phase is None
                           else Phase(self._last_phase).name.lower())
        if journal.error is not None:
            res.stop_detail += f" (journal writer failed: {journal.error})"
        if self._samples == 0 and journal.error is None:
            plan.journal.unlink(missing_ok=True)  # the header alone: nothing was recorded
            return res
        extra: dict[str, Any] = {"n_cycles_planned": self.n_cycles,
                                 "drive_warnings": self._drive_warnings()}
        timing: dict[str, Any] = {}
        if self.cell is not None:
            ambiguous = getattr(self.cell, "ambiguous_answers", None)
            if isinstance(ambiguous, int):
                timing["ambiguous_answers"] = ambiguous
            producer = getattr(self.cell, "sync_producer", None)
            if producer is not None and int(producer) != 0:  # the SYNC came from the bus
                timing["sync_producer"] = "bus"
                timing["held_setpoints"] = int(getattr(self.cell, "held_setpoints", 0))
            else:
                timing["sync_producer"] = "master"
            # the real-time settings the cycles ran under (docs/CELL_PC.md section 5);
            # null where unset (no SCHED_FIFO priority, no CPU latency request)
            loop = self.cell.loop
            timing["rt_priority"] = int(loop.RT_PRIORITY) or None
            timing["cpu_latency_us"] = loop.CPU_LATENCY_US
            mode = getattr(self.cell, "stamp_mode", None)
            if mode is not None:  # how answers were filed: "host", "bus", "arrival", "device"
                timing["stamp_mode"] = str(getattr(mode, "name", mode)).lower()
            clock_of = getattr(self.cell, "adapter_clock", None)
            clock = clock_of() if callable(clock_of) else None
            if clock:
                timing["adapter_clock"] = jsonable(clock)
        if timing:
            extra["timing"] = timing
        if plan.feedforward is not None:  # what planning knew, plus limits and clipping
            names = plan.request.config.joint_names
            extra["feedforward"] = {
                **feedforward_meta(plan),
                **({} if self.ff_plan is None else self.ff_plan.summary()),
                # 0x60B1 (RPDO2): the commanded velocity, increments/s, where a drive has it
                "velocity_offset": {"object": "0x60B1", "value": "commanded_dq",
                                    "unit": "increments_per_s",
                                    "joints": [nm for nm, on in zip(names, self._velocity_joints,
                                                                    strict=False) if on]}}
        if self.sim is not None:  # the simulated plant: preset, effects, gains and its truth
            extra["sim"] = sim_meta(self.sim)
        if self._torque_chains:  # what start() found in the drives joins each joint's entry
            joints = session_meta(plan, plan.request.config.bus)["joints"]
            for entry, chain in zip(joints, self._torque_chains, strict=False):
                entry.update(jsonable(chain))
            extra["joints"] = joints
        try:
            res.rows = session_from_journal(
                plan.journal, out, stop_reason=stop_reason, stop_detail=stop_detail,
                extra_meta=extra,
            )
        except JournalError as exc:
            _not_written(res, plan.journal, str(exc))
        except InputError as exc:  # the session would break the contract: keep the journal
            _not_written(res, plan.journal, f"session not written: {exc}")
        except OSError as exc:  # a full disk, a lost mount: the journal keeps every sample
            name = f"{exc.filename}: " if exc.filename else ""
            _not_written(res, plan.journal, f"session not written: {name}{exc.strerror or exc}")
            res.truth = None
        return res


def _not_written(res: RecordResult, journal: Path, why: str) -> None:
    """The session could not be written from the journal (kept): say so in the result. A
    run that had completed ends ``error`` with a detail that names that cause, never an
    empty one (issue 19: "stopped (error) ...:  (session not written: ...)")."""
    res.journal_kept = journal
    why = why.rstrip(".")
    if res.stop_reason == "completed":
        res.stop_reason = "error"
        res.stop_detail = f"the run completed, but {why}"
    elif res.stop_detail:
        res.stop_detail += f" ({why})"
    else:
        res.stop_detail = why


def record(req: RecordRequest, notify: Callable[[str], None] | None = None) -> RecordResult:
    """Prepare (bus-free checks) and run one recording. See the module docstring.
    ``notify``: where the one-line acknowledgements while stopping go."""
    plan = prepare(req)
    rec = Recording(plan)
    if notify is not None:
        rec.notify = notify
    return rec.run()
