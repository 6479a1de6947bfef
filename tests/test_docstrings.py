"""One documentation check for the whole package (replaces the per-layer copies).

Every module has a docstring; every public name (``__all__``, or the public
classes and functions a module without ``__all__`` defines) has one; so does
every public method and property of a public class.  The key equations name
their equation numbers and document what they return.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import flexopt

MODULES = ["flexopt"] + sorted(m.name for m in pkgutil.walk_packages(flexopt.__path__, "flexopt."))


def _public(mod):
    names = getattr(mod, "__all__", None)
    if names is None:
        names = [n for n, v in vars(mod).items()
                 if not n.startswith("_") and (inspect.isclass(v) or inspect.isfunction(v))
                 and v.__module__ == mod.__name__]
    for n in names:
        obj = getattr(mod, n)
        ours = str(getattr(obj, "__module__", "")).startswith("flexopt")
        if (inspect.isclass(obj) or inspect.isroutine(obj)) and ours:
            yield n, obj


def _undocumented_members(cls):
    for key, v in vars(cls).items():
        if key.startswith("_"):
            continue
        f = v.fget if isinstance(v, property) else getattr(v, "__func__", v)
        if (isinstance(v, property) or inspect.isfunction(f)) and not (f.__doc__ or "").strip():
            yield key


@pytest.mark.parametrize("name", MODULES)
def test_every_public_name_is_documented(name):
    mod = importlib.import_module(name)
    assert (mod.__doc__ or "").strip(), f"module {name} has no docstring"
    missing = []
    for n, obj in _public(mod):
        if not (obj.__doc__ or "").strip():
            missing.append(n)
        if inspect.isclass(obj):
            missing += [f"{n}.{k}" for k in _undocumented_members(obj)]
    assert not missing, f"{name}: undocumented {missing}"


@pytest.mark.parametrize("path", ["flexopt.control.backward_recursion", "flexopt.control.feedforward",
                                  "flexopt.control.schedule_gain", "flexopt.simulation.simulate",
                                  "flexopt.simulation.sampled_closed_loop"])
def test_key_functions_name_their_equations_and_returns(path):
    mod, name = path.rsplit(".", 1)
    doc = getattr(importlib.import_module(mod), name).__doc__
    assert "Eq." in doc and "Returns" in doc


@pytest.mark.parametrize("name", ["initial_elastic_cost", "OptimalPlanProblem", "CollocationPlanProblem"])
def test_planners_name_their_equations(name):
    import flexopt.planners as planners

    assert "Eq. (1" in getattr(planners, name).__doc__
