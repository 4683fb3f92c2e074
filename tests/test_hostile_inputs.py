"""Issue 9: hostile inputs through every subcommand of both CLIs.

Each case asserts the exit status, ONE line on stderr without a traceback, every input
byte-for-byte unchanged (sha256 before and after) and no stray file left behind.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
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
    # issue 19: a result naming one joint six times, a torque no robot has, a following-error
    # window the encoder cannot resolve
    dup = json.loads((out / "result.json").read_text())
    dup["robot"]["joints"] = ["joint1"] * len(dup["robot"]["joints"])
    (d / "dup.json").write_text(json.dumps(dup))
    _huge_torque_session(train, d / "huge_tau.parquet")
    (cell / "fe.toml").write_text(text.replace('channel = "dynid-cell"',
                                               'channel = "dynid-hostile-fe"').replace(
        "following_error_rad = 0.05", "following_error_rad = 1e-12", 1))
    return {"d": d, "cell": cell / "cell.toml", "traj": cell / "short.traj.json",
            "journal": j, "session": train, "result": out / "result.json",
            "huge": d / "huge.json", "loop": d / "loop", "latin1": d / "latin1.toml",
            "deep": d / "deep.traj.json", "wf": d / "wf.traj.json", "folder": d / "folder"}


def _huge_torque_session(src: Path, dst: Path) -> None:
    """``src`` with joint 1's torque 1e308 in every row (metadata kept)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(src)
    i = table.column_names.index("tau1")
    table = table.set_column(i, "tau1", pa.array(np.full(table.num_rows, 1e308)))
    pq.write_table(table, dst)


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
        # issue 19, items 4-6 and 9
        ("ident", lambda w: ["run", str(w["session"]), "--ga-generations", "0", "--out",
                             str(w["d"] / "o")], "generations must be at least 1", 2),
        ("ident", lambda w: ["show", str(w["d"] / "dup.json")], "names joint 'joint1' twice", 2),
        ("ident", lambda w: ["run", str(w["d"] / "huge_tau.parquet"), "--out",
                             str(w["d"] / "o")], "beyond any plausible joint torque", 2),
        ("daq", lambda w: ["record", "--config", str(w["cell"].with_name("fe.toml")), "--sim",
                           "--traj", "short", "--out", str(w["d"] / "x.parquet"),
                           "--no-progress"], "less than one encoder count", 2),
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


# --------------------------------------------------------------- issue 19, items 7, 8 and 10


def test_an_unreadable_session_is_a_permission_sentence(world: dict[str, Path], tmp_path: Path,
                                                        capsys, monkeypatch) -> None:
    locked = tmp_path / "locked.parquet"
    shutil.copy(world["session"], locked)
    locked.chmod(0)
    if os.geteuid() == 0:  # root reads a mode-0 file: arrow's refusal as a user meets it
        import pyarrow.parquet as pq

        def denied(path: Any, *a: Any, **kw: Any) -> Any:
            raise OSError(errno.EACCES, f"Failed to open local file '{path}'. Detail: "
                          "[errno 13] Permission denied")

        monkeypatch.setattr(pq, "ParquetFile", denied)
    code = ident_main(["run", str(locked), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1, err
    assert "cannot be read, permission denied (mode ----------" in lines[0], lines[0]
    assert "not a Parquet file" not in lines[0]


def test_a_garbage_urdf_is_one_sentence_with_the_parser_s_words(world: dict[str, Path],
                                                                 tmp_path: Path, capfd) -> None:
    garbage = tmp_path / "hostname"
    garbage.write_text("cell-pc-7\n")
    code = ident_main(["run", str(world["session"]), "--robot", str(garbage), "--out",
                       str(tmp_path / "o")])
    _, err = capfd.readouterr()  # the descriptors: urdfdom writes to fd 2 itself
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1, err
    assert "cannot parse the URDF" in lines[0] and "the parser said:" in lines[0], lines[0]


_KILL_AT_LINK = """
import os, signal, sys
import daq.journal as j
if sys.argv[2] == "named":
    j.USE_TMPFILE = False
def killed(*a, **kw):
    os.kill(os.getpid(), signal.SIGKILL)
j._link_exclusive = j._link_nameless = killed
j.JournalWriter(sys.argv[1], 6, 500.0)
"""


@pytest.mark.parametrize("how", ["nameless", "named"])
def test_a_kill_while_the_journal_is_created_leaves_no_stray_file(tmp_path: Path,
                                                                  how: str) -> None:
    """SIGKILL right before the header file gets its name: nothing beside the output (a
    nameless file), or, where files cannot be nameless (``named``: no O_TMPFILE, or a
    sandbox whose /proc cannot link them), one stale temporary file that the next writer of
    that output removes (its process is gone)."""
    import subprocess
    import sys

    journal = tmp_path / "k.parquet.journal.arrows"
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", _KILL_AT_LINK, str(journal), how], cwd=root,
                          env={**os.environ, "PYTHONPATH": str(root)}, capture_output=True,
                          timeout=60)
    assert proc.returncode == -9, proc.stderr.decode()
    left = [p.name for p in tmp_path.iterdir()]
    if how == "nameless":  # killed before the link: the file never had a name
        assert left == []
    else:
        assert len(left) == 1 and left[0].startswith(f".{journal.name}.") and \
            left[0].endswith(".tmp"), left
    with JournalWriter(journal, 6, 500.0):
        pass
    assert [p.name for p in tmp_path.iterdir()] == [journal.name]
