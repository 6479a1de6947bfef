"""Reports from saved results: one self-contained HTML checked in headless chromium, a paginated PDF."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from flexopt.reports import build_figures, render_report
from flexopt.studies import SerialBackend, load_results, load_study, run_study

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PDFTOPPM = shutil.which("pdftoppm")


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """The quick study's results, with the per-point caches deleted: a report must need only the tables."""
    out = tmp_path_factory.mktemp("report") / "quick"
    run = run_study(load_study(ROOT / "studies" / "quick.toml"), out, backend=SerialBackend())
    assert run.ok, run.failures
    shutil.rmtree(out / "points")
    shutil.rmtree(out / "sweep")
    return out


@pytest.fixture(scope="module")
def rendered(results):
    tables = {p.name: p.stat().st_mtime_ns for p in results.glob("*.csv")}
    files = render_report(results, formats=("html", "pdf"))
    assert {p.name: p.stat().st_mtime_ns for p in results.glob("*.csv")} == tables  # nothing recomputed
    return files


def test_figures_cover_the_papers_plots(results):
    res = load_results(results)
    keys = [f.key for f in build_figures(res)]
    for prefix in ("joints-", "tips-", "torques-", "gains", "plans", "e2", "sweep-planners"):
        assert any(k.startswith(prefix) for k in keys), prefix
    # one joint/tip/torque figure per (t_f, scenario) of the runs
    cases = res.summary[["tf_s", "scenario"]].drop_duplicates()
    assert sum(k.startswith("tips-") for k in keys) == len(cases)


def test_html_is_one_self_contained_file(results, rendered):
    html = rendered.html.read_text("utf-8")
    assert rendered.html == results / "index.html"
    srcs = re.findall(r'<img[^>]*src="([^"]+)"', html)
    assert len(srcs) == rendered.n_figures > 0
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    png = base64.b64decode(srcs[0].split(",", 1)[1])
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert not re.search(r'(src|href)="(https?:|//|file:)', html)  # no external resources
    res = load_results(results)
    for planner in set(res.summary["planner"]):  # the summary table lists every run
        assert f">{planner}<" in html
    assert html.count("<tr class=") == len(res.summary)
    assert "critical t_f" in html.lower()


def _chromium(args, tmp_path) -> subprocess.CompletedProcess:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'chromium-profile'}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_html_renders_in_headless_chromium_with_every_image(rendered, tmp_path):
    if CHROMIUM is None:
        pytest.skip("chromium not installed")
    url = rendered.html.resolve().as_uri()
    r = _chromium(["--virtual-time-budget=10000", "--dump-dom", url], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    m = re.search(r'id="image-check"[^>]*data-images-total="(\d+)"[^>]*data-images-loaded="(\d+)"', r.stdout)
    assert m, "the page's load script did not run"
    total, loaded = map(int, m.groups())
    assert total == rendered.n_figures and loaded == total
    shot = tmp_path / "shot.png"
    r = _chromium(["--virtual-time-budget=5000", "--window-size=1200,1600", f"--screenshot={shot}", url], tmp_path)
    assert r.returncode == 0 and shot.stat().st_size > 10_000


def test_pdf_is_paginated_and_not_blank(rendered, tmp_path):
    pdf = rendered.pdf.read_bytes()
    assert pdf[:5] == b"%PDF-"
    pages = len(re.findall(rb"/Type\s*/Page[^s]", pdf))
    assert pages >= 2 + rendered.n_figures  # title page, summary table page(s), one page per figure
    if PDFTOPPM is None:
        pytest.skip("pdftoppm not installed")
    from matplotlib.image import imread

    for page in (1, 2, 3):
        stem = tmp_path / f"page{page}"
        subprocess.run([PDFTOPPM, "-png", "-r", "50", "-f", str(page), "-l", str(page), str(rendered.pdf), str(stem)],
                       check=True, timeout=60)
        (png,) = tmp_path.glob(f"page{page}*.png")
        img = imread(png)
        gray = img[..., :3].mean(axis=-1)
        assert gray.std() > 0.02 and (gray < 0.5).mean() > 0.002, f"page {page} looks blank"


def test_report_formats_are_validated(results):
    with pytest.raises(ValueError, match="formats"):
        render_report(results, formats=("docx",))


def test_report_api_is_documented():
    import inspect

    from flexopt import reports
    from flexopt.reports import figures, html, pdf

    for mod in (reports, figures, html, pdf):
        missing = [n for n in mod.__all__ if (inspect.isroutine(getattr(mod, n)) or inspect.isclass(getattr(mod, n)))
                   and not (getattr(mod, n).__doc__ or "").strip()]
        assert not missing, (mod.__name__, missing)
