"""The study layer's shape (issue 21): no import circle between its modules, not even through an import
inside a function, and no private name imported from another module.

The checks are ``scripts/check_imports.py``'s (the package-wide ones are in ``tests/test_structure.py``),
restricted here to ``flexopt/studies``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("check_imports", ROOT / "scripts" / "check_imports.py")
check_imports = sys.modules.get("check_imports") or importlib.util.module_from_spec(_spec)
if "check_imports" not in sys.modules:
    sys.modules["check_imports"] = check_imports
    _spec.loader.exec_module(check_imports)


def _in_studies(name: str) -> bool:
    return name.startswith("flexopt.studies")


def test_the_checker_sees_a_circle_through_a_function_import(tmp_path):
    pkg = tmp_path / "flexopt"
    (pkg / "studies").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "studies" / "__init__.py").write_text("")
    (pkg / "studies" / "a.py").write_text("from . import b\n")
    (pkg / "studies" / "b.py").write_text("def f():\n    from . import c\n    return c\n")
    (pkg / "studies" / "c.py").write_text("from .a import b\n")
    (pkg / "studies" / "d.py").write_text("from . import a\n")
    toy = check_imports.module_names(pkg)
    assert check_imports.circles(toy) == [("flexopt.studies.a", "flexopt.studies.b", "flexopt.studies.c")]
    (pkg / "studies" / "c.py").write_text("x = 1\n")
    assert check_imports.circles(toy) == []


def test_no_import_circle_in_the_studies_layer():
    """``bounds -> robustness -> runner -> bounds`` and its like are gone."""
    runner = {i.target for i in check_imports.imports() if i.module == "flexopt.studies.runner"}
    assert any(_in_studies(t) for t in runner)  # the checker sees the runner's imports inside the layer
    assert [c for c in check_imports.circles() if any(_in_studies(m) for m in c)] == []


def test_no_private_name_is_imported_from_another_module():
    assert [str(f) for f in check_imports.private_imports() if _in_studies(f.module)] == []
