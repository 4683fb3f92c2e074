"""Issue 9: hostile inputs through every subcommand of both CLIs.

Each case asserts the exit status, ONE line on stderr without a traceback, every input
byte-for-byte unchanged (sha256 before and after) and no stray file left behind.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from daq.cli import main as daq_main
from daq.journal import JournalWriter
from ident.cli import main as ident_main
from tests.daq.conftest import short_fourier
from tests.daq.helpers import FIXTURES, fake_samples
from tests.ident import simdata

GA = ["--ga-population", "8", "--ga-generations", "2", "--seed", "1"]


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict[str, Path]:
    """A cell folder, a journal, a session, a result: the inputs hostile commands aim at."""
    from daq.traj.io import save_trajectory

    d = tmp_path_factory.mktemp("hostile")
    cell = d / "cell"
    cell.mkdir()
    for f in FIXTURES.iterdir():
        if f.is_file():
            shutil.copy(f, cell / f.name)
    text = (FIXTURES / "cell.toml").read_text()
    (cell / "cell.toml").write_text(text.replace('channel = "dynid-cell"',
                                                 'channel = "dynid-hostile"'))
    save_trajectory(short_fourier(), cell / "short.traj.json")
    j = d / "J.parquet.journal.arrows"
    with JournalWriter(j, 6, 1000.0, header={"session": {"joints": [
            {"name": f"joint{i}"} for i in range(1, 7)]}}) as w:
        for s in fake_samples(300):
            w.append(s)
    sim = simdata.sim_robot()
    train, _ = simdata.write(d / "train.parquet", sim, 3, duration=12.0)
    out = d / "res"
    assert ident_main(["run", str(train), "--out", str(out), *GA, "--quiet", "--no-plots",
                       "--methods", "ols"]) == 0
    huge = json.loads((out / "result.json").read_text())
    for p in huge["methods"]["ols"]["parameters"]:
        for k in p:
            if isinstance(p[k], float):
                p[k] = 1e308
    (d / "huge.json").write_text(json.dumps(huge))
    (d / "loop").symlink_to(d / "loop")
    (d / "latin1.toml").write_bytes("[robot]\nurdf = 'r\xe9.urdf'\n".encode("latin-1"))
    deep = '{"format": "dynid.traj/1", "kind": "sequence", "parts": [' * 5000
    (d / "deep.traj.json").write_text(deep + "{}" + "]}" * 5000)
    wf = json.loads((cell / "short.traj.json").read_text())
    wf["wf"] = 1e-9
    (d / "wf.traj.json").write_text(json.dumps(wf))
    (d / "folder").mkdir()
    (d / "trim_inf.toml").write_text("[preprocess]\ntrim_s = inf\n")
    (d / "ga_huge.toml").write_text("[ga]\ngenerations = 100000000\n")
    (d / "pop_float.toml").write_text("[ga]\npopulation = 1e9\n")
    return {"d": d, "cell": cell / "cell.toml", "traj": cell / "short.traj.json",
            "journal": j, "session": train, "result": out / "result.json",
            "huge": d / "huge.json", "loop": d / "loop", "latin1": d / "latin1.toml",
            "deep": d / "deep.traj.json", "wf": d / "wf.traj.json", "folder": d / "folder"}


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and not p.is_symlink()}


def _cases() -> list[tuple[str, Callable[[dict[str, Path]], list[str]], str, int]]:
    def rec(w: dict[str, Path], *extra: str) -> list[str]:
        return ["record", "--config", str(w["cell"]), "--no-progress", "--sim", *extra]

    return [
        ("daq", lambda w: rec(w, "--traj", str(w["traj"]), "--out", str(w["traj"]), "--force"),
         "would overwrite the trajectory", 2),
        ("daq", lambda w: rec(w, "--traj", "short", "--out", str(w["cell"]), "--force"),
         "would overwrite the cell configuration", 2),
        ("daq", lambda w: rec(w, "--traj", "short", "--out", str(w["folder"])),
         "existing folder", 2),
        ("daq", lambda w: rec(w, "--traj", "short", "--out", str(w["d"] / "x.parquet"),
                              "--rest", "1e9"), "closing rest", 2),
        ("daq", lambda w: rec(w, "--traj", "short", "--out", str(w["d"] / "x.parquet"),
                              "--rate", "1e-3"), "SYNC rate", 2),
        ("daq", lambda w: rec(w, "--traj", "short", "--out", str(w["d"] / "x.parquet"),
                              "--rate", "nan"), "finite", 2),
        ("daq", lambda w: rec(w, "--traj", "short", "--out", str(w["d"] / "x.parquet"),
                              "--periods", "1000000"), "--periods", 2),
        ("daq", lambda w: rec(w, "--traj", "short", "--out", str(w["d"] / "x.parquet"),
                              "--periods", "many"), "invalid int", 2),
        ("daq", lambda w: rec(w, "--traj", str(w["loop"]), "--out", str(w["d"] / "x.parquet")),
         "symbolic links", 2),
        ("daq", lambda w: rec(w, "--traj", str(w["wf"]), "--out", str(w["d"] / "x.parquet")),
         "wf", 2),
        ("daq", lambda w: ["record", "--config", str(w["latin1"]), "--traj", "short",
                           "--out", str(w["d"] / "x.parquet")], "UTF-8", 2),
        ("daq", lambda w: ["record", "--config", str(w["loop"]), "--traj", "short",
                           "--out", str(w["d"] / "x.parquet")], "configuration", 2),
        ("daq", lambda w: ["recover", str(w["journal"]), "--out", str(w["journal"]),
                           "--force"], "would overwrite the journal", 2),
        ("daq", lambda w: ["recover", str(w["session"]), "--out", str(w["d"] / "r.parquet")],
         "journal", 2),
        ("daq", lambda w: ["recover", str(w["loop"])], "journal", 2),
        ("daq", lambda w: ["traj", "check", "short", "--config", str(w["cell"]),
                           "--rate", "0"], "--rate", 2),
        ("daq", lambda w: ["traj", "check", "short", "--config", str(w["cell"]),
                           "--rate", "-1"], "--rate", 2),
        ("daq", lambda w: ["traj", "check", str(w["deep"]), "--config", str(w["cell"])],
         "nested", 2),
        ("daq", lambda w: ["traj", "plot", "short", "--config", str(w["cell"]), "--out",
                           str(w["cell"])], "cell configuration", 2),
        ("daq", lambda w: ["traj", "plot", str(w["traj"]), "--no-tool", "--out",
                           str(w["traj"])], "would overwrite the trajectory", 2),
        ("ident", lambda w: ["run", str(w["session"]), "--trim", "inf", "--out",
                             str(w["d"] / "o")], "finite", 2),
        ("ident", lambda w: ["run", str(w["loop"]), "--out", str(w["d"] / "o")],
         "symbolic links", 2),
        ("ident", lambda w: ["run", str(w["session"]), "--out", "/proc/dynid-out"],
         "not writable", 2),
        ("ident", lambda w: ["run", str(w["cell"]), "--out", str(w["d"] / "o")],
         "cell.toml", 2),
        ("ident", lambda w: ["predict", str(w["result"]), str(w["session"]), "--method",
                             "ols", "--out", str(w["session"])], "would overwrite", 2),
        ("ident", lambda w: ["predict", str(w["result"]), str(w["session"]), "--method",
                             "ols", "--out", "/proc/dynid-p.parquet"], "not writable", 2),
        ("ident", lambda w: ["run", str(w["session"]), "--config", str(w["d"] / "trim_inf.toml"),
                             "--out", str(w["d"] / "o")], "finite", 2),
        ("ident", lambda w: ["run", str(w["session"]), "--config", str(w["d"] / "ga_huge.toml"),
                             "--out", str(w["d"] / "o")], "evaluations", 2),
        ("ident", lambda w: ["run", str(w["session"]), "--config",
                             str(w["d"] / "pop_float.toml"), "--out", str(w["d"] / "o")],
         "whole number", 2),
        ("ident", lambda w: ["run", str(w["session"]), "--lock", "joint6", "--out",
                             str(w["d"] / "o")], "--lock", 2),
        ("ident", lambda w: ["predict", str(w["huge"]), str(w["session"]), "--method", "ols",
                             "--out", str(w["d"] / "p.parquet")], "overflow", 2),
    ]


CASES = _cases()


@pytest.mark.parametrize(("tool", "argv", "words", "status"), CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_hostile_input(world: dict[str, Path], capsys, monkeypatch, tmp_path: Path,
                       tool: str, argv: Callable[[dict[str, Path]], list[str]], words: str,
                       status: int) -> None:
    monkeypatch.setenv("DYNID_LOCK_DIR", str(tmp_path / "locks"))
    before = _hashes(world["d"])
    main: Callable[[Any], int] = daq_main if tool == "daq" else ident_main
    code = main(argv(world))
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == status, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert words in lines[0], lines[0]
    assert _hashes(world["d"]) == before  # inputs unchanged, no stray (partial) file
