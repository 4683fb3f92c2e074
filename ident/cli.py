"""The ``ident`` command: ``ident run | predict | show | export | fleet``.

Every :class:`ident.errors.InputError` becomes one sentence on stderr and exit
status 2, any other :class:`ident.errors.DynidError` one sentence and exit 1;
neither prints a traceback. Inputs are never overwritten or deleted: outputs go
into the ``--out`` folder (``run``) or the ``--out`` file (``predict``).

Settings precedence: command-line flags, then environment variables
(:data:`ident.config.ENV_VARS`), then the ``--config`` TOML file, then defaults.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Sequence
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from ident.errors import ConfigError, ResultError
from ident.kit import clikit
from ident.kit.atomic import write_atomic

__all__ = ["main"]

log = logging.getLogger("ident")

#: ``ident run``'s friction model without --friction: ``auto``, each joint's model chosen
#: by cross-validation over interleaved blocks (:mod:`ident.estimators.friction_auto`). A fixed
#: model was 1.1-3.1x worse than the best of the options on data nobody had tuned it
#: for; ``--friction sign`` gives the paper's model, ``threshold`` the former default.
DEFAULT_FRICTION = "auto"
#: --ga-* flag -> GASettings field
GA_FLAGS = {
    "seed": "seed",
    "ga_population": "population",
    "ga_generations": "generations",
    "ga_bits": "gene_bits",
    "ga_crossover": "crossover",
    "ga_mutation": "mutation",
    "ga_box": "box",
    "ga_fitness": "fitness",
}
#: preprocessing flag -> PreprocessSettings field
PREP_FLAGS = {
    "cutoff": "cutoff_hz",
    "filter_order": "filter_order",
    "trim": "trim_s",
    "decimate": "decimate",
    "use_drive_velocity": "use_drive_velocity",
    "repair_time_base": "repair_time_base",
}


def _finite(text: str) -> float:
    """A float flag: finite, or argparse's one-sentence complaint."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _lock_arg(text: str) -> tuple[str, float]:
    """``--lock joint6=0.3``: a joint and its locked position (rad, or m)."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected JOINT=POSITION, got {text!r}")
    return name.strip(), _finite(value)


def _locks(pairs: Sequence[tuple[str, float]] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for name, value in pairs or ():
        if name in out:
            raise ConfigError(f"--lock names joint {name!r} twice.")
        out[name] = value
    return out


def _validation_arg(text: str) -> tuple[str, str]:
    label, sep, path = text.partition("=")
    if not sep or not label or not path:
        raise argparse.ArgumentTypeError(f"expected LABEL=FILE, got {text!r}")
    return label, path


class _MethodsAction(argparse.Action):
    """``--methods``: comma-separated (``--methods ols,wls``, repeatable), or today's
    space-separated words (``--methods ols wls``); :func:`_session_from_methods` gives
    back a session file the words swallowed (``--methods ols wls S.parquet``)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        words = [w.strip().lower() for v in values for w in str(v).split(",")]
        if not all(words):
            raise argparse.ArgumentError(self, f"empty method name in {' '.join(values)!r}")
        setattr(namespace, self.dest, [*(getattr(namespace, self.dest, None) or []), *words])
        namespace.methods_last_word = str(values[-1])


def _session_from_methods(args: argparse.Namespace) -> None:
    """The session argument ``--methods`` swallowed when it came before it: the last
    word when it names no method (argparse's ``nargs='+'`` takes every word up to the
    next flag)."""
    from ident.api import ALL_METHODS

    last = getattr(args, "methods_last_word", None)
    if (not args.session and last is not None and "," not in last
            and len(args.methods) > 1 and args.methods[-1] not in ALL_METHODS):
        args.methods.pop()
        args.session = [last]
    if not args.session:
        raise clikit.UsageError(
            "ident run: the following arguments are required: session (see --help)."
        )


