"""No import cycles among the project's modules (issue 12).

The graph is read from the source with :mod:`ast`, not by importing: every ``import`` and
``from ... import`` anywhere in a module counts, also under ``if TYPE_CHECKING:`` and inside
functions (a lazy or type-only import hides a cycle, it does not remove it). ``from pkg import
name`` is an edge to ``pkg.name`` when that is a module, else to ``pkg``. Importing a
submodule also runs its packages' ``__init__``; those edges are not counted (a package that
re-exports its submodules would otherwise be a cycle with each of them).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("drivers", "ident", "daq")

#: cycles still there, each with the issue item that removes it; whoever cuts one removes
#: its entry (the test fails on an entry that is no longer a cycle, so none lingers)
KNOWN_CYCLES: dict[frozenset[str], str] = {}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            found[_module_name(path)] = path
    return found


def _resolve(name: str, path: Path, node: ast.ImportFrom) -> str:
    """The absolute module a ``from`` import names (relative imports resolved)."""
    if not node.level:
        return node.module or ""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for _ in range(node.level - 1):
        package = package.rpartition(".")[0]
    return f"{package}.{node.module}" if node.module else package


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (see module docstring)."""
    modules = _modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(name, path, node)
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    targets.append(sub if sub in modules else base)
            graph[name].update(t for t in targets if t in modules and t != name)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[frozenset[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(frozenset(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_walker_finds_a_cycle_through_type_checking_and_lazy_imports() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [frozenset({"a", "b", "c"})]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_holds_every_kind_of_import(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pkg = tmp_path / "drivers"
    (pkg / "sim").mkdir(parents=True)
    for p in ("__init__.py", "sim/__init__.py", "x.py"):
        (pkg / p).write_text("")
    (pkg / "sim" / "cell.py").write_text("from . import faults\n")
    (pkg / "sim" / "faults.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from drivers.sim.cell import C\n"
        "def f():\n    import drivers.x\n")
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    monkeypatch.setitem(globals(), "PACKAGES", ("drivers",))
    graph = import_graph()
    assert graph["drivers.sim.cell"] == {"drivers.sim.faults"}
    assert graph["drivers.sim.faults"] == {"drivers.sim.cell", "drivers.x"}
    assert cycles(graph) == [frozenset({"drivers.sim.cell", "drivers.sim.faults"})]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycle(package: str) -> None:
    found = [c for c in cycles(import_graph()) if any(m.split(".")[0] == package for m in c)]
    unknown = [sorted(c) for c in found if c not in KNOWN_CYCLES]
    assert not unknown, f"import cycles in {package}/: {unknown}"
    gone = [sorted(c) for c in KNOWN_CYCLES
            if next(iter(c)).split(".")[0] == package and c not in found]
    assert not gone, f"no longer cycles, remove them from KNOWN_CYCLES: {gone}"
