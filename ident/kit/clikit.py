"""What the ``daq`` and ``ident`` commands share: one parser class, one set of verbosity
flags, one error-to-exit mapping and one entry point.

Exit status (documented in the README):

====  ==========================================================================
0     done
1     a runtime failure: a recording that stopped early (its data are kept), an
      identification that failed, an I/O error, a bug of ours
2     bad input: a malformed or missing file, a bad flag, a bad setting, a
      trajectory beyond a limit
130   interrupted (Ctrl-C) outside a recording (a recording stops itself in a
      controlled way and ends with 1)
====  ==========================================================================

Every error is one sentence on stderr, never a traceback (``DYNID_DEBUG=1`` shows it).
``-v``/``-q`` mean the same on both commands (:func:`log_level`); ``-q`` also hides
progress bars. This module is imported by ``ident`` and ``daq`` before anything heavy:
it must not import numpy (see :func:`prepare_environment`).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Callable, Iterator, Mapping
from typing import Any, NoReturn

import ident
from ident.errors import DynidError, InputError

__all__ = [
    "EXIT_FAILURE",
    "EXIT_INPUT",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "Parser",
    "UsageError",
    "add_common_flags",
    "add_deprecated_alias",
    "emit_json",
    "entry",
    "leaf_parsers",
    "log_level",
    "one_sentence",
    "prepare_environment",
    "setup_logging",
    "spelling",
]

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_INPUT = 2
EXIT_INTERRUPTED = 130

#: environment defaults set by :func:`prepare_environment` (a user's own value wins)
ENV_DEFAULTS: Mapping[str, str] = {
    # The per-chunk factorisations are small (a few thousand rows x tens of columns):
    # BLAS threads do not speed them up, and OpenBLAS's default (one thread per core it
    # detects, which may be far more than this process may use) slowed 'ident run'
    # 50-fold on a shared 2-core cell PC. So one thread, unless the user chose otherwise.
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    # pyarrow's default allocator (mimalloc) let the resident set grow row group after
    # row group while a long session streamed by (+16 MB over 10 min at 500 Hz, so memory
    # grew with the session); jemalloc hands freed pages back and stays flat.
    "ARROW_DEFAULT_MEMORY_POOL": "jemalloc",
}

#: third-party and driver loggers kept quiet by default: their messages repeat what the
#: final sentence says (SDO aborts while stopping, "all drives quick-stopped" at every
#: end); ``-v`` shows their warnings, ``-vv`` everything
CHATTY_LOGGERS = ("canopen", "can", "drivers")


def prepare_environment() -> None:
    """Set :data:`ENV_DEFAULTS` where the user has not. BLAS and Arrow read these once,
    when numpy / pyarrow are first imported, so this runs at the very start of an entry
    point, before anything imports numpy (both CLI modules import nothing heavy at the
    top; ``tests/test_clikit.py`` checks it)."""
    for var, value in ENV_DEFAULTS.items():
        os.environ.setdefault(var, value)


class UsageError(InputError):
    """A bad command line: argparse's complaint as one sentence, already naming the
    (sub)command, so it is printed as it is (never ``ident: ident: ...``)."""


class Parser(argparse.ArgumentParser):
    """argparse's parser whose ``error`` raises :class:`UsageError` instead of printing
    usage and exiting, so :func:`entry` prints it once with exit status 2."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message} (see --help).")


def one_sentence(exc: BaseException) -> str:
    """``exc``'s message on one line (its class name when it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _subparsers(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    for action in parser._actions:  # argparse has no public walk of its tree
        if isinstance(action, argparse._SubParsersAction):
            yield from dict.fromkeys(action.choices.values())  # aliases once


def leaf_parsers(
    parser: argparse.ArgumentParser,
) -> Iterator[tuple[argparse.ArgumentParser, bool]]:
    """Every parser of the tree, depth first, with whether it is a leaf (has no
    sub-commands of its own)."""
    subs = list(_subparsers(parser))
    yield parser, not subs
    for sp in subs:
        yield from leaf_parsers(sp)


def add_common_flags(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--version`` on the root; ``-v/--verbose`` and ``-q/--quiet`` on the root and on
    every leaf sub-command (``daq -v record`` and ``daq record -v`` both work; a flag
    given to the sub-command wins). Call once the whole tree is built."""
    parser.add_argument("--version", action="version",
                        version=f"%(prog)s (dynid) {ident.__version__}",
                        help="print the version and exit")
    for p, leaf in leaf_parsers(parser):
        if p is not parser and not leaf:
            continue
        # on sub-commands the default is SUPPRESS, so not giving the flag there keeps
        # the root's value instead of overwriting it
        root = p is parser
        p.add_argument("-v", "--verbose", action="count",
                       default=0 if root else argparse.SUPPRESS,
                       help="more log output (-v: info, -vv: debug and every library's)")
        p.add_argument("-q", "--quiet", action="store_true",
                       default=False if root else argparse.SUPPRESS,
                       help="errors only: no warnings, no progress bars")
    return parser


