"""The package's import structure: no private names across modules, no import circles, layers downward only.

The checks read the code with ``ast`` (``scripts/check_imports.py``); they count imports inside functions
too. ``STUDIES_KNOWN`` listed the findings inside ``flexopt/studies/`` while the study layer was being
reworked (issue 21); it is empty now, and nothing outside ``flexopt/studies/`` may ever be listed there.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("check_imports", ROOT / "scripts" / "check_imports.py")
check_imports = importlib.util.module_from_spec(_spec)
sys.modules["check_imports"] = check_imports
_spec.loader.exec_module(check_imports)

#: Known findings inside flexopt/studies/ (importing module, what it takes, or a circle's modules): none since
#: the study-layer merge (issue 21); a finding outside flexopt/studies/ never belongs here.
STUDIES_KNOWN: frozenset[str] = frozenset()


def _private(modules=None) -> set[str]:
    return {f"{f.module} -> {f.target}" for f in check_imports.private_imports(modules)}


def _circles(modules=None) -> set[str]:
    return {"circle " + " ".join(c) for c in check_imports.circles(modules)}


def test_known_list_holds_only_studies_findings():
    for entry in STUDIES_KNOWN:
        assert entry.removeprefix("circle ").startswith("flexopt.studies."), entry


def test_no_private_name_is_taken_from_another_module():
    assert sorted(_private() - STUDIES_KNOWN) == []


def test_no_import_circles():
    assert sorted(_circles() - STUDIES_KNOWN) == []


def test_layers_import_downward_only():
    assert [str(f) for f in check_imports.layer_violations()] == []


def test_every_layer_is_known():
    tops = {name.split(".")[1] for name in check_imports.module_names() if "." in name}
    assert tops <= set(check_imports.LAYERS)


@pytest.fixture
def toy(tmp_path) -> dict:
    """A package with each kind of finding: a circle through a function-level import, private names."""
    pkg = tmp_path / "flexopt"
    (pkg / "model").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "model" / "__init__.py").write_text("")
    (pkg / "model" / "a.py").write_text("from .b import _hidden\n\nclass A:\n    def _inner(self):\n        pass\n")
    (pkg / "model" / "b.py").write_text("def f(a):\n    from . import a as mod\n    return mod._x, a._inner()\n\n"
                                        "def _hidden():\n    pass\n")
    (pkg / "control.py").write_text("import flexopt.model.a\n")
    (pkg / "model" / "c.py").write_text("from flexopt import control\n")
    return check_imports.module_names(pkg)


def test_the_checks_find_what_they_look_for(toy):
    assert _private(toy) == {"flexopt.model.a -> flexopt.model.b._hidden",
                             "flexopt.model.b -> flexopt.model.a._x",
                             "flexopt.model.b -> flexopt.model.a:._inner"}
    assert _circles(toy) == {"circle flexopt.model.a flexopt.model.b"}
    assert [f.module for f in check_imports.layer_violations(toy)] == ["flexopt.model.c"]
