"""Every Python snippet of the README and of docs/*.md runs as written.

A fenced block tagged ``python`` (or ``py``, ``pycon``) is run in a fresh namespace, in a
folder holding what the snippets name: a recorded-looking session's arrays (``t``, ``q``,
``dq``, ``ddq``, ``tau``: a synthetic six-joint session of the RH06 model, made here) and
the ``result.json`` ``ident run`` writes for it. A snippet that only illustrates (it needs a
cell, or shows a fragment) carries the line ``<!-- snippet: illustrative -->`` right above
its fence; it is compiled, not run. Keep those rare: the test fails where more than a
third of the snippets are.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
ILLUSTRATIVE = "<!-- snippet: illustrative -->"
_FENCE = re.compile(
    r"^(?P<indent>[ \t]*)```(?P<lang>python|py|pycon)[ \t]*\n(?P<body>.*?)^(?P=indent)```",
    re.M | re.S)


def snippets() -> list[tuple[str, str, bool]]:
    """``(where, code, illustrative)`` of every Python block in :data:`DOCS`."""
    out = []
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        for m in _FENCE.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            before = text[:m.start()].rstrip("\n").rsplit("\n", 1)[-1].strip()
            body = "\n".join(ln[len(m["indent"]):] for ln in m["body"].splitlines())
            if m["lang"] == "pycon":
                body = "\n".join(ln[4:] for ln in body.splitlines()
                                 if ln.startswith((">>> ", "... ")))
            out.append((f"{path.relative_to(ROOT)}:{line}", body, before == ILLUSTRATIVE))
    return out


SNIPPETS = snippets()


def test_the_docs_have_snippets_and_few_are_only_illustrative() -> None:
    assert SNIPPETS, "no Python snippet found: the fence pattern no longer matches the docs"
    illustrative = [w for w, _, ill in SNIPPETS if ill]
    assert len(illustrative) * 3 <= len(SNIPPETS), illustrative


@pytest.fixture(scope="module")
def session_folder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    """A folder with ``result.json`` (wls, pc-wls) of a synthetic session, and its arrays."""
    from ident.pipeline import run
    from ident.session.files import write_session
    from tests.ident import simdata

    folder = tmp_path_factory.mktemp("snippets")
    sim = simdata.sim_robot()
    traj = simdata.fourier(sim, 1)
    t = simdata.sample_times(30.0, 200.0)
    frame, _ = simdata.make_frame(sim, traj, t, noise=0.01, seed=1)
    session = folder / "session.parquet"
    write_session(session, frame, simdata.meta_for(sim, traj, 200.0))
    run(session, out_dir=folder / "out", methods=("wls", "pc-wls"), progress=False, plots=False)
    (folder / "result.json").write_bytes((folder / "out" / "result.json").read_bytes())
    q, dq, ddq = traj.sample(t)
    tau = frame[[f"tau{i}" for i in range(1, sim.n + 1)]].to_numpy()
    return folder, {"t": t, "q": q, "dq": dq, "ddq": ddq, "tau": tau}


@pytest.mark.parametrize(("where", "code", "illustrative"), SNIPPETS,
                         ids=[w for w, _, _ in SNIPPETS])
def test_snippet_runs(where: str, code: str, illustrative: bool, session_folder,
                      monkeypatch) -> None:
    compiled = compile(code, where, "exec")
    if illustrative:
        return
    folder, arrays = session_folder
    monkeypatch.chdir(folder)
    namespace = {"__name__": "__snippet__", **{k: v.copy() for k, v in arrays.items()}}
    exec(compiled, namespace)  # the documentation's own code
    if "tau_ff" in namespace:  # the README's feed-forward: the identified model's torque
        tau_ff = np.asarray(namespace["tau_ff"])
        assert tau_ff.shape == arrays["tau"].shape
        rms = np.sqrt(np.mean((tau_ff - arrays["tau"]) ** 2, axis=0))
        assert np.all(rms < 0.2 * np.std(arrays["tau"], axis=0) + 1e-6), rms
    assert os.getcwd() == str(folder)


def test_an_illustrative_mark_is_understood(tmp_path: Path, monkeypatch) -> None:
    doc = tmp_path / "x.md"
    doc.write_text(f"a\n\n{ILLUSTRATIVE}\n```python\ncell.run()\n```\n\n```py\nx = 1\n```\n"
                   "\n  ```pycon\n  >>> y = 2\n  ```\n", encoding="utf-8")
    here = sys.modules[__name__]
    monkeypatch.setattr(here, "DOCS", [doc])
    monkeypatch.setattr(here, "ROOT", tmp_path)
    assert snippets() == [("x.md:4", "cell.run()", True), ("x.md:8", "x = 1", False),
                          ("x.md:12", "y = 2", False)]