def _parser() -> argparse.ArgumentParser:
    ap = clikit.Parser(
        prog="ident", description="Identify a robot's dynamic parameters (OLS, WLS, WLS-GA)."
    )
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True,
                            parser_class=clikit.Parser)

    run = sub.add_parser(
        "run", help="identify from a session and validate",
        description="Identify the dynamic parameters from a session (time-base check and "
        "repair, filter, regressor, base parameters, the chosen estimators), validate on "
        "other sessions, and write result.json, report.md and plots into --out.")
    # nargs="?" only so that a session --methods swallowed can be given back (required)
    run.add_argument("session", nargs="*", help="session file(s) (dynid.session/1 Parquet; "
                     "at least one; several are stacked, each with its own preprocessing)")
    run.add_argument("--robot", metavar="URDF", help="URDF of the robot (default: the RH06 "
                     "fixture)")
    run.add_argument("--out", metavar="DIR",
                     help="output folder (default: ident_<session name>)")
    run.add_argument("--config", metavar="TOML",
                     help="TOML settings file with [preprocess] and [ga] tables")
    run.add_argument("--validate", action="append", default=[], type=_validation_arg,
                     metavar="LABEL=FILE", help="validation session (repeatable)")
    run.add_argument("--lock", action="append", type=_lock_arg, metavar="JOINT=POS",
                     help="lock a model joint the session does not record at POS (rad or m; "
                     "repeatable); without it such a session is refused")
    run.add_argument("--methods", nargs="+", action=_MethodsAction, default=None,
                     metavar="METHOD[,METHOD]",
                     help="methods to run, comma-separated or space-separated: ols wls "
                     "wls-ga pc-wls pc-wls-ga (default: ols,wls,wls-ga)")
    run.add_argument("--cv", type=int, metavar="K", default=0,
                     help="K-fold cross-validation over trajectory periods (K >= 2; with "
                     "--friction auto over its selection's interleaved blocks)")
    run.add_argument("--pc-bound", type=_finite, metavar="FRACTION",
                     help="pc-wls: keep inertial parameters within this fraction of the URDF's")
    run.add_argument("--cutoff", type=_finite, metavar="HZ",
                     help="low-pass cutoff, Hz (default: derived from the trajectory)")
    run.add_argument("--filter-order", type=int, metavar="N",
                     help="Butterworth order (default 4)")
    run.add_argument("--trim", type=_finite, metavar="S",
                     help="seconds trimmed at each segment edge")
    run.add_argument("--decimate", type=int, metavar="K",
                     help="keep every K-th sample after filtering")
    run.add_argument("--use-drive-velocity", action="store_true", default=None,
                     help="take dq from the drive's dq columns instead of differentiating q")
    run.add_argument("--keep-stamps", dest="repair_time_base", action="store_false",
                     default=None, help="use t as recorded: no time-base check and repair")
    run.add_argument("--seed", type=int, metavar="N", help="GA random seed")
    run.add_argument("--ga-population", type=int, metavar="N", help="GA population size")
    run.add_argument("--ga-generations", type=int, metavar="N", help="GA generations")
    run.add_argument("--ga-bits", type=int, metavar="N", help="GA gene length, bits")
    run.add_argument("--ga-crossover", type=_finite, metavar="P",
                     help="GA crossover probability (0..1)")
    run.add_argument("--ga-mutation", type=_finite, metavar="P",
                     help="GA mutation probability (0..1)")
    run.add_argument("--ga-box", type=_finite, metavar="SIGMAS",
                     help="GA search box half-width, in WLS standard deviations")
    run.add_argument("--ga-fitness", choices=("weighted", "unweighted"),
                     help="GA fitness: weighted or unweighted residual norm")
    run.add_argument("--phase", metavar="PHASE",
                     help="use only rows whose 'phase' column has this value "
                     "(daq sessions: trajectory)")
    run.add_argument("--friction", metavar="SPEC",
                     help="friction model: auto (chosen per joint by cross-validation over "
                     "interleaved blocks from the models below; the default), or sign | "
                     "threshold[=v0] | tanh[=v0] (v0 rad/s), plus any of offset, asymmetric, "
                     "stribeck[=vs], comma-separated")
    run.add_argument("--prior-hold", type=_finite, metavar="PCT",
                     help="hold every purely inertial base parameter whose WLS relative "
                     "standard deviation is above PCT %% at the URDF's value (reported as "
                     "base.prior in result.json)")
    run.add_argument("--no-plots", action="store_true", help="skip the PNG figures")

    pr = sub.add_parser(
        "predict", help="predict joint torques of a session from a result",
        description="Predict the joint torques of a session with a method's identified "
        "parameters (and its own friction model): tau<i>_pred is the model at the estimated "
        "states (Coulomb sign of the estimated velocity), tau<i>_pred_filtered the same with "
        "its friction columns low-pass filtered like the measured torque tau<i> (like with "
        "like); the estimated states follow as q<i>_est, dq<i>_est, ddq<i>_est. Prints the RMS "
        "error per joint of both.")
    pr.add_argument("result", help="result.json written by 'ident run'")
    pr.add_argument("session", help="session file")
    pr.add_argument("--method", default="wls-ga", metavar="METHOD",
                    help="method whose parameters to use (default: wls-ga)")
    pr.add_argument("--robot", metavar="URDF",
                    help="URDF (default: the one recorded in the result)")
    pr.add_argument("--out", metavar="FILE",
                    help="predicted.parquet or .csv (default: next to the result)")
    pr.add_argument("--phase", metavar="PHASE",
                    help="use only rows whose 'phase' column has this value")
    pr.add_argument("--lock", action="append", type=_lock_arg, metavar="JOINT=POS",
                    help="locked joint, rad or m (default: the values recorded in the result; "
                    "a different value is refused)")

    ex = sub.add_parser(
        "export", help="write a method's identified inertials into the URDF",
        description="Write a method's identified inertial parameters into a copy of the "
        "robot's URDF (refused for a physically inconsistent solution).")
    ex.add_argument("result", help="result.json written by 'ident run'")
    ex.add_argument("--urdf", required=True, metavar="OUT", help="URDF file to write")
    ex.add_argument("--method", metavar="METHOD",
                    help="method (default: pc-wls, wls-ga, wls, ols: first present)")
    ex.add_argument("--robot", metavar="URDF",
                    help="source URDF (default: the one recorded in the result)")

    sh = sub.add_parser(
        "show", help="print the tables of a result",
        description="Print the tables of a result.json again (as 'ident run' does), or "
        "with --json the same tables as JSON on stdout.")
    sh.add_argument("result", help="result.json")
    sh.add_argument("--json", action="store_true",
                    help="the tables as JSON on stdout: {\"tables\": [{title, header, rows}], "
                    "\"warnings\": [...]}")

    from ident.fleet.cli import add_parser as add_fleet

    add_fleet(sub, _finite, _lock_arg)
    return clikit.add_common_flags(ap)


