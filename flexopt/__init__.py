"""flexopt: rest-to-rest motion of planar multi-link flexible manipulators through backward recursion."""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types
from typing import Any, Callable

__version__ = "0.1.0"


def lazy_exports(package: str, exports: dict[str, tuple[str, ...]]) -> tuple[Callable[[str], Any],
                                                                            Callable[[], list[str]]]:
    """A package's module-level ``__getattr__`` and ``__dir__`` (PEP 562) that import its public names on use.

    ``from flexopt.planners import MinTimeProblem`` imports :mod:`flexopt.planners.min_time` then, not when
    another submodule of the package is imported (``import flexopt.planners.result`` no longer loads Pyomo),
    so the command line starts without the layers a command does not use.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    exports : dict
        Relative submodule name (``".collocation"``) -> the public names it defines. Each package also lists
        them in an ``if TYPE_CHECKING:`` import block, for the type checker and ``scripts/check_imports.py``.

    Returns
    -------
    (__getattr__, __dir__)
        ``__getattr__`` imports the submodule that defines a name, caches the name in the package and
        returns it; a submodule's own name imports that submodule; anything else raises AttributeError.

    Notes
    -----
    A public name may be the name of the submodule that defines it (``flexopt.control.feedforward``, the
    function of :mod:`flexopt.control.feedforward`). The import system binds every submodule it loads to its
    package's attribute of that name; the package (its class is set here) keeps the public object there
    instead, whichever is imported first, as an eager ``from .feedforward import feedforward`` did.
    """
    where = {name: module for module, names in exports.items() for name in names}

    class LazyPackage(types.ModuleType):
        def __setattr__(self, name: str, value: Any) -> None:
            if isinstance(value, types.ModuleType) and where.get(name) == "." + name:
                value = getattr(value, name)  # the submodule has run: its public object of the same name
            super().__setattr__(name, value)

    sys.modules[package].__class__ = LazyPackage

    def __getattr__(name: str) -> Any:
        pkg = importlib.import_module(package)
        module = where.get(name)
        if module is not None:
            value = getattr(importlib.import_module(module, package), name)
        elif not name.startswith("__") and importlib.util.find_spec(f"{package}.{name}") is not None:
            value = importlib.import_module(f"{package}.{name}")
        else:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        setattr(pkg, name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(importlib.import_module(package))) | set(where))

    return __getattr__, __dir__
