"""docs/performance.md is generated from the bench's result file (issue 26): every figure it quotes comes from
bench/results/closed_loop_speed_bench.json, through bench/performance_doc.py's rendering."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _renderer():
    spec = importlib.util.spec_from_file_location("performance_doc", ROOT / "bench" / "performance_doc.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_page_is_the_rendering_of_the_result_file():
    doc = _renderer()
    result = json.loads(doc.RESULT.read_text())
    assert doc.PAGE.read_text() == doc.render(result)


def test_a_changed_figure_changes_the_page():
    """The page quotes the result's figures: another rhs_per_run gives another page (a rendering that ignored
    its input would pass the test above with any result file)."""
    doc = _renderer()
    result = json.loads(doc.RESULT.read_text())
    changed = dict(result, rhs_per_run=result["rhs_per_run"] + 1)
    assert str(result["rhs_per_run"] + 1) in doc.render(changed)
    assert doc.render(changed) != doc.render(result)
