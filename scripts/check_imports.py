#!/usr/bin/env python
"""Check the import structure of the ``flexopt`` package (read by ``ast``; nothing is imported or run).

Three findings, each listed with its module and line:

private
    A private name (``_x``, not a dunder) taken from another ``flexopt`` module: ``from a import _x``,
    ``mod._x`` where ``mod`` names an imported ``flexopt`` module or a class taken from one, or
    ``obj._x`` on any other object when ``_x`` is defined by a class of another module only.
circles
    Import circles between modules of ``flexopt``, counting every import statement wherever it stands
    (inside a function or an ``if TYPE_CHECKING:`` block too). ``from pkg import sub`` is an edge to the
    submodule ``pkg.sub``; a package's ``__init__`` is a module like any other.
layers
    An import running up the layer order (``LAYERS``): a module may import its own layer and those below.

Run ``python scripts/check_imports.py`` to print the findings (exit status 1 when there are any);
``tests/test_structure.py`` asserts them.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "flexopt"

#: The layers from the bottom up; a module may import from its own layer and any layer listed before it.
LAYERS: tuple[str, ...] = ("diagnostics", "numerics", "model", "trajectories", "control", "simulation",
                           "solvers", "planners", "studies", "reports", "cli")


@dataclass(frozen=True)
class Finding:
    """One finding: the importing module, the line, and what it imports."""

    module: str
    line: int
    target: str

    def __str__(self) -> str:
        return f"{self.module}:{self.line}: {self.target}"


def module_names(package: Path = PACKAGE) -> dict[str, Path]:
    """Map every module's dotted name (a package's ``__init__`` under the package's name) to its file."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_package(name: str, modules: dict[str, Path]) -> bool:
    return modules[name].name == "__init__.py"


def _resolve(module: str, node: ast.ImportFrom, modules: dict[str, Path]) -> str:
    """The absolute module name an ``ImportFrom`` reads from."""
    if not node.level:
        return node.module or ""
    base = module.split(".")
    if not _is_package(module, modules):
        base = base[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@dataclass(frozen=True)
class _Import:
    module: str     # the importing module
    line: int
    target: str     # the flexopt module imported (edge of the graph)
    name: str       # the name taken (or "" for a plain ``import``)
    alias: str      # the local name bound ("" when nothing usable is bound)


def imports(modules: dict[str, Path] | None = None) -> list[_Import]:
    """Every import of a ``flexopt`` module by a ``flexopt`` module, at any depth of the code."""
    modules = module_names() if modules is None else modules
    found = []
    for module, path in modules.items():
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in modules:
                        found.append(_Import(module, node.lineno, a.name, "", a.asname or ""))
            elif isinstance(node, ast.ImportFrom):
                source = _resolve(module, node, modules)
                if source not in modules:
                    continue
                for a in node.names:
                    sub = f"{source}.{a.name}"
                    target = sub if sub in modules else source
                    found.append(_Import(module, node.lineno, target, "" if target == sub else a.name,
                                         a.asname or a.name))
    return found


def private_imports(modules: dict[str, Path] | None = None) -> list[Finding]:
    """Private names taken from another module: imported by name, or read as an imported module's attribute."""
    modules = module_names() if modules is None else modules
    all_imports = imports(modules)
    out = []
    for imp in all_imports:
        if imp.target != imp.module and _private(imp.name):
            out.append(Finding(imp.module, imp.line, f"{imp.target}.{imp.name}"))
    aliases: dict[str, dict[str, str]] = {}
    for imp in all_imports:
        if imp.alias:  # an imported module, or a class or function taken from one
            aliases.setdefault(imp.module, {})[imp.alias] = imp.target
    for module, names in aliases.items():
        tree = ast.parse(modules[module].read_text())
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in names and _private(node.attr) and names[node.value.id] != module):
                out.append(Finding(module, node.lineno, f"{names[node.value.id]}.{node.attr}"))
    out += _private_attributes(modules)
    return sorted(set(out), key=lambda f: (f.module, f.line, f.target))


def _class_privates(tree: ast.AST) -> set[str]:
    """The private attributes the classes of a module define: methods, class names and ``self._x = ...``."""
    names = set()
    for cls in ast.walk(tree):
        if not isinstance(cls, ast.ClassDef):
            continue
        for node in ast.walk(cls):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and _private(node.name):
                names.add(node.name)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store) and _private(node.id):
                names.add(node.id)
            elif (isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) and _private(node.attr)
                  and isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
                names.add(node.attr)
    return names


def _private_attributes(modules: dict[str, Path]) -> list[Finding]:
    """``obj._x`` (``obj`` not ``self``/``cls``) where ``_x`` is defined by a class of another module only."""
    trees = {m: ast.parse(p.read_text()) for m, p in modules.items()}
    defined = {m: _class_privates(t) for m, t in trees.items()}
    out = []
    for module, tree in trees.items():
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and _private(node.attr)):
                continue
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            if node.attr in defined[module]:
                continue
            owners = sorted(m for m, names in defined.items() if node.attr in names)
            if owners:
                out.append(Finding(module, node.lineno, f"{'|'.join(owners)}:.{node.attr}"))
    return out


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def circles(modules: dict[str, Path] | None = None) -> list[tuple[str, ...]]:
    """The import circles: each strongly connected set of two or more modules, sorted."""
    graph: dict[str, set[str]] = {}
    for imp in imports(modules):
        if imp.target != imp.module:
            graph.setdefault(imp.module, set()).add(imp.target)
    return sorted(tuple(sorted(c)) for c in _strongly_connected(graph) if len(c) > 1)


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm, iterative."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    nodes = set(graph) | {t for ts in graph.values() for t in ts}
    for start in sorted(nodes):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.get(start, ()))))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    out.append(comp)
    return out


def layer(module: str) -> int | None:
    """The position of a module's layer in :data:`LAYERS` (``None`` for the package root)."""
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 else None


def layer_violations(modules: dict[str, Path] | None = None) -> list[Finding]:
    """Imports from a higher layer than the importing module's."""
    out = []
    for imp in imports(modules):
        low, high = layer(imp.module), layer(imp.target)
        if low is not None and high is not None and high > low:
            out.append(Finding(imp.module, imp.line, imp.target))
    return out


def main() -> int:
    """Print every finding; exit status 1 when there is any."""
    private, circ, layers = private_imports(), circles(), layer_violations()
    for f in private:
        print(f"private  {f}")
    for c in circ:
        print(f"circle   {' <-> '.join(c)}")
    for f in layers:
        print(f"layer    {f}")
    print(f"{len(private)} private imports, {len(circ)} circles, {len(layers)} layer violations")
    return 1 if (private or circ or layers) else 0


if __name__ == "__main__":
    sys.exit(main())
