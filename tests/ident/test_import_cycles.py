"""No import cycle inside ``ident``: the import graph, walked with ``ast``, is acyclic.

Every import counts: module level, inside functions (lazy) and under ``TYPE_CHECKING``.
A lazy import only hides a cycle at import time; the two modules still cannot be
understood, tested or moved one without the other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "ident"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(f): f for f in sorted((ROOT / PACKAGE).rglob("*.py"))}


def _resolve(name: str, known: dict[str, Path]) -> str | None:
    """The longest prefix of dotted ``name`` that is a module of the package."""
    parts = name.split(".")
    while parts:
        cand = ".".join(parts)
        if cand in known:
            return cand
        parts.pop()
    return None


def _imports(mod: str, path: Path, known: dict[str, Path]) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".")
                base = base if is_pkg else base[:-1]
                base = base[: len(base) - (node.level - 1)]
                prefix = ".".join([*base, *([node.module] if node.module else [])])
            else:
                prefix = node.module or ""
            # `from ident import plots` imports the module ident.plots
            names = [f"{prefix}.{a.name}" for a in node.names] + [prefix]
        else:
            continue
        for n in names:
            if n == PACKAGE or n.startswith(PACKAGE + "."):
                target = _resolve(n, known)
                if target is not None and target != mod:
                    out.add(target)
    return out


def import_graph() -> dict[str, set[str]]:
    known = _modules()
    graph = {m: _imports(m, p, known) for m, p in known.items()}
    # a package's __init__ is imported by every submodule: only its own imports count
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    comps: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return sorted(comps)


def test_finder_sees_a_cycle() -> None:
    """The checker itself: a two-module and a three-module cycle are found."""
    graph = {"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"e"}, "e": {"c"}, "f": {"a"}}
    assert find_cycles(graph) == [["a", "b"], ["c", "d", "e"]]


def test_graph_sees_lazy_and_type_checking_imports(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    pkg = tmp_path / PACKAGE
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "one.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ident.two import X\n"
    )
    (pkg / "two.py").write_text("def f():\n    from . import one\n")
    monkeypatch.setattr(__import__(__name__, fromlist=["ROOT"]), "ROOT", tmp_path)
    assert find_cycles(import_graph()) == [["ident.one", "ident.two"]]


#: Known cycles still to cut, each with its reason; the test fails when one grows, a new
#: one appears, or one is cut without its entry being removed here (a ratchet).
KNOWN_CYCLES: list[list[str]] = [
    # ``ident.model.load`` (public API: README, ARCHITECTURE) lazily forwards to
    # ``ident.dynmodel.load``, which needs ``ident.model.load_robot``; design and regressor
    # join through dynmodel -> design -> regressor -> model.
    ["ident.design", "ident.dynmodel", "ident.model", "ident.regressor"],
]


def test_no_import_cycle_in_ident() -> None:
    graph = import_graph()
    assert "ident.pipeline" in graph and "ident.session_stream" in graph  # walked at all
    cycles = find_cycles(graph)
    assert cycles == KNOWN_CYCLES, "import cycles inside ident: " + "; ".join(
        " <-> ".join(c) for c in cycles
    )


def test_the_cut_cycles_stay_cut() -> None:
    graph = import_graph()
    assert "ident.pipeline" not in graph["ident.plots"]
    assert "ident.session" not in graph["ident.session_stream"]
    assert "ident.model" not in graph["ident.params"]
    flat = {m for c in find_cycles(graph) for m in c}
    assert not flat & {"ident.pipeline", "ident.plots", "ident.session", "ident.session_stream",
                       "ident.params", "ident.result"}
