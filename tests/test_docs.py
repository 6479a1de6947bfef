"""The docs site: a strict mkdocs build, its API pages, its generated figures, and the lengths of the front pages."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _build(project: Path, results: Path, site: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, FLEXOPT_DOCS_RESULTS=str(results), NO_MKDOCS_2_WARNING="1",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(project / "mkdocs.yml"),
                           "-d", str(site)], cwd=project, env=env, capture_output=True, text=True, timeout=600)


def _hook():
    spec = importlib.util.spec_from_file_location("docs_hooks", DOCS / "hooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_docs_build_strictly_with_figures_from_the_quick_study(quick_results, tmp_path):
    res = _build(ROOT, quick_results, tmp_path / "site")
    assert res.returncode == 0, res.stdout + res.stderr
    page = (tmp_path / "site" / "getting-started" / "index.html").read_text()
    import pandas as pd

    summary = pd.read_csv(quick_results / "summary.csv").set_index("run")
    # the figure the page quotes is the one of the results it was built from
    peak = summary.loc["method-tf005.0000-nominal-paper", "residual_peak_m"] * 1e3
    assert f"The method leaves {peak:.3f} mm" in " ".join(page.split())
    assert "{{" not in page


def test_a_broken_link_fails_the_build(quick_results, tmp_path):
    project = tmp_path / "project"
    shutil.copytree(DOCS, project / "docs")
    shutil.copy(ROOT / "mkdocs.yml", project / "mkdocs.yml")
    shutil.copytree(ROOT / "studies", project / "studies")
    (project / "docs" / "benchmarks.md").write_text("# Benchmarks\n\nSee [nowhere](no-such-page.md).\n")
    res = _build(project, quick_results, tmp_path / "site")
    assert res.returncode != 0
    assert "no-such-page.md" in res.stdout + res.stderr


def test_a_figure_not_in_the_result_files_stops_the_build(quick_results, monkeypatch):
    hook = _hook()
    monkeypatch.setenv("FLEXOPT_DOCS_RESULTS", str(quick_results))
    with pytest.raises(hook.MacroError, match="0 rows match"):
        hook.result("summary", "residual_peak_m", run="no-such-run")
    with pytest.raises(hook.MacroError, match="no column"):
        hook.result("summary", "no_such_column", run="method-tf005.0000-nominal-paper")
    import pandas as pd

    summary = pd.read_csv(quick_results / "summary.csv")
    row = summary.iloc[0]
    assert float(hook.result("summary", "final_error_rad", run=row["run"], digits=6)) == pytest.approx(
        row["final_error_rad"], abs=5e-7)


def test_every_package_has_an_api_page():
    import yaml

    pages = {p.name: p.read_text() for p in (DOCS / "api").glob("*.md")}
    documented = {line.split()[1] for text in pages.values() for line in text.splitlines() if line.startswith(":::")}
    packages = {f"flexopt.{p.name}" for p in (ROOT / "flexopt").iterdir() if (p / "__init__.py").is_file()}
    modules = {f"flexopt.{p.stem}" for p in (ROOT / "flexopt").glob("*.py") if p.stem not in ("__init__", "cli")}
    assert packages | modules <= documented, sorted((packages | modules) - documented)
    nav = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=yaml.BaseLoader)["nav"]
    api = next(entry["API"] for entry in nav if "API" in entry)
    assert {Path(v).name for entry in api for v in entry.values()} == set(pages)


def test_front_pages_are_short():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 150
    assert len((ROOT / "ARCHITECTURE.md").read_text().splitlines()) <= 150


def test_readme_keeps_the_two_commands():
    text = (ROOT / "README.md").read_text()
    assert "bash scripts/bootstrap.sh paper" in text and "bash scripts/bootstrap.sh test" in text
    assert "bash scripts/bootstrap.sh test" in (ROOT / ".ci" / "run").read_text()


def test_the_example_notebook_runs_on_a_study_s_results(quick_results, monkeypatch):
    import nbclient
    import nbformat

    monkeypatch.setenv("FLEXOPT_RESULTS", str(quick_results))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    nb = nbformat.read(ROOT / "examples" / "results.ipynb", as_version=4)
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(ROOT / "examples")}}).execute()
    outputs = {i: c.outputs for i, c in enumerate(nb.cells) if c.cell_type == "code"}
    assert all(not any(o.get("output_type") == "error" for o in outs) for outs in outputs.values())
    texts = [o["data"]["text/plain"] for outs in outputs.values() for o in outs if "data" in o]
    import pandas as pd

    summary = pd.read_csv(quick_results / "summary.csv")
    assert any(t.startswith("StudyResults(") for t in texts)
    assert "2" in texts  # both runs drawn
    assert any(summary["run"].iloc[0] in t for t in texts)


@pytest.mark.parametrize("page", ["README.md", "docs/getting-started.md"])
def test_the_python_snippets_of_the_front_pages_run(page):
    import re

    blocks = re.findall(r"```python\n(.*?)```", (ROOT / page).read_text(), re.S)
    assert blocks
    namespace: dict = {}
    for block in blocks:  # one namespace per page: a later snippet uses the names of an earlier one
        exec(compile(block, f"{page} snippet", "exec"), namespace)