def _merge(
    cls: type, base: Any, sections: Sequence[dict[str, Any]], where: str
) -> Any:
    """``base`` with the fields in ``sections`` applied in order (later wins)."""
    from ident.bounds import check_setting_types

    names = {f.name for f in fields(cls)}
    values: dict[str, Any] = {}
    for sec in sections:
        for k, v in sec.items():
            if k not in names:
                raise ConfigError(f"{where}: unknown setting {k!r}.")
            values[k] = v
    check_setting_types(cls, values, where)
    try:
        return replace(base, **values)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ConfigError(f"{where}: invalid settings ({exc}).") from exc


def _cmd_run(args: argparse.Namespace) -> int:
    from ident.config import PreprocessSettings, env_overrides, load_config
    from ident.pipeline import METHODS, run

    _session_from_methods(args)
    file_cfg = load_config(args.config) if args.config else {}
    env_cfg = env_overrides()
    given = {a: v for a, v in vars(args).items() if v is not None}
    quiet = bool(args.quiet)
    flags_prep = {f: given[a] for a, f in PREP_FLAGS.items() if a in given}
    prep = _merge(PreprocessSettings, PreprocessSettings(),
                  [file_cfg.get("preprocess", {}), env_cfg.get("preprocess", {}), flags_prep],
                  "settings")
    methods = tuple(args.methods) if args.methods else METHODS
    ga = None
    if "wls-ga" in methods or "pc-wls-ga" in methods:
        from ident.estimators import GASettings

        ga_fields = {f.name for f in fields(GASettings)}
        flags_ga = {f: given[a] for a, f in GA_FLAGS.items() if a in given and f in ga_fields}
        ga = _merge(GASettings, GASettings(),
                    [file_cfg.get("ga", {}), env_cfg.get("ga", {}), flags_ga], "GA settings")
    from ident.estimators.friction_auto import parse_friction_spec

    friction = parse_friction_spec(args.friction or DEFAULT_FRICTION)
    if ga is None and getattr(friction, "stribeck", False) and getattr(friction, "vs", 0) is None:
        from ident.estimators import GASettings

        ga_fields = {f.name for f in fields(GASettings)}
        flags_ga = {f: given[a] for a, f in GA_FLAGS.items() if a in given and f in ga_fields}
        ga = _merge(GASettings, GASettings(),
                    [file_cfg.get("ga", {}), env_cfg.get("ga", {}), flags_ga], "GA settings")
    if ga is not None:
        from ident.bounds import check_ga_work

        check_ga_work(ga)
    sessions = [Path(p) for p in args.session]
    out = Path(args.out) if args.out else Path(f"ident_{sessions[0].stem}")
    result = run(
        sessions if len(sessions) > 1 else sessions[0],
        robot_urdf=args.robot,
        out_dir=out,
        settings=prep,
        validations=args.validate,
        methods=methods,
        ga=ga,
        progress=not quiet,
        plots=not args.no_plots,
        phase=args.phase,
        friction=friction,
        pc_bound=args.pc_bound,
        cv_folds=args.cv,
        locked=_locks(args.lock),
        prior_hold_pct=args.prior_hold,
    )
    if not quiet:
        from ident.report.markdown import tables

        for note in result["session"].get("notes", []):
            print(f"ident: note: {note}", file=sys.stderr)
        for warning in result.get("warnings", []):
            print(f"ident: warning: {warning}", file=sys.stderr)
        print(tables(result))
        print(f"wrote {out / 'result.json'} and {out / 'report.md'}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from ident.model.export import export_urdf

    out = export_urdf(args.result, args.urdf, method=args.method, urdf=args.robot)
    print(f"wrote {out}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from ident.report.markdown import table_data, tables
    from ident.result import read_result

    result = read_result(args.result)
    if args.json:
        clikit.emit_json(table_data(result))
    else:
        print(tables(result), end="")
    return 0


def _cmd_predict(args: argparse.Namespace) -> int:
    import numpy as np

    from ident.kit.paths import check_folder_writable, check_outputs
    from ident.model.design import extended_parameters, predict_both
    from ident.model.robot import load_robot
    from ident.prep.preprocess import plan_preprocess
    from ident.result import locked_of, read_result, settings_of
    from ident.session.stream import open_session

    rpath, spath = Path(args.result), Path(args.session)
    out = Path(args.out) if args.out else rpath.parent / f"predicted_{spath.stem}.parquet"
    if out.suffix.lower() not in (".parquet", ".csv"):
        raise ConfigError(f"{out}: the output must end in .parquet or .csv.")
    inputs = [("result", rpath), ("session", spath)]
    if args.robot:
        inputs.append(("URDF", Path(args.robot)))
    folder = out.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    check_outputs({"prediction (--out)": out}, inputs, writable=False)
    check_folder_writable(folder)
    result = read_result(rpath)
    # the method's own friction model (result 'model' field), evaluated like 'ident run' did
    friction, params, vs = extended_parameters(result, args.method, rpath)
    urdf = args.robot or result["robot"].get("urdf")
    locked = locked_of(result, rpath)
    for name, value in _locks(args.lock).items():
        if name in locked and abs(locked[name] - value) > 1e-12:
            raise ConfigError(
                f"--lock {name}={value:g}: {rpath} was identified with {name} locked at "
                f"{locked[name]:g}; predict with the same value."
            )
        if name not in locked:
            raise ConfigError(f"--lock {name}: {rpath} was identified without locking {name}.")
    robot = load_robot(urdf, joints=result["robot"]["joints"], locked_q=locked)
    if robot.urdf_sha256 != result["robot"].get("urdf_sha256", robot.urdf_sha256):
        log.warning("%s: the URDF differs from the one the result was identified with", urdf)
    session = open_session(spath, robot, phase=args.phase)
    plan = plan_preprocess(session, settings_of(result, rpath))
    if urdf and not args.robot:
        check_outputs({"prediction (--out)": out}, [("URDF", Path(urdf))], writable=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    ss = np.zeros(robot.n)
    ss_model = np.zeros(robot.n)

    def write_blocks(tmp: Path) -> None:
        # block by block, as 'ident run' streams: memory does not grow with the session
        with _BlockWriter(tmp, csv=out.suffix.lower() == ".csv") as writer:
            for block in plan.chunks():
                with np.errstate(over="ignore", invalid="ignore"):
                    model, filt = predict_both(robot, friction, params, vs, block)
                    ss[:] += np.sum((block.tau - filt) ** 2, axis=0)
                    ss_model[:] += np.sum((block.tau - model) ** 2, axis=0)
                if not (np.all(np.isfinite(model)) and np.all(np.isfinite(filt))
                        and np.all(np.isfinite(ss))):
                    raise ResultError(
                        f"{rpath}: the parameters of method {args.method!r} predict torques "
                        "that overflow (not finite); nothing was written."
                    )
                writer.write(block.t, model, block.tau, filtered=filt,
                             states=(block.q, block.dq, block.ddq))

    write_atomic(out, write_blocks)
    rms = np.sqrt(ss / plan.samples)
    rms_model = np.sqrt(ss_model / plan.samples)
    print(f"wrote {out} ({plan.samples} samples): tau<i>_pred is the model at the estimated "
          "states, tau<i>_pred_filtered its friction low-passed like the measured tau<i>")
    print("RMS per joint (N·m), measured minus tau_pred_filtered (like with like, as "
          "'ident run' validates): " + " ".join(f"{x:.4g}" for x in rms))
    print("RMS per joint (N·m), measured minus tau_pred (the model): "
          + " ".join(f"{x:.4g}" for x in rms_model))
    return 0


class _BlockWriter:
    """Appends ``t, tau{i}_pred..., tau{i}...`` blocks to one Parquet or CSV file (then, when
    given, ``tau{i}_pred_filtered`` and the estimated states ``q{i}_est, dq{i}_est,
    ddq{i}_est``)."""

    def __init__(self, path: Path, *, csv: bool) -> None:
        self.path, self.csv = path, csv
        self._parquet: Any = None
        self._text: Any = None

    def __enter__(self) -> _BlockWriter:
        return self

    def write(self, t: Any, pred: Any, tau: Any, *, filtered: Any = None,
              states: Any = None) -> None:
        import pandas as pd

        cols: dict[str, Any] = {"t": t}
        for k in range(pred.shape[1]):
            cols[f"tau{k + 1}_pred"] = pred[:, k]
        for k in range(tau.shape[1]):
            cols[f"tau{k + 1}"] = tau[:, k]
        if filtered is not None:
            for k in range(filtered.shape[1]):
                cols[f"tau{k + 1}_pred_filtered"] = filtered[:, k]
        for name, arr in zip(("q", "dq", "ddq"), states or (), strict=False):
            for k in range(arr.shape[1]):
                cols[f"{name}{k + 1}_est"] = arr[:, k]
        frame = pd.DataFrame(cols)
        if self.csv:
            first = self._text is None
            if first:
                self._text = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115
            frame.to_csv(self._text, index=False, header=first)
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pandas(frame, preserve_index=False)
        if self._parquet is None:
            self._parquet = pq.ParquetWriter(self.path, table.schema)
        self._parquet.write_table(table)

    def __exit__(self, *exc: object) -> None:
        if self._parquet is not None:
            self._parquet.close()
        if self._text is not None:
            self._text.close()


def _cmd_fleet(args: argparse.Namespace) -> int:
    from ident.fleet.cli import run_command

    return run_command(args, _merge, PREP_FLAGS)


def _run_command(args: argparse.Namespace) -> int:
    commands = {"run": _cmd_run, "predict": _cmd_predict, "show": _cmd_show,
                "export": _cmd_export, "fleet": _cmd_fleet}
    return commands[args.command](args)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (:mod:`ident.kit.clikit`: 0 ok, 1 identification or
    other runtime error, 2 bad input, 130 interrupted).

    Unless the environment says otherwise, OpenBLAS runs one thread: the matrices here
    are at most ~100 columns wide, where BLAS threads only contend (on the shared 2-core
    cell PC a 2052 x 84 QR took 4x longer with threads than without).
    """
    import os

    if "numpy" not in sys.modules:  # takes effect only before numpy loads OpenBLAS
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    return clikit.entry("ident", _parser, argv, _run_command, interrupted="interrupted.")


if __name__ == "__main__":
    sys.exit(main())
