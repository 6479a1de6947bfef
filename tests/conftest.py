"""Shared fixtures: the Table-1 model, the quick study and its results (computed once per test session).

``model``          ArmModel of the Table-1 arm with 2 clamped modes per link (the paper's);
``quick_study``    the validated studies/quick.toml;
``quick_results``  a results directory of the quick study (serial backend), computed once per session;
                   treat it as read-only and copy it (``results_copy``) to modify it;
``results_copy``   a private copy of ``quick_results`` in the test's own tmp_path;
``write_study``    ``write_study(directory, filename="study.toml", **sections) -> Path``: a study file from
                   :func:`study_toml`.

:func:`study_toml` (importable: ``from conftest import study_toml``, for module-level study texts) writes
a study's TOML from its sections over a small default study (the Table-1 arm with one mode, a quintic
from (0, 0) to (1, 1) in 5 s): a dict is a table, a list of dicts an array of tables (``[[planners]]``),
anything else a key; a section given as None is left out.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "studies" / "quick.toml"

#: the paper's motion, (0, 0) to (pi/2, pi/2), in 3 s; and the optimal planner "opt" (m = 5, least squares)
PAPER_MOTION_3S = {"theta0": [0.0, 0.0], "thetaf": [math.pi / 2, math.pi / 2], "tf": 3.0}
OPTIMAL_M5 = {"name": "opt", "kind": "optimal", "m": 5, "optimizer": "least-squares", "target_ratio": 1e-6}

#: the default sections of :func:`study_toml`
DEFAULT_STUDY = {"arm": {"preset": "table1", "modes": 1},
                 "motion": {"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0], "tf": 5.0},
                 "planners": [{"kind": "quintic"}]}


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return re.sub(r"e([+-])0+(\d)", r"e\1\2", repr(v))  # 1e-6, not 1e-06
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML for {v!r}")


def _toml_table(header: str, table: dict) -> list[str]:
    """``header`` and the table's keys; a dict value is a sub-table ``[header.key]`` after them, or an inline
    table when it holds no table itself and ``header`` is a sub-table or an array entry."""
    lines = [header]
    subs = []
    nested = header.startswith("[[") or "." in header
    for k, v in table.items():
        leaf = isinstance(v, dict) and not any(isinstance(x, dict) for x in v.values())
        if isinstance(v, dict) and not (leaf and nested):
            subs.append((k, v))
        else:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in subs:
        lines += [""] + _toml_table(f"[{header.strip('[]')}.{k}]", v)
    return lines


def study_toml(**sections) -> str:
    """The TOML text of a study: ``sections`` over :data:`DEFAULT_STUDY` (None leaves a section out).

    Top-level keys come first (no blank line before the first table), then each table or array-of-tables
    entry after a blank line, in the order given (the defaults first, in their order).
    """
    study = {**DEFAULT_STUDY, **sections}
    keys = {k: v for k, v in study.items() if v is not None and not isinstance(v, dict)
            and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
    blocks = []
    for name, v in study.items():
        if isinstance(v, dict):
            blocks.append(_toml_table(f"[{name}]", v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            blocks += [_toml_table(f"[[{name}]]", x) for x in v]
    head = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in keys.items()]
    return "\n".join(head + ["\n\n".join("\n".join(b) for b in blocks)]) + "\n"


@pytest.fixture(scope="session")
def model():
    """The Table-1 arm with two clamped modes per link (Sec. 4)."""
    from flexopt.model.dynamics import ArmModel
    from flexopt.model.links import table1

    return ArmModel(table1())


@pytest.fixture(scope="session")
def quick_study():
    """studies/quick.toml, validated."""
    from flexopt.studies import load_study

    return load_study(QUICK)


@pytest.fixture(scope="session")
def quick_results(tmp_path_factory, quick_study) -> Path:
    """The quick study's results (tables, points, metadata; no report), computed once per session."""
    from flexopt.studies import SerialBackend, run_study

    out = tmp_path_factory.mktemp("quick-session") / "results"
    run = run_study(quick_study, out, backend=SerialBackend())
    assert run.ok, run.failures
    return out


@pytest.fixture
def results_copy(quick_results, tmp_path) -> Path:
    """A private copy of :func:`quick_results` (safe to modify)."""
    dst = tmp_path / "quick"
    shutil.copytree(quick_results, dst)
    return dst


@pytest.fixture
def write_study():
    """``write_study(directory, filename="study.toml", **sections) -> Path``: :func:`study_toml` written to a file
    (``name`` is the study's own key, as in :func:`study_toml`)."""

    def write(directory: Path, filename: str = "study.toml", **sections) -> Path:
        path = Path(directory) / filename
        path.write_text(study_toml(**sections))
        return path

    return write
