"""``ident fleet run | report``: the subcommands, wired into ``ident.cli``.

``run`` prints one line per session that failed (its one sentence) and a closing
summary; its exit status is 0 when every session has a result, 2 when a session was
bad input (a bad file), 1 when one failed otherwise. ``report`` writes the Markdown and
PNG report and prints where, or with ``--json`` the report's data.

Settings precedence as ``ident run``: flags, then ``DYNID_*`` environment, then
``--config`` TOML; the scheduler: ``--scheduler``, then ``DASK_SCHEDULER_ADDRESS``
(Dask's own configuration), else an embedded local cluster.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ident.kit import clikit

__all__ = ["add_parser", "run_command"]


def add_parser(sub: Any, finite: Any, lock_arg: Any) -> None:
    """Add ``fleet`` (with ``run`` and ``report``) to ``ident``'s subparsers."""
    fl = sub.add_parser(
        "fleet", help="identify a plant's sessions on Dask; report each robot's drift",
        description="Identify many robots' sessions on a Dask cluster, keep one result per "
        "session and settings, and watch each joint's friction and inertia drift.")
    fsub = fl.add_subparsers(dest="fleet_command", metavar="FLEETCOMMAND", required=True,
                             parser_class=clikit.Parser)
    r = fsub.add_parser(
        "run", help="identify every new session into a fleet folder",
        description="Identify every session not yet identified with these settings (files, "
        "folders searched for *.parquet, glob patterns) and store each result once, keyed "
        "by the session's SHA-256 and the settings' hash, plus the table fleet.parquet.")
    r.add_argument("sessions", nargs="+", metavar="SESSION",
                   help="session files, folders or glob patterns")
    r.add_argument("--out", required=True, metavar="FLEET", help="fleet folder")
    r.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="Dask scheduler of a real cluster (default: DASK_SCHEDULER_ADDRESS, "
                   "else a local cluster on this machine)")
    r.add_argument("--workers", type=int, metavar="N",
                   help="local cluster: worker processes (default: one per core)")
    r.add_argument("--serial", action="store_true",
                   help="no cluster: identify one session after the other in this process")
    r.add_argument("--robot", metavar="URDF", help="URDF of the robots (default: the RH06)")
    r.add_argument("--config", metavar="TOML", help="TOML settings file ([preprocess], [ga])")
    r.add_argument("--methods", metavar="METHOD[,METHOD]",
                   help="methods, comma-separated (default: wls; the detector uses wls)")
    r.add_argument("--friction", metavar="SPEC",
                   help="friction model as for 'ident run' (default: threshold)")
    r.add_argument("--phase", metavar="PHASE", help="use only rows of this phase")
    r.add_argument("--lock", action="append", type=lock_arg, metavar="JOINT=POS",
                   help="lock a model joint the sessions do not record (repeatable)")
    r.add_argument("--cutoff", type=finite, metavar="HZ", help="low-pass cutoff, Hz")
    r.add_argument("--filter-order", type=int, metavar="N", help="Butterworth order")
    r.add_argument("--trim", type=finite, metavar="S", help="seconds trimmed at segment edges")
    r.add_argument("--decimate", type=int, metavar="K", help="keep every K-th filtered sample")
    r.add_argument("--json", action="store_true", help="the run's summary as JSON on stdout")

    p = fsub.add_parser(
        "report", help="trends, change detection and alarms per robot and joint",
        description="Per robot and joint, the trend of each friction and inertia term with "
        "its uncertainty band, a change detector against the robot's own baseline, alarms "
        "with their evidence: report.md (summary), one page per robot, PNG figures.")
    p.add_argument("fleet", metavar="FLEET", help="fleet folder written by 'ident fleet run'")
    p.add_argument("--out", metavar="DIR", help="report folder (default: FLEET/report)")
    p.add_argument("--method", metavar="METHOD", help="method to judge (default: wls)")
    p.add_argument("--baseline", type=int, metavar="N",
                   help="sessions of each robot taken as its baseline (default 5)")
    p.add_argument("--cusum-k", type=finite, metavar="SIGMA", help="CUSUM reference (0.5)")
    p.add_argument("--cusum-h", type=finite, metavar="SIGMA",
                   help="CUSUM decision interval (10)")
    p.add_argument("--shewhart", type=finite, metavar="SIGMA",
                   help="single-session limit on |z| (6)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--json", action="store_true", help="the report's data as JSON on stdout")


