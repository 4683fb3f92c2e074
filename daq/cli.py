"""The ``daq`` command: ``record``, ``recover``, ``sim serve``, ``traj`` and ``bus``.

Exit status (:mod:`ident.kit.clikit`, shared with ``ident``): 0 done; 1 a recording that
stopped early (fault, Ctrl-C; the data are kept) or any other dynid error; 2 bad input
(file, flag, config, a trajectory beyond a limit); 130 Ctrl-C outside a recording.
Errors are one sentence on stderr, never a traceback (``DYNID_DEBUG=1`` shows it).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ident.kit import clikit

__all__ = ["build_parser", "main"]


def _config_overrides(args: argparse.Namespace) -> dict[str, Any]:
    return {
        "bus.interface": getattr(args, "interface", None),
        "bus.channel": getattr(args, "channel", None),
        "bus.bitrate": getattr(args, "bitrate", None),
        "cell.rate_hz": getattr(args, "rate", None),
        "cell.sync_producer": getattr(args, "sync_producer", None),
        "sim.preset": getattr(args, "sim_preset", None),
        "cell.positions_only": True if getattr(args, "positions_only", False) else None,
    }


def _load_config(args: argparse.Namespace) -> Any:
    from daq.config import load_config

    return load_config(args.config, os.environ, _config_overrides(args))


def _feedforward(args: argparse.Namespace, cfg: Any) -> Any:
    """``--feedforward`` and its flags over the config's ``[feedforward]`` (None: the
    config's as it is)."""
    import dataclasses

    from daq.errors import InputError

    given = args.feedforward is not None
    if not given and cfg.feedforward.result is None and (
            args.method or args.ff_limit is not None or args.ff_allow_inconsistent):
        raise InputError("--method, --ff-limit and --ff-allow-inconsistent need "
                         "--feedforward RESULT (or [feedforward] result in the config).")
    if not (given or args.method or args.ff_limit is not None or args.ff_allow_inconsistent):
        return None
    ff = cfg.feedforward
    changes: dict[str, Any] = {}
    if given:
        changes["result"] = Path(args.feedforward)
    if args.method:
        changes["method"] = args.method
    if args.ff_limit is not None:
        changes["limit"] = (float(args.ff_limit),)
    if args.ff_allow_inconsistent:
        changes["allow_inconsistent"] = True
    return dataclasses.replace(ff, **changes)


def _cmd_record(args: argparse.Namespace) -> int:
    from daq.recorder import RecordRequest, record

    if not args.sim and (args.sim_seed != 0 or args.sim_start != "rest"):
        raise clikit.UsageError("--sim-seed and --sim-start need --sim.")
    cfg = _load_config(args)
    feedforward = _feedforward(args, cfg)
    req = RecordRequest(
        config=cfg,
        traj=args.traj,
        out=Path(args.out),
        sim=args.sim,
        periods=args.periods,
        candump=Path(args.candump) if args.candump else None,
        inject=tuple(args.inject or ()),
        force=args.force,
        rest_s=args.rest,
        progress=not (args.no_progress or args.quiet),
        sim_seed=args.sim_seed,
        sim_at_start=args.sim_start == "trajectory",
        feedforward=feedforward,
    )

    def notify(line: str) -> None:
        print(f"daq record: {line}", file=sys.stderr, flush=True)

    result = record(req, notify=notify)
    if args.json:
        clikit.emit_json(record_summary(result))
    if result.ok:
        if not args.json:
            print(result.sentence())
        return clikit.EXIT_OK
    print(f"daq record: {result.sentence()}", file=sys.stderr)
    return clikit.EXIT_FAILURE


def record_summary(result: Any) -> dict[str, Any]:
    """``daq record --json``: the figures of the closing sentence (and the rest of the
    :class:`daq.recorder.RecordResult`) as one JSON object."""
    return {
        "ok": result.ok,
        "out": str(result.out),
        "samples": result.rows,
        "stop_reason": result.stop_reason,
        "stop_detail": result.stop_detail,
        "phase_at_stop": result.phase_at_stop,
        "cycles_planned": result.n_cycles_planned,
        "lost_cycles": result.lost_cycles,
        "invalid_rows": result.invalid_rows,
        "journal_kept": None if result.journal_kept is None else str(result.journal_kept),
        "truth": None if result.truth is None else str(result.truth),
        "sentence": result.sentence(),
    }


