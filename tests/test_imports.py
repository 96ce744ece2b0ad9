"""The package's import graph has no cycles (module-level and function-level imports alike)."""

from __future__ import annotations

import ast
from pathlib import Path

import assemblage

ROOT = Path(assemblage.__file__).resolve().parent
PACKAGE = "assemblage"


def module_name(path: Path) -> str:
    """`assemblage.canvas.mesh` for src/assemblage/canvas/mesh.py; a package is its __init__."""
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    """Every module of the package: {dotted name: file}."""
    return {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def resolve(name: str, known: dict[str, Path]) -> str | None:
    """The package's module that importing `name` runs last: `name` itself if it is a module or
    package, else its longest known prefix (`from a.b import c` where c is a name in a.b)."""
    while name:
        if name in known:
            return name
        name = name.rpartition(".")[0]
    return None


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """Modules of the package that `name` imports anywhere in its file (also inside functions).

    `import a.b` and `from a.b import c` are edges to the module a.b (a package: its __init__),
    and `from a.b import c` also to a.b.c where c is a module. Relative imports are resolved
    against the module's own package.
    """
    is_package = path.name == "__init__.py"
    package = name if is_package else name.rpartition(".")[0]
    targets: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            wanted = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            wanted = [stem] + [
                f"{stem}.{alias.name}" for alias in node.names if f"{stem}.{alias.name}" in known
            ]
        else:
            continue
        for full in wanted:
            if full == PACKAGE or full.startswith(PACKAGE + "."):
                target = resolve(full, known)
                if target is not None:
                    targets.add(target)
    targets.discard(name)
    # A module's own packages are running already when it is imported: no edge of its choosing.
    return {t for t in targets if not name.startswith(t + ".")}


def import_graph() -> dict[str, set[str]]:
    """{module: modules it imports}, for every module of the package."""
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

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
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def a_cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """One closed path through a strongly connected component: [a, b, ..., a]."""
    members = set(component)
    start = component[0]
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    return paths[v] + [start]
                if w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    return component


def test_graph_sees_every_kind_of_import():
    graph = import_graph()
    assert "assemblage.canvas" in graph and "assemblage.gp" in graph  # packages as their __init__
    assert "assemblage.errors" in graph["assemblage.gp.text"]  # module level
    assert "assemblage.library" in graph["assemblage.cli"]  # inside a function


def test_relative_and_package_imports_are_resolved(tmp_path):
    source = tmp_path / "mesh.py"
    source.write_text(
        "from . import base\nfrom .. import errors\nfrom ..render import sheet\n"
        "def f():\n    import assemblage.gp\n    from assemblage.gp.tree import Tree\n"
    )
    known = {
        name: tmp_path
        for name in (
            "assemblage",
            "assemblage.canvas",
            "assemblage.canvas.base",
            "assemblage.errors",
            "assemblage.render",
            "assemblage.render.sheet",
            "assemblage.gp",
            "assemblage.gp.tree",
        )
    }
    assert imports("assemblage.canvas.mesh", source, known) == {
        "assemblage.canvas.base",
        "assemblage.errors",
        "assemblage.render",
        "assemblage.render.sheet",
        "assemblage.gp",
        "assemblage.gp.tree",
    }


def test_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert a_cycle(graph, ["a", "b", "c"]) == ["a", "b", "c", "a"]


def test_no_import_cycles():
    graph = import_graph()
    found = cycles(graph)
    lines = [
        f"{' -> '.join(a_cycle(graph, c))}   (modules of the cycle: {', '.join(c)})" for c in found
    ]
    assert not found, "import cycles:\n" + "\n".join(lines)
