"""The tools' import structure (imports inside functions count): MCP tool modules never import each other, the
navigation core imports no tool module, and no two modules of tools/ import each other in a cycle."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TOOL_MODULES = {"tools.execute", "tools.look", "tools.mission", "tools.trajectory", "tools.views", "tools.grounding",
                "tools.ranking", "tools.observe", "tools.registry"}
AGGREGATOR = "tools.registry"  # lists every tool: it imports them all, and no tool imports it


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(source: str, known: set[str]) -> set[str]:
    """The modules of ``known`` that ``source`` imports anywhere (top level, in functions, under TYPE_CHECKING);
    ``from package import name`` counts as an import of ``package.name`` when that is a module."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name:
                out.add(name)
    return out


def import_graph(package: str = "tools") -> dict[str, set[str]]:
    files = sorted((ROOT / package).rglob("*.py"))
    known = {module_name(f) for f in files}
    graph = {}
    for f in files:
        mod = module_name(f)
        parents = {mod.rpartition(".")[0]} if f.name != "__init__.py" else set()
        graph[mod] = imported_modules(f.read_text(), known) - {mod} - parents
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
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
                found.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return found


@pytest.fixture(scope="module")
def graph():
    return import_graph()


def test_tool_modules_do_not_import_each_other(graph):
    bad = {m: sorted(graph[m] & TOOL_MODULES) for m in TOOL_MODULES - {AGGREGATOR} if graph[m] & TOOL_MODULES}
    assert not bad, bad


def test_the_navigation_core_imports_no_tool_module(graph):
    bad = {m: sorted(deps & TOOL_MODULES) for m, deps in graph.items()
           if m.startswith("tools.navigation") and deps & TOOL_MODULES}
    assert not bad, bad


def test_shared_tool_modules_do_not_import_the_core_or_a_tool(graph):
    shared = [m for m in graph if not m.startswith("tools.navigation") and m not in TOOL_MODULES]
    bad = {m: sorted(d for d in graph[m] if d.startswith("tools.navigation") or d in TOOL_MODULES) for m in shared}
    assert not {m: d for m, d in bad.items() if d}, bad


def test_no_import_cycle_in_tools(graph):
    assert cycles(graph) == []


def test_the_check_sees_a_back_edge_and_a_lazy_import():
    """A tool module imported from the core inside a function is caught, and closes a cycle."""
    src = "def f():\n    from tools.look import look_towards\n"
    known = {"tools.look", "tools.navigation.flight"}
    assert imported_modules(src, known) == {"tools.look"}
    assert imported_modules("from tools.navigation import flight\n", known) == {"tools.navigation.flight"}
    assert cycles({"tools.look": {"tools.navigation.flight"}, "tools.navigation.flight": {"tools.look"}}) == \
        [["tools.look", "tools.navigation.flight"]]