class _DeprecatedAlias(argparse.Action):
    """A hidden old spelling of a flag: stores into the new flag's ``dest`` and leaves a
    note that :func:`entry` logs as a warning."""

    def __init__(self, *args: Any, new_flag: str = "", **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.new_flag = new_flag

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        setattr(namespace, self.dest, values)
        notes = list(getattr(namespace, "deprecated_flags", None) or [])
        notes.append(f"{option_string} is deprecated here, use {self.new_flag}")
        namespace.deprecated_flags = notes
        namespace.flag_spellings = {**(getattr(namespace, "flag_spellings", None) or {}),
                                    self.dest: option_string}


def add_deprecated_alias(parser: argparse.ArgumentParser, old: str, new: str,
                         **kwargs: Any) -> None:
    """Accept ``old`` (hidden from ``--help``) for the already added flag ``new``."""
    dest = next(a.dest for a in parser._actions if new in a.option_strings)
    parser.add_argument(old, dest=dest, action=_DeprecatedAlias, new_flag=new,
                        default=argparse.SUPPRESS, help=argparse.SUPPRESS, **kwargs)


def spelling(args: argparse.Namespace, dest: str, flag: str) -> str:
    """The flag the user typed for ``dest``: ``flag``, or the deprecated alias used (so
    an error names what is on the command line)."""
    return str((getattr(args, "flag_spellings", None) or {}).get(dest, flag))


def log_level(verbose: int = 0, quiet: bool = False) -> int:
    """The log level of ``-v`` (count) and ``-q``: quiet wins (errors only); default
    warnings; ``-v`` info; ``-vv`` debug."""
    if quiet:
        return logging.ERROR
    return {0: logging.WARNING, 1: logging.INFO}.get(verbose, logging.DEBUG)


def setup_logging(prog: str, verbose: int = 0, quiet: bool = False) -> int:
    """Configure the root logger for a command (once per process) and the chatty
    libraries' loggers; returns the level."""
    level = log_level(verbose, quiet)
    where = " %(name)s" if verbose and not quiet else ""  # which library, with -v
    logging.basicConfig(level=level, format=f"{prog}: %(levelname)s{where}: %(message)s")
    chatty = logging.CRITICAL if (quiet or verbose == 0) else (
        logging.WARNING if verbose == 1 else logging.NOTSET)
    for name in CHATTY_LOGGERS:
        logging.getLogger(name).setLevel(chatty)
    return level


def emit_json(data: Any) -> None:
    """``data`` as one JSON document on stdout (``--json``): NaN and infinity, which JSON
    does not have, become ``null``."""
    print(json.dumps(_finite_json(data), indent=2, ensure_ascii=False))


def _finite_json(x: Any) -> Any:
    if isinstance(x, float):
        return x if x == x and x not in (float("inf"), float("-inf")) else None
    if isinstance(x, dict):
        return {str(k): _finite_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_json(v) for v in x]
    return x


def entry(
    prog: str,
    build_parser: Callable[[], argparse.ArgumentParser],
    argv: Any,
    run: Callable[[argparse.Namespace], int],
    *,
    interrupted: str = "interrupted (Ctrl-C).",
) -> int:
    """The one entry point: environment, parse, logging, run, and every error to one
    sentence and its exit status (module docstring). ``run(args)`` returns the status.

    ``DYNID_DEBUG=1`` re-raises instead (the traceback), except for Ctrl-C.
    """
    prepare_environment()  # before build_parser: building it may import numpy
    try:
        args = build_parser().parse_args(argv)
    except UsageError as exc:
        print(one_sentence(exc), file=sys.stderr)
        return EXIT_INPUT
    setup_logging(prog, getattr(args, "verbose", 0) or 0, bool(getattr(args, "quiet", False)))
    for note in getattr(args, "deprecated_flags", None) or ():
        logging.getLogger(prog).warning("%s.", note)
    debug = bool(os.environ.get("DYNID_DEBUG"))
    try:
        return int(run(args))
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except UsageError as exc:  # a sub-command's own late usage complaint
        if debug:
            raise
        print(one_sentence(exc), file=sys.stderr)
        return EXIT_INPUT
    except InputError as exc:
        if debug:
            raise
        print(f"{prog}: {one_sentence(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except DynidError as exc:
        if debug:
            raise
        print(f"{prog}: {one_sentence(exc)}", file=sys.stderr)
        return EXIT_FAILURE
    except (UnicodeError, RecursionError) as exc:
        if debug:
            raise
        print(f"{prog}: bad input ({type(exc).__name__}: {one_sentence(exc)}).",
              file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:
        if debug:
            raise
        name = f"{exc.filename}: " if exc.filename else ""
        print(f"{prog}: {name}{exc.strerror or one_sentence(exc)}.", file=sys.stderr)
        return EXIT_FAILURE
    except Exception as exc:  # a bug of ours: still one sentence, the traceback on request
        if debug:
            raise
        print(f"{prog}: internal error ({type(exc).__name__}: {one_sentence(exc)}); "
              "DYNID_DEBUG=1 shows the traceback.", file=sys.stderr)
        return EXIT_FAILURE
