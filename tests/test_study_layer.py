"""The study layer's shape (issue 21): no import circle between its modules, not even through an import
inside a function, and no private name imported from another module."""

from __future__ import annotations

import ast
from pathlib import Path

import flexopt

PACKAGE = Path(flexopt.__file__).resolve().parent
STUDIES = PACKAGE / "studies"


def _module(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(name: str) -> bool:
    base = PACKAGE.parent.joinpath(*name.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _imports(path: Path):
    """(imported module, names) of every ``from ... import`` and ``import`` in the file, at any depth."""
    me = _module(path)
    pkg = me if path.name == "__init__.py" else me.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if isinstance(node, ast.ImportFrom):
            base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            for a in node.names:
                sub = f"{mod}.{a.name}"
                yield (sub, ()) if _is_module(sub) else (mod, (a.name,))
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, ()


def _graph() -> dict[str, set[str]]:
    files = sorted(STUDIES.rglob("*.py"))
    mods = {_module(f) for f in files}
    return {_module(f): {m for m, _ in _imports(f) if m in mods and m != _module(f)} for f in files}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_checker_sees_a_circle_through_a_function_import():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(g) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle_in_the_studies_layer():
    """``bounds -> robustness -> runner -> bounds`` and its like are gone (the package ``__init__`` aside:
    it imports the public API, and no module imports it)."""
    graph = _graph()
    graph.pop("flexopt.studies", None)
    assert "flexopt.studies.runner" in graph and graph["flexopt.studies.runner"]
    assert _cycles(graph) == []


def test_no_private_name_is_imported_from_another_module():
    bad = [f"{_module(f)}: {mod}.{name}" for f in sorted(STUDIES.rglob("*.py")) for mod, names in _imports(f)
           for name in names if name.startswith("_") and not name.startswith("__") and mod.startswith("flexopt")]
    assert bad == []