def _settings(args: argparse.Namespace, merge: Any, prep_flags: dict[str, str]) -> Any:
    from ident.config import PreprocessSettings, env_overrides, load_config
    from ident.fleet.settings import DEFAULT_FRICTION, DEFAULT_METHODS, FleetSettings

    file_cfg = load_config(args.config) if args.config else {}
    env_cfg = env_overrides()
    given = {a: v for a, v in vars(args).items() if v is not None}
    flags = {f: given[a] for a, f in prep_flags.items() if a in given}
    prep = merge(PreprocessSettings, PreprocessSettings(),
                 [file_cfg.get("preprocess", {}), env_cfg.get("preprocess", {}), flags],
                 "settings")
    methods = (tuple(m.strip().lower() for m in args.methods.split(",") if m.strip())
               if args.methods else DEFAULT_METHODS)
    ga = None
    if any(m.endswith("-ga") for m in methods):
        from ident.estimators import GASettings

        ga = merge(GASettings, GASettings(),
                   [file_cfg.get("ga", {}), env_cfg.get("ga", {})], "GA settings")
    locked: dict[str, float] = {}
    for name, value in args.lock or ():
        if name in locked:
            from ident.errors import ConfigError

            raise ConfigError(f"--lock names joint {name!r} twice.")
        locked[name] = value
    settings = FleetSettings(methods=methods, friction=args.friction or DEFAULT_FRICTION,
                             preprocess=prep, ga=ga, robot_urdf=args.robot, phase=args.phase,
                             locked=tuple(sorted(locked.items())))
    settings.record()  # every setting checked (methods, friction, URDF) before a cluster
    return settings


def _cmd_run(args: argparse.Namespace, merge: Any, prep_flags: dict[str, str]) -> int:
    from ident.fleet.keys import expand
    from ident.fleet.run import run_fleet
    from ident.fleet.runners import make_runner

    sessions = expand(args.sessions)
    settings = _settings(args, merge, prep_flags)
    quiet = bool(args.quiet)

    def on_record(rec: dict[str, Any]) -> None:
        if not rec["ok"] and not quiet:
            print(f"ident fleet: {rec['sentence']}", file=sys.stderr, flush=True)

    name = "serial" if args.serial else "dask"
    options = {} if args.serial else {"scheduler": args.scheduler, "workers": args.workers}
    with make_runner(name, **options) as runner:
        out = run_fleet(sessions, Path(args.out), settings, runner, on_record=on_record)
    n_input = sum(1 for f in out.failures if f.get("kind") == "input")
    summary = {
        "sessions": out.sessions, "identified": out.identified, "skipped": out.skipped,
        "failed": len(out.failures), "failures": out.failures, "runner": out.runner,
        "seconds": out.seconds, "bookkeeping_s": out.bookkeeping_s,
        "task_seconds": out.task_seconds, "worker_memory_mb": out.worker_memory_mb,
        "table": str(out.table),
    }
    if args.json:
        clikit.emit_json(summary)
    elif not quiet:
        print(f"{out.sessions} session(s): {out.identified} identified, {out.skipped} already "
              f"in {args.out}, {len(out.failures)} failed; on {out.runner} in "
              f"{out.seconds:.1f} s; table {out.table}")
    if out.failures:
        return clikit.EXIT_INPUT if n_input == len(out.failures) else clikit.EXIT_FAILURE
    return clikit.EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from ident.fleet.detect import DetectorSettings
    from ident.fleet.errors import FleetInputError
    from ident.fleet.report import write_fleet_report

    det = DetectorSettings()
    changes = {f: v for f, v in (("baseline", args.baseline), ("k", args.cusum_k),
                                 ("h", args.cusum_h), ("shewhart", args.shewhart))
               if v is not None}
    det = replace(det, **changes)
    if det.baseline < 2 or det.k < 0 or det.h <= 0 or det.shewhart <= 0:
        raise FleetInputError("--baseline must be at least 2 and --cusum-k >= 0, --cusum-h "
                              "and --shewhart positive.")
    fleet = Path(args.fleet)
    out = Path(args.out) if args.out else None
    path, data = write_fleet_report(fleet, out, settings=det, method=args.method,
                                    plots=not args.no_plots)
    if args.json:
        clikit.emit_json(data)
    elif not args.quiet:
        n = sum(len(r["alarms"]) for r in data["robots"])
        print(f"wrote {path}: {len(data['robots'])} robot(s), {n} alarm(s)")
    return clikit.EXIT_OK


def run_command(args: argparse.Namespace, merge: Any, prep_flags: dict[str, str]) -> int:
    """Dispatch ``ident fleet run | report``."""
    if args.fleet_command == "run":
        return _cmd_run(args, merge, prep_flags)
    return _cmd_report(args)
