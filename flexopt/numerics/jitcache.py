"""Where flexopt's compiled kernels are cached: per user, persistent, safe under concurrent processes.

Every numba kernel of flexopt is a module-level function compiled with
``cache=True`` through :func:`njit` below; none closes over per-structure
code (the arm's structure is data, :mod:`flexopt.model.layout`), so one
compilation serves every arm and every later process loads it from disk.

The cache lives in ``$FLEXOPT_CACHE/numba`` (default ``~/.cache/flexopt/numba``),
not next to the sources: it is per user and survives reinstalls.  numba
writes each index and data file to a unique temporary name and renames it
into place (``os.replace``), so processes that populate the cache at the
same time never see a partial file; the worst case is that both compile.

Functions as arguments: numba lowers a jit function used as a VALUE (e.g.
``dop853_solve(rhs, ...)`` with ``rhs`` a global) as the address of the Python
dispatcher object, which makes the caller uncacheable.  :func:`static` wraps a
jit function for exactly that use: typed as the function (calls resolve at
compile time, as before), lowered as nothing, so the caller caches.

Freshness: numba checks only the source file of the function it loads, but a
cached kernel embeds the machine code of every kernel it calls (the
integrator, the model, the trajectory evaluation) and the constants it reads
(e.g. the parameter layout).  The stamp used here is therefore a hash of the
function's module AND of every flexopt module it imports, transitively
(:func:`module_stamp`), and of the numba version: editing any module a kernel
builds on invalidates it, never serving stale code.

Parallel kernels (``prange``, e.g. :func:`flexopt.simulation.compiled.zoh_batch`)
run on numba's ``forksafe`` threading layer unless ``NUMBA_THREADING_LAYER``
says otherwise: the study backends fork worker processes after warming the
kernels in the parent, and a child of a process that has started GNU OpenMP
(numba's default ``omp`` layer here) is killed on its first parallel call.
The fork-safe layer without TBB is ``workqueue``, which must not be entered
by two threads at once: callers serialise their parallel calls (a lock).
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
from pathlib import Path

import numba
from numba import types
from numba.core.imputils import lower_constant
from numba.extending import models, register_model, typeof_impl

from .paths import cache_root, numba_cache_dir

__all__ = ["njit", "static", "cache_root", "numba_cache_dir", "module_stamp", "import_closure", "LOCATOR_INSTALLED"]

_PACKAGE = Path(__file__).resolve().parents[1]

if not os.environ.get("NUMBA_THREADING_LAYER"):
    numba.config.THREADING_LAYER = "forksafe"  # type: ignore[attr-defined]  # (numba.config is filled at run time)


def _module_file(name: str, package: Path = _PACKAGE) -> Path | None:
    """The source file of flexopt module ``name`` (a package's __init__), or None outside flexopt."""
    parts = name.split(".")
    if parts[0] != package.name:
        return None
    base = package.joinpath(*parts[1:])
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return cand
    return None


_FROM = re.compile(r"^[ \t]*from[ \t]+(\.*[\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#]*)", re.M)
_IMPORT = re.compile(r"^[ \t]*import[ \t]+([\w.]+(?:[ \t]*,[ \t]*[\w.]+)*)", re.M)


@functools.lru_cache(maxsize=None)
def _imports(path: Path, mtime_ns: int, package: Path = _PACKAGE) -> tuple[Path, ...]:
    """flexopt modules imported by the file at ``path`` (absolute or relative imports; a text scan, so an
    import in a docstring counts too: the closure can only be larger than the true one)."""
    rel = path.relative_to(package)
    pkg = [package.name] + list(rel.parent.parts)
    text = path.read_text()
    out = set()
    for m in _FROM.finditer(text):
        target, names = m.group(1), m.group(2)
        level = len(target) - len(target.lstrip("."))
        base = pkg[:len(pkg) - level + 1] if level else []
        mod = ".".join(base + ([target.lstrip(".")] if target.lstrip(".") else []))
        for a in names.strip("()").replace("\n", " ").split(","):
            a = a.split(" as ")[0].strip()
            if a:  # "from pkg import submodule" depends on the submodule only
                out.add(_module_file(f"{mod}.{a}", package) or _module_file(mod, package))
    for m in _IMPORT.finditer(text):
        out.update(_module_file(a.strip(), package) for a in m.group(1).split(","))
    return tuple(sorted(p for p in out if p is not None and p != path))


_STAMPS: dict[Path, tuple[tuple, str]] = {}


def import_closure(path, package=None) -> tuple[Path, ...]:
    """The source file ``path`` and every module of the flexopt package it imports, transitively (sorted).

    ``package``: the package directory (default: this flexopt; a copy of the tree for tests).  Imports
    inside functions count; so does an import written in a docstring (a text scan: never smaller than
    the true closure).
    """
    package = _PACKAGE if package is None else Path(package).resolve()
    path = Path(path).resolve()
    seen: set[Path] = set()
    todo = [path]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        todo.extend(_imports(f, f.stat().st_mtime_ns, package))
    return tuple(sorted(seen))


def module_stamp(path) -> str:
    """Hash of a flexopt source file and of every flexopt module it imports, transitively (+ numba version).

    Memoised per file while none of the files changes (size and mtime): numba asks for it once per
    cached function, at import.
    """
    path = Path(path).resolve()
    files = list(import_closure(path))
    key = tuple((f, f.stat().st_mtime_ns, f.stat().st_size) for f in files)
    hit = _STAMPS.get(path)
    if hit is not None and hit[0] == key:
        return hit[1]
    h = hashlib.sha256(numba.__version__.encode())
    for f in files:
        h.update(str(f.relative_to(_PACKAGE)).encode())
        h.update(_file_hash(f, f.stat().st_mtime_ns, f.stat().st_size))
    stamp = h.hexdigest()
    _STAMPS[path] = (key, stamp)
    return stamp


@functools.lru_cache(maxsize=None)
def _file_hash(path: Path, mtime_ns: int, size: int) -> bytes:
    return hashlib.sha256(path.read_bytes()).digest()


def _install_locator() -> bool:
    try:
        from numba.core import caching
        base = caching._CacheLocator
        mixin = caching._SourceFileBackedLocatorMixin
        impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl")  # its name in older numba
        classes = impl._locator_classes
    except (ImportError, AttributeError):  # pragma: no cover - other numba internals: numba's default cache
        return False

    class FlexoptCacheLocator(mixin, base):  # type: ignore[misc, valid-type]  # numba's classes, found at run time
        """numba cache locator for flexopt's own source files (see the module docstring)."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            rel = Path(py_file).resolve().relative_to(_PACKAGE)
            self._cache_path = str(numba_cache_dir() / rel.parent)

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return module_stamp(self._py_file)

        @classmethod
        def from_function(cls, py_func, py_file):
            try:
                Path(py_file).resolve().relative_to(_PACKAGE)
            except ValueError:
                return None
            return super().from_function(py_func, py_file)

    if not any(getattr(c, "__name__", "") == "FlexoptCacheLocator" for c in classes):
        classes.insert(0, FlexoptCacheLocator)
    return True


#: False when numba's cache internals differ from the ones known here (numba's default cache is used then)
LOCATOR_INSTALLED = _install_locator()


def njit(fn=None, **options):
    """``numba.njit(cache=True, ...)``: compiled once, cached in :func:`numba_cache_dir`."""
    options.setdefault("cache", True)
    if fn is None:
        return lambda f: numba.njit(**options)(f)
    return numba.njit(**options)(fn)


class _StaticFunctionType(types.Dispatcher):
    """Type of a :func:`static` jit function: the dispatcher's type, with no run-time value."""

    def __init__(self, dispatcher):
        super().__init__(dispatcher)
        self.name = f"static({dispatcher})"


register_model(_StaticFunctionType)(models.OpaqueModel)


@lower_constant(_StaticFunctionType)
def _lower_static(context, builder, ty, pyval):
    return context.get_dummy_value()


class StaticFunction:
    """A jit function to pass to other jit functions from cached code (see :func:`static`)."""

    __slots__ = ("dispatcher",)

    def __init__(self, dispatcher):
        self.dispatcher = dispatcher

    def __repr__(self) -> str:
        return f"static({self.dispatcher.__name__})"


@typeof_impl.register(StaticFunction)
def _typeof_static(val, c):
    return _StaticFunctionType(val.dispatcher)


def static(dispatcher) -> StaticFunction:
    """``dispatcher`` as a compile-time function argument: ``dop853_solve(static(rhs), ...)`` inside a
    cached kernel stays cacheable (module docstring)."""
    return StaticFunction(dispatcher)
