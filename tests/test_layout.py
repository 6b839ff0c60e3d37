"""The package layout: imports point one way (docs/architecture.md).

Every ``import`` and ``from ... import`` of every ``drift/**/*.py`` (those inside functions too) is
read with ``ast``. A node is a subpackage of drift (``mm``, ``lab``, ``studies``, ...) or a
top-level module (``pilco``, ``cache``, ...). The rules:

(a) no import cycle between nodes;
(b) no library module (anything outside ``studies/`` and ``tools/``, except ``drift/__main__.py``)
    imports ``drift.studies`` or ``drift.tools``;
(c) no study imports ``drift.tools``.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import drift

PACKAGE = Path(drift.__file__).resolve().parent
ENTRY = "__main__.py"


def _imports(path: Path) -> list[tuple[int, str]]:
    """``(line, dotted module)`` of every drift import in ``path``; ``from drift import x`` is
    ``drift.x``, a relative import is made absolute."""
    rel = path.relative_to(PACKAGE)
    package = ["drift", *rel.parts[:-1]]
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if module == "drift":
                found += [(node.lineno, f"drift.{a.name}") for a in node.names]
            else:
                found.append((node.lineno, module))
    return [(line, m) for line, m in found if m == "drift" or m.startswith("drift.")]


def _node(module: str) -> str | None:
    """The node of a dotted drift module: its first part below drift (None: drift itself)."""
    parts = module.split(".")
    if len(parts) < 2:
        return None
    name = parts[1]
    if (PACKAGE / name).is_dir() or (PACKAGE / f"{name}.py").is_file():
        return name
    return None     # a name of drift/__init__.py


def _file_node(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _sources() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def import_graph() -> dict[str, dict[str, list[str]]]:
    """node -> imported node -> the imports that make the edge (``"file:line module"``)."""
    graph: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for path in _sources():
        src = _file_node(path)
        graph[src]
        for line, module in _imports(path):
            dst = _node(module)
            if dst is not None and dst != src:
                graph[src][dst].append(f"drift/{path.relative_to(PACKAGE).as_posix()}:{line} "
                                       f"imports {module}")
    return graph


def find_cycles(graph) -> list[list[str]]:
    """Every strongly connected component of more than one node (Tarjan), each as a cycle through
    its nodes ``[a, b, ..., a]``; ``graph``: node -> iterable of nodes."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    nodes = set(graph) | {d for ds in graph.values() for d in ds}

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return [_cycle_in(graph, set(c)) for c in components]


def _cycle_in(graph, component: set[str]) -> list[str]:
    """One cycle through the first node of a strongly connected component (breadth-first)."""
    start = min(component)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph.get(v, ())):
                if w == start:
                    return paths[v] + [start]
                if w in component and w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"{sorted(component)} is not strongly connected")


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": ["b"], "b": ["c"], "c": ["a", "d"], "d": [], "e": ["d"]}
    assert find_cycles(graph) == [["a", "b", "c", "a"]]
    assert find_cycles({"x": ["y"], "y": ["x"], "z": ["z"]}) == [["x", "y", "x"]]
    assert find_cycles({"a": ["b"], "b": ["c"], "c": []}) == []


def test_the_import_graph_is_read():
    graph = import_graph()
    # imports inside functions count too (drift/gp/regression.py imports it in a function)
    assert "benchcase" in graph["gp"]
    assert "simcar" in graph["lab"] and "lab" in graph["studies"]


def test_no_import_cycle_between_subpackages_and_modules():
    graph = import_graph()
    cycles = find_cycles(graph)
    lines = []
    for cycle in cycles:
        lines.append("cycle: " + " -> ".join(cycle))
        for a, b in zip(cycle, cycle[1:]):
            lines += [f"  {a} -> {b}: {why}" for why in graph[a][b]]
    assert not cycles, "\n".join(lines)


def test_the_library_imports_no_study_or_tool_and_studies_no_tool():
    bad = []
    for path in _sources():
        rel = path.relative_to(PACKAGE).as_posix()
        layer = rel.split("/")[0] if "/" in rel else None
        if rel == ENTRY or layer == "tools":
            continue
        forbidden = ("tools",) if layer == "studies" else ("studies", "tools")
        for line, module in _imports(path):
            if _node(module) in forbidden:
                bad.append(f"drift/{rel}:{line} imports {module} "
                           f"({'a study' if layer == 'studies' else 'the library'} must not import "
                           f"drift.{_node(module)})")
    assert not bad, "\n".join(bad)
