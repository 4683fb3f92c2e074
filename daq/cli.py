"""The ``daq`` command: ``record``, ``recover``, ``sim serve``, ``traj`` and ``bus``.

Exit status: 0 done; 1 a recording that stopped early (fault, Ctrl-C; the data are
kept) or any other dynid error; 2 bad input (file, flag, config, a trajectory beyond
a limit); 130 Ctrl-C outside a recording. Errors are one sentence on stderr, never a
traceback (``DYNID_DEBUG=1`` shows it).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import ident
from ident.errors import DynidError, InputError

__all__ = ["build_parser", "main"]


def _config_overrides(args: argparse.Namespace) -> dict[str, Any]:
    return {
        "bus.interface": getattr(args, "interface", None),
        "bus.channel": getattr(args, "channel", None),
        "bus.bitrate": getattr(args, "bitrate", None),
        "cell.rate_hz": getattr(args, "rate", None),
    }


def _load_config(args: argparse.Namespace) -> Any:
    from daq.config import load_config

    return load_config(args.config, os.environ, _config_overrides(args))


def _cmd_record(args: argparse.Namespace) -> int:
    from daq.recorder import RecordRequest, record

    cfg = _load_config(args)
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
        progress=not args.no_progress,
    )
    def notify(line: str) -> None:
        print(f"daq record: {line}", file=sys.stderr, flush=True)

    result = record(req, notify=notify)
    if result.ok:
        print(result.sentence())
        return 0
    print(f"daq record: {result.sentence()}", file=sys.stderr)
    return 1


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
                 seed=args.seed, ready_file=args.ready_file)


class _UsageError(InputError):
    """A bad command line (argparse's complaint, as one sentence)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise _UsageError(f"{self.prog}: {message} (see --help).")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="daq", description="dynid data acquisition")
    p.add_argument("--version", action="version", version=f"%(prog)s (dynid) {ident.__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    def cell_flags(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--config", help="cell TOML (default $DYNID_CONFIG or fixtures/rh06)")
        sp.add_argument("--interface", help="bus interface (overrides env and file)")
        sp.add_argument("--channel", help="bus channel (overrides env and file)")
        sp.add_argument("--bitrate", type=int, help="bus bitrate, bit/s")
        sp.add_argument("--rate", type=float, help="SYNC rate, Hz")
        sp.add_argument("--inject", action="append", metavar="FAULT",
                        help="simulated fault, e.g. heartbeat_stop:node=2:at=100 (repeatable)")

    from daq.config import ENV_VARS

    env_help = "environment (flags win, the file loses): " + ", ".join(
        f"{var} ({key})" for var, key in ENV_VARS.items()
    ) + ", DYNID_CONFIG (config file)"
    r = sub.add_parser("record", help="drive a trajectory and record a session",
                       epilog=env_help)
    r.add_argument("--traj", required=True, help="trajectory name (in the config's folder) or file")
    cell_flags(r)
    r.add_argument("--sim", action="store_true", help="record from an in-process simulated cell")
    r.add_argument("--periods", type=int, default=1, help="repeat the trajectory N times")
    r.add_argument("--candump", help="also log every frame (.log, .asc or .blf)")
    r.add_argument("--out", required=True, help="session file to write (.parquet)")
    r.add_argument("--force", action="store_true", help="replace an existing --out")
    r.add_argument("--rest", type=float, default=0.5, help="rest after the trajectory, s")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_record)

    rc = sub.add_parser("recover", help="turn a cut journal into a session")
    rc.add_argument("journal", help="the <out>.journal.arrows file")
    rc.add_argument("--out", help="session to write (default: the journal's name without suffix)")
    rc.add_argument("--force", action="store_true", help="replace an existing --out")
    rc.add_argument("--keep-journal", action="store_true", help="do not delete the journal")
    rc.set_defaults(func=_cmd_recover)

    sim = sub.add_parser("sim", help="simulated cell")
    simsub = sim.add_subparsers(dest="sim_command", metavar="SIMCOMMAND", parser_class=_Parser)
    simsub.required = True
    sv = simsub.add_parser("serve", help="serve a simulated cell over slcan on 127.0.0.1")
    cell_flags(sv)
    sv.add_argument("--host", default="127.0.0.1", help="loopback address only")
    sv.add_argument("--port", type=int, default=0, help="TCP port (0: any free port)")
    sv.add_argument("--seed", type=int, default=0)
    sv.add_argument("--ready-file", help="write the port number here once listening")
    sv.set_defaults(func=_cmd_sim_serve)

    try:
        traj_cli = importlib.import_module("daq.traj.cli")
    except ImportError:
        traj_cli = None
    if traj_cli is not None and hasattr(traj_cli, "register"):
        traj_cli.register(sub)
    from daq import bus_cli

    bus_cli.register(sub)
    return p


#: loggers kept quiet by default: their messages repeat what the final sentence says
#: (SDO aborts while stopping, "all drives quick-stopped" at every end); -v shows them
_CHATTY = ("canopen", "can", "drivers")


def _setup_logging(verbose: int) -> None:
    """Default: our warnings only; ``-v``: everyone's warnings; ``-vv``: info."""
    level = logging.INFO if verbose >= 2 else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if verbose == 0:
        for name in _CHATTY:
            logging.getLogger(name).setLevel(logging.CRITICAL)


def _one_sentence(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text


def _quiet_thread_errors(args: Any) -> None:
    """Background threads (python-can's notifier when the adapter is gone): one log line,
    not a traceback beside the stop sentence; the recording reports the fault itself."""
    logging.getLogger("daq").debug("thread %s: %s", getattr(args.thread, "name", "?"),
                                   args.exc_value, exc_info=(args.exc_type, args.exc_value,
                                                             args.exc_traceback))


def main(argv: Sequence[str] | None = None) -> int:
    """Exit status: 0 done, 1 runtime failure, 2 bad input, 130 interrupted; every error is
    one sentence on stderr (``DYNID_DEBUG=1``: the traceback)."""
    debug = bool(os.environ.get("DYNID_DEBUG"))
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as exc:
        print(f"daq: {_one_sentence(exc)}", file=sys.stderr)
        return 2
    args.argv = list(sys.argv[1:] if argv is None else argv)
    _setup_logging(args.verbose)
    old_hook = threading.excepthook
    if not debug:
        threading.excepthook = _quiet_thread_errors
    try:
        return _run(args, debug)
    finally:
        threading.excepthook = old_hook


def _run(args: argparse.Namespace, debug: bool) -> int:
    try:
        return int(args.func(args))
    except InputError as exc:
        if debug:
            raise
        print(f"daq: {_one_sentence(exc)}", file=sys.stderr)
        return 2
    except DynidError as exc:
        if debug:
            raise
        print(f"daq: {_one_sentence(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # a recording handles Ctrl-C itself (a controlled stop): this is before or after one
        print("daq: interrupted (Ctrl-C) before any drive was moving.", file=sys.stderr)
        return 130
    except (UnicodeError, RecursionError) as exc:
        if debug:
            raise
        print(f"daq: bad input ({type(exc).__name__}: {_one_sentence(exc)}).", file=sys.stderr)
        return 2
    except OSError as exc:
        if debug:
            raise
        name = f"{exc.filename}: " if exc.filename else ""
        print(f"daq: {name}{exc.strerror or exc}.", file=sys.stderr)
        return 1
    except Exception as exc:  # a bug of ours: still one sentence, the traceback on request
        if debug:
            raise
        print(f"daq: internal error ({type(exc).__name__}: {_one_sentence(exc)}); "
              "DYNID_DEBUG=1 shows the traceback.", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