def _cmd_recover(args: argparse.Namespace) -> int:
    from daq.recover import recover
    from daq.session_writer import session_stop_reason

    out, rows = recover(args.journal, args.out, force=args.force, keep_journal=args.keep_journal)
    kept = "journal kept" if args.keep_journal else "journal removed"
    reason = session_stop_reason(out)
    if rows == 0:
        print(f"{out}: the journal held its header but no sample (the recording stopped "
              f"before its first cycle); wrote an empty session, stop reason {reason}; {kept}.")
    else:
        print(f"{out}: {rows} samples recovered, stop reason {reason}; {kept}.")
    return 0


def _cmd_sim_serve(args: argparse.Namespace) -> int:
    from daq.sim_serve import serve

    cfg = _load_config(args)
    return serve(cfg, host=args.host, port=args.port, inject=tuple(args.inject or ()),
                 seed=args.seed, ready_file=args.ready_file, link=args.link,
                 device_stamps=not args.no_device_stamps)


def _cmd_sim_fleet(args: argparse.Namespace) -> int:
    from daq.sim_fleet import FleetSpec, demo_events, parse_drift, parse_payload, write_fleet

    cfg = _load_config(args)
    events = tuple(parse_drift(t) for t in args.drift or ()) + tuple(
        parse_payload(t) for t in args.payload or ())
    if not events and not args.steady:
        events = demo_events(args.robots, args.days)
    spec = FleetSpec(robots=args.robots, days=args.days, per_day=args.per_day, seed=args.seed,
                     events=events, traj=args.traj, rate_hz=args.sample_rate)
    out = Path(args.out)
    quiet = bool(args.quiet)

    def progress(done: int, total: int) -> None:
        if not quiet and (done == total or done % 10 == 0):
            print(f"daq sim fleet: {done}/{total} sessions", file=sys.stderr, flush=True)

    paths = write_fleet(spec, cfg, out, progress=progress)
    print(f"wrote {len(paths)} sessions of {spec.robots} robot(s) × {spec.days} day(s) under "
          f"{out} (truth and events: {out / 'fleet_truth.json'})")
    for ev in spec.events:
        print(f"  event: {ev}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = clikit.Parser(prog="daq", description="dynid data acquisition: trajectories, "
                      "recording from CiA 402 drives, recovery, the simulated cell, the bus")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=clikit.Parser)
    sub.required = True

    from daq.bus_cli import bus_flags

    def cell_flags(sp: argparse.ArgumentParser) -> None:
        bus_flags(sp)
        sp.add_argument("--rate", type=float, metavar="HZ",
                        help="SYNC rate (one sample per SYNC), Hz")
        sp.add_argument("--inject", action="append", metavar="FAULT",
                        help="simulated fault, e.g. heartbeat_stop:node=2:at=100 (repeatable)")
        sp.add_argument("--sim-preset", choices=("ideal", "realistic"),
                        help="the simulated cell's plant: 'ideal' (the identification "
                        "model exactly) or 'realistic' (friction, ripple, noise and CAD "
                        "effects; drivers.sim.effects); default sim.preset of the config")

    from daq.config import ENV_VARS

    env_help = "environment (flags win, the file loses): " + ", ".join(
        f"{var} ({key})" for var, key in ENV_VARS.items()
    ) + ", DYNID_CONFIG (config file)"
    r = sub.add_parser(
        "record", help="drive a trajectory and record a session", epilog=env_help,
        description="Check a trajectory against the joint position, velocity and "
        "acceleration limits, bring the drives up, approach its start slowly, run it and "
        "record a session (dynid.session/1 Parquet); any fault or Ctrl-C quick-stops every "
        "drive and keeps every sample recorded until then.")
    r.add_argument("--traj", required=True, metavar="NAME|FILE",
                   help="trajectory name (in the config's folder) or file")
    cell_flags(r)
    r.add_argument("--sim", action="store_true", help="record from an in-process simulated cell")
    r.add_argument("--sim-seed", type=int, default=0, metavar="N",
                   help="seed of the simulated cell's measurement noise (0)")
    r.add_argument("--sim-start", choices=("rest", "trajectory"), default="rest",
                   help="where the simulated robot starts: its rest pose (default; a slow "
                   "approach follows) or the trajectory's start pose")
    r.add_argument("--periods", type=int, default=1, metavar="N",
                   help="repeat the trajectory N times (1)")
    r.add_argument("--candump", metavar="FILE",
                   help="also log every frame (.log, .asc or .blf)")
    r.add_argument("--sync-producer", choices=("loop", "bus"),
                   help="who sends the SYNC: the master's loop (default) or the bus's "
                   "periodic sender, the loop following its echo (cell.sync_producer)")
    r.add_argument("--positions-only", action="store_true",
                   help="record drives that send no torque reading (neither 0x6077 nor "
                   "0x6078): positions only, rows invalid (cell.positions_only)")
    r.add_argument("--out", required=True, metavar="FILE",
                   help="session file to write (.parquet)")
    r.add_argument("--feedforward", metavar="RESULT",
                   help="torque feed-forward (0x60B2) from this result.json's model at the "
                   "commanded state ([feedforward] result; off by default)")
    r.add_argument("--method", metavar="M",
                   help="the result's method for --feedforward (default: pc-wls, wls-ga, "
                   "wls, ols, the first present)")
    r.add_argument("--ff-limit", type=float, metavar="FRACTION",
                   help="most |feed-forward| per joint, fraction of the rated torque "
                   "([feedforward] limit, 1.0)")
    r.add_argument("--ff-allow-inconsistent", action="store_true",
                   help="accept a physically inconsistent model for --feedforward")
    r.add_argument("--force", action="store_true", help="replace an existing --out")
    r.add_argument("--rest", type=float, default=0.5, metavar="S",
                   help="rest after the trajectory, s (0.5)")
    r.add_argument("--no-progress", action="store_true",
                   help="no progress bar (-q implies it)")
    r.add_argument("--json", action="store_true",
                   help="print the summary (samples, stop reason, lost cycles, ...) as JSON "
                   "on stdout")
    r.set_defaults(func=_cmd_record)

    rc = sub.add_parser(
        "recover", help="turn a cut journal into a session",
        description="Turn the journal of a crashed or killed recording into a session, "
        "with every sample the journal holds.")
    rc.add_argument("journal", help="the <out>.journal.arrows file")
    rc.add_argument("--out", metavar="FILE",
                    help="session to write (default: the journal's name without suffix)")
    rc.add_argument("--force", action="store_true", help="replace an existing --out")
    rc.add_argument("--keep-journal", action="store_true", help="do not delete the journal")
    rc.set_defaults(func=_cmd_recover)

    sim = sub.add_parser("sim", help="simulated cell",
                         description="The simulated cell (six CiA 402 drives) as a service.")
    simsub = sim.add_subparsers(dest="sim_command", metavar="SIMCOMMAND",
                                parser_class=clikit.Parser)
    simsub.required = True
    sv = simsub.add_parser(
        "serve", help="serve a simulated cell over slcan (or a simlink) on 127.0.0.1",
        description="Serve the simulated cell behind an slcan adapter on "
        "socket://127.0.0.1:PORT, so that a recording can run against it over TCP; with "
        "--link, as the listening end of a simlink on UDP 127.0.0.1:PORT (bus interface "
        "'simlink', channel '127.0.0.1:PORT'), whose frames carry their wire times.")
    cell_flags(sv)
    sv.add_argument("--host", default="127.0.0.1", metavar="ADDR",
                    help="loopback address only (127.0.0.1)")
    sv.add_argument("--port", type=int, default=0, metavar="PORT",
                    help="TCP (UDP with --link) port (0: any free port)")
    sv.add_argument("--link", action="store_true",
                    help="serve a simlink (UDP, wire-time stamps) instead of slcan")
    sv.add_argument("--no-device-stamps", action="store_true",
                    help="slcan: refuse the adapter time stamps (Lawicel Z1), as an adapter "
                         "without them; the recorder then files answers by arrival")
    sv.add_argument("--seed", type=int, default=0, metavar="N",
                    help="random seed of the simulated drives (0)")
    sv.add_argument("--ready-file", metavar="FILE",
                    help="write the port number here once listening")
    sv.set_defaults(func=_cmd_sim_serve)
    sf = simsub.add_parser(
        "fleet", help="write a simulated fleet's sessions offline (no bus)",
        description="Write N robots × M days of contract-valid sessions, each robot with "
        "its own true parameters drawn around the cell's true_params.toml, computed offline "
        "from the simulator's physics (pinocchio inverse dynamics + friction + noise along "
        "the trajectory; no bus, no drive cascade, nominal timing). Without --drift, "
        "--payload or --steady: robot 2's joint2 friction rises 3 %%/day from the middle "
        "day, robot 3 carries a 4 kg tool from two thirds of the days.")
    sf.add_argument("--robots", type=int, required=True, metavar="N", help="robots")
    sf.add_argument("--days", type=int, required=True, metavar="M", help="days")
    sf.add_argument("--per-day", type=int, default=1, metavar="K",
                    help="sessions per robot and day (1)")
    sf.add_argument("--out", required=True, metavar="DIR", help="output folder")
    sf.add_argument("--config", metavar="TOML",
                    help="cell configuration (default: the RH06 fixture cell)")
    sf.add_argument("--traj", default="fourier5", metavar="NAME|FILE",
                    help="trajectory (default fourier5)")
    sf.add_argument("--sample-rate", type=float, metavar="HZ",
                    help="sample rate of the sessions, Hz (default: the cell's SYNC rate)")
    sf.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (0)")
    sf.add_argument("--drift", action="append", metavar="ROBOT:JOINT:DAY:PER_DAY",
                    help="friction of JOINT on ROBOT (1-based) rising PER_DAY (fraction) a "
                    "day from DAY (0-based) on (repeatable)")
    sf.add_argument("--payload", action="append", metavar="ROBOT:DAY:KG",
                    help="a tool of KG on ROBOT's last link from DAY on (repeatable)")
    sf.add_argument("--steady", action="store_true", help="no events at all")
    sf.set_defaults(func=_cmd_sim_fleet)

    from daq import bus_cli
    from daq.traj import cli as traj_cli

    traj_cli.register(sub)
    bus_cli.register(sub)
    return clikit.add_common_flags(p)


def _quiet_thread_errors(args: Any) -> None:
    """Background threads (python-can's notifier when the adapter is gone): one log line,
    not a traceback beside the stop sentence; the recording reports the fault itself."""
    logging.getLogger("daq").debug("thread %s: %s", getattr(args.thread, "name", "?"),
                                   args.exc_value, exc_info=(args.exc_type, args.exc_value,
                                                             args.exc_traceback))


def main(argv: Sequence[str] | None = None) -> int:
    """Exit status: 0 done, 1 runtime failure, 2 bad input, 130 interrupted
    (:func:`ident.kit.clikit.entry`); every error is one sentence on stderr
    (``DYNID_DEBUG=1``: the traceback)."""
    argv = list(sys.argv[1:] if argv is None else argv)

    def run(args: argparse.Namespace) -> int:
        args.argv = argv
        old_hook = threading.excepthook
        if not os.environ.get("DYNID_DEBUG"):
            threading.excepthook = _quiet_thread_errors
        try:
            return int(args.func(args))
        finally:
            threading.excepthook = old_hook

    # a recording handles Ctrl-C itself (a controlled stop): this is before or after one
    return clikit.entry("daq", build_parser, argv, run,
                        interrupted="interrupted (Ctrl-C) before any drive was moving.")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
