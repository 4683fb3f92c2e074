"""The one CLI kit (``ident.kit.clikit``) both commands use: help everywhere, -v/-q with the
same meaning, usage errors printed once, one exit mapping, the BLAS/Arrow environment
set by the entry point before numpy is imported, the --rate spellings."""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from daq.cli import build_parser as daq_parser
from daq.cli import main as daq_main
from ident.cli import _parser as ident_parser
from ident.cli import main as ident_main
from ident.errors import ConfigError, DynidError
from ident.kit import clikit

ROOT = Path(__file__).resolve().parents[1]


def _tree(p: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    for sp, _leaf in clikit.leaf_parsers(p):
        yield sp


def _all_parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    return [(sp.prog, sp) for root in (daq_parser(), ident_parser()) for sp in _tree(root)]


def test_the_tree_walk_finds_every_subcommand() -> None:
    progs = {prog for prog, _ in _all_parsers()}
    assert {"daq", "daq record", "daq recover", "daq sim serve", "daq traj check",
            "daq traj design", "daq traj plot", "daq traj line", "daq traj arc",
            "daq bus scan", "daq bus commission", "daq bus lss", "ident", "ident run",
            "ident predict", "ident show", "ident export"} <= progs


@pytest.mark.parametrize("prog,parser", _all_parsers(), ids=lambda x: str(x))
def test_every_subcommand_has_a_description_and_every_option_help(
    prog: str, parser: argparse.ArgumentParser, capsys: pytest.CaptureFixture[str]
) -> None:
    assert parser.description and len(parser.description) > 20, f"{prog}: no description"
    for action in parser._actions:
        if action.help == argparse.SUPPRESS or isinstance(action, argparse._SubParsersAction):
            continue  # a hidden deprecated alias; sub-commands are checked themselves
        flag = "/".join(action.option_strings) or action.dest
        assert action.help and action.help.strip(), f"{prog} {flag}: no help text"
        takes_value = action.option_strings and action.nargs != 0 and not isinstance(
            action, argparse._VersionAction | argparse._HelpAction)
        if takes_value:  # a value's metavar names its unit or form, never the dest
            assert action.metavar is not None or action.choices, f"{prog} {flag}: no metavar"
        if action.option_strings and "Hz" in action.help:
            assert action.metavar == "HZ", f"{prog} {flag}: a rate without HZ"
        if action.option_strings and re.search(r", s( \(|$)", action.help):
            assert action.metavar == "S", f"{prog} {flag}: seconds without S"
    argv = [*prog.split()[1:], "--help"]
    main = daq_main if prog.startswith("daq") else ident_main
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: {prog}") and parser.description.split()[0] in out


def test_rate_means_the_sync_rate_only() -> None:
    """Where a flag is not the SYNC rate it has its own name; the old ``--rate`` of
    ``traj check`` / ``traj plot`` is a hidden, deprecated alias."""
    for prog, parser in _all_parsers():
        for action in parser._actions:
            if "--rate" in action.option_strings and action.help != argparse.SUPPRESS:
                assert "SYNC" in (action.help or ""), f"{prog} --rate: {action.help}"
    sub = {p: sp for p, sp in _all_parsers()}
    assert "--check-rate" in sub["daq traj check"]._option_string_actions
    assert "--plot-rate" in sub["daq traj plot"]._option_string_actions
    assert "--sample-rate" in sub["daq traj design"]._option_string_actions
    args = daq_parser().parse_args(["traj", "check", "x", "--rate", "50"])
    assert args.check_rate == 50.0 and args.deprecated_flags


def test_deprecated_alias_warns_and_errors_name_the_spelling_used(
    capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING):
        assert daq_main(["traj", "check", "fourier5", "--rate", "0"]) == 2
    assert "--rate (Hz) must be" in capsys.readouterr().err
    assert any("--rate is deprecated" in r.getMessage() for r in caplog.records)
    assert daq_main(["traj", "check", "fourier5", "--check-rate", "0"]) == 2
    assert "--check-rate (Hz) must be" in capsys.readouterr().err


@pytest.mark.parametrize("main,argv,prefix", [
    (ident_main, ["run"], "ident run: "),
    (ident_main, ["fly"], "ident: "),
    (ident_main, ["show"], "ident show: "),
    (daq_main, ["traj", "check"], "daq traj check: "),
    (daq_main, ["record", "--traj"], "daq record: "),
])
def test_usage_error_is_printed_once(main: Any, argv: list[str], prefix: str,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(prefix), err
    root = prefix.split()[0].rstrip(":")
    assert f"{root}: {root}" not in err and f"{root}: {root} " not in err


@pytest.mark.parametrize("argv,level", [
    ([], logging.WARNING), (["-v"], logging.INFO), (["-vv"], logging.DEBUG),
    (["-q"], logging.ERROR), (["--quiet"], logging.ERROR), (["--verbose"], logging.INFO),
])
def test_v_and_q_mean_the_same_on_both_commands(
    argv: list[str], level: int, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    seen: list[int] = []
    monkeypatch.setattr(logging, "basicConfig", lambda **kw: seen.append(kw["level"]))
    # before the command (on the root) and after it (on the sub-command)
    assert daq_main([*argv, "traj", "check", "fourier5"]) == 0
    assert daq_main(["traj", "check", "fourier5", *argv]) == 0
    assert ident_main([*argv, "show", "/nonexistent/result.json"]) == 2
    assert ident_main(["show", "/nonexistent/result.json", *argv]) == 2
    assert seen == [level] * 4
    capsys.readouterr()


def test_quiet_hides_the_record_progress_bar(monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    import daq.recorder as recorder

    seen: list[bool] = []

    def fake_record(req: Any, notify: Any = None) -> Any:
        seen.append(req.progress)
        return recorder.RecordResult(out=req.out, rows=7, stop_reason="completed",
                                     stop_detail="")

    monkeypatch.setattr(recorder, "record", fake_record)
    base = ["record", "--traj", "fourier5", "--out", "x.parquet", "--sim"]
    for argv in (base, [*base, "-q"], ["-q", *base], [*base, "--no-progress"]):
        assert daq_main(argv) == 0
    assert seen == [True, False, False, False]
    capsys.readouterr()


def test_exit_mapping() -> None:
    def fails(exc: BaseException) -> Any:
        def run(args: argparse.Namespace) -> int:
            raise exc
        return run

    def parser() -> argparse.ArgumentParser:
        return clikit.add_common_flags(clikit.Parser(prog="t", description="a test command"))

    cases: list[tuple[BaseException, int]] = [
        (ConfigError("bad"), 2), (DynidError("failed"), 1), (KeyboardInterrupt(), 130),
        (UnicodeDecodeError("utf-8", b"\xff", 0, 1, "bad"), 2),
        (FileNotFoundError(2, "No such file", "x"), 1), (ValueError("bug"), 1),
    ]
    for exc, code in cases:
        assert clikit.entry("t", parser, [], fails(exc)) == code, exc
    assert clikit.entry("t", parser, [], lambda a: 0) == clikit.EXIT_OK
    assert (clikit.EXIT_OK, clikit.EXIT_FAILURE, clikit.EXIT_INPUT,
            clikit.EXIT_INTERRUPTED) == (0, 1, 2, 130)


def test_exit_codes_are_documented_in_the_readme() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme[readme.index("Exit status"):]
    for code in ("`0`", "`1`", "`2`", "`130`"):
        assert code in section[:1200], code


def test_entry_point_sets_blas_and_arrow_environment(monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    for var in clikit.ENV_DEFAULTS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # the user's own value wins
    assert ident_main(["show", "/nonexistent/result.json"]) == 2
    assert os.environ["OPENBLAS_NUM_THREADS"] == "1"
    assert os.environ["ARROW_DEFAULT_MEMORY_POOL"] == "jemalloc"
    assert os.environ["OMP_NUM_THREADS"] == "3"
    capsys.readouterr()


def test_cli_modules_import_no_numpy_before_the_entry_point() -> None:
    """BLAS and Arrow read their variables when numpy / pyarrow load: importing the entry
    point modules must not load them, or the kit would set them too late."""
    code = ("import sys, json, daq.cli, ident.cli\n"
            "print(json.dumps([m for m in ('numpy', 'pyarrow') if m in sys.modules]))")
    env = {k: v for k, v in os.environ.items() if k not in clikit.ENV_DEFAULTS}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True,
                         capture_output=True, text=True).stdout
    assert json.loads(out) == []


def test_traj_check_json_carries_the_table_figures(capsys: pytest.CaptureFixture[str]) -> None:
    assert daq_main(["traj", "check", "fourier5", "--check-rate", "200"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert daq_main(["traj", "check", "fourier5", "--check-rate", "200", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["ok"] is True and data["n_joints"] == 6 and data["check_rate_hz"] == 200.0
    rows = {ln.split()[0]: [float(x) for x in ln.split()[1:]] for ln in table
            if ln.startswith("joint") and not ln.startswith("joint ")}
    assert len(rows) == 6 == len(data["joints"])
    keys = ("q_min_deg", "q_max_deg", "position_margin_pct", "peak_velocity_deg_s",
            "velocity_margin_pct", "peak_acceleration_deg_s2", "acceleration_margin_pct")
    for j in data["joints"]:  # the table prints one decimal
        assert rows[j["joint"]] == [float(f"{j[k]:.1f}") for k in keys]
    worst = next(ln for ln in table if ln.startswith("worst:"))
    assert worst.startswith(f"worst: {data['worst']['joint']} {data['worst']['quantity']} "
                            f"{data['worst']['margin_pct']:.1f}% left")
