"""Shared fixtures: the Table-1 model, the quick study and its results (computed once per test session).

``model``          ArmModel of the Table-1 arm with 2 clamped modes per link (the paper's);
``quick_study``    the validated studies/quick.toml;
``quick_results``  a results directory of the quick study (serial backend), computed once per session;
                   treat it as read-only and copy it (``results_copy``) to modify it;
``results_copy``   a private copy of ``quick_results`` in the test's own tmp_path.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "studies" / "quick.toml"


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
