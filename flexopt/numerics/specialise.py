"""Per-structure copies of kernel modules, generated into the cache directory and compiled once.

A *kernel module* is an ordinary module of numba functions (``cache=True``)
that imports the kernels it builds on through lines marked ``# specialise``,
for example::

    from ..model import kernels as arm  # specialise

As it stands the module is the generic instance.  :func:`instance` writes a
copy of its source in which every marked import is rebound: either to a
module named in ``bindings``, or, when the imported module is itself a kernel
module, to that module's own copy for the same key.  Each copy is a real file
(``<cache>/generated/<module>__<key>.py``, written atomically) with its own
name, so numba caches its functions on disk like any other module's, and a
later process loads them instead of compiling.  Functions are never closures:
two copies never share a qualified name and a source line in one file.

Numerics knows nothing of what is rebound (the model layer binds the arm's
straight-line terms, :mod:`flexopt.model.unrolled`).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import os
import re
import sys
import tempfile
import threading
from pathlib import Path
from types import ModuleType

from .jitcache import cache_root, module_stamp

__all__ = ["MARK", "generated_dir", "instance", "load_source", "is_kernel_module"]

MARK = "# specialise"
_LOCK = threading.RLock()
_INSTANCES: dict[tuple[str, str], ModuleType] = {}
_FROM = re.compile(r"^(\s*)from\s+(\.*[\w.]*)\s+import\s+(.*)$")
_IMPORT = re.compile(r"^(\s*)import\s+([\w.]+)(\s+as\s+\w+)?(.*)$")


def generated_dir() -> Path:
    """``<cache>/generated``: generated sources (and, in ``__pycache__``, their compiled code)."""
    path = cache_root() / "generated"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def load_source(name: str, text) -> ModuleType:
    """Import ``<generated>/<name>.py`` as ``name``, writing it first (atomically) when it is missing.

    ``text``: the source, or a callable returning it (called only when the file
    is missing).  ``name`` must identify the text (include a hash of what
    generates it): an existing file of that name is trusted.
    """
    with _LOCK:
        if name in sys.modules:
            return sys.modules[name]
        path = generated_dir() / f"{name}.py"
        if not path.exists():
            _write_atomic(path, text() if callable(text) else text)
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise ImportError(f"cannot load {path} as {name}")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod  # numba finds a cached function's module here
        try:
            spec.loader.exec_module(mod)
        except BaseException:
            del sys.modules[name]
            raise
        return mod


def is_kernel_module(module: ModuleType) -> bool:
    """True when the module's source has ``# specialise`` imports."""
    try:
        return MARK in Path(inspect.getfile(module)).read_text()
    except (OSError, TypeError):
        return False


def _absolute(mod_name: str, package: str) -> str:
    return importlib.util.resolve_name(mod_name, package) if mod_name.startswith(".") else mod_name


def instance(module: ModuleType, key: str, bindings: dict[str, str]) -> ModuleType:
    """The copy of kernel module ``module`` for ``key`` with its marked imports rebound.

    ``bindings`` maps absolute module names to the module names that replace
    them; marked imports of other kernel modules are replaced by their own
    instance for the same key and bindings.  ``key`` must identify the
    bindings (it names the files).
    """
    memo = (module.__name__, key)
    with _LOCK:
        if memo in _INSTANCES:
            return _INSTANCES[memo]
        package = module.__package__ or module.__name__.rpartition(".")[0]
        lines = []
        for line in Path(inspect.getfile(module)).read_text().splitlines():
            m = _FROM.match(line)
            if m:
                indent, target, names = m.groups()
                target = _absolute(target, package)
                if MARK in line:
                    names = names.split("#", 1)[0].rstrip()
                    target = _rebind(target, key, bindings)
                line = f"{indent}from {target} import {names}"
            elif MARK in line and (mi := _IMPORT.match(line)):
                indent, target, alias, _ = mi.groups()
                line = f"{indent}import {_rebind(target, key, bindings)}{alias or ''}"
            lines.append(line)
        # the name covers the copy's text (which names the rebound modules) and the module's import closure: a
        # copy never imports an instance made from other sources than its own stamp says
        body = "\n".join(lines)
        stamp = hashlib.sha256((module_stamp(module.__file__) + body).encode()).hexdigest()[:10]
        name = f"{module.__name__.replace('.', '_')}__{key}_{stamp}"
        header = (f"# Generated by flexopt.numerics.specialise from {module.__name__} for {key!r}; "
                  "do not edit.\n")
        inst = load_source(name, header + body + "\n")
        _INSTANCES[memo] = inst
        return inst


def _rebind(target: str, key: str, bindings: dict[str, str]) -> str:
    if target in bindings:
        return bindings[target]
    mod = importlib.import_module(target)
    if is_kernel_module(mod):
        return instance(mod, key, bindings).__name__
    raise ValueError(f"marked import of {target!r} is neither bound nor a kernel module")
