"""Reports from saved results: one self-contained HTML checked in headless chromium, a paginated PDF."""

from __future__ import annotations

import base64
import re
from dataclasses import replace
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from flexopt.reports import build_figures, render_report
from flexopt.reports.figures import warning_flag
from flexopt.reports.html import html_text
from flexopt.studies import load_results

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PDFTOPPM = shutil.which("pdftoppm")


@pytest.fixture(scope="module")
def results(tmp_path_factory, quick_results):
    """The quick study's results, with the per-point caches deleted: a report must need only the tables."""
    out = tmp_path_factory.mktemp("report") / "quick"
    shutil.copytree(quick_results, out)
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


def _figure(res, key):
    return next(f for f in build_figures(res) if f.key == key)


def test_gain_figure_shows_the_scheduled_k_of_the_runs(results):
    """Figs. 4/25: the k(t) curve drawn is the scheduled run's saved gain; constant gains are levels."""
    res = load_results(results)
    ax_kp, ax_kd = _figure(res, "gains").figure.axes[:2]
    curves = {l.get_label(): l for l in ax_kp.get_lines() if l.get_label().startswith("k(t):")}
    assert list(curves) == ["k(t): method, t_f = 5 s (nominal)"]
    line = curves["k(t): method, t_f = 5 s (nominal)"]
    run = res.summary.loc[res.summary["controller"] == "scheduled", "run"].item()
    ts = res.timeseries
    kp = ts[(ts["run"] == run) & (ts["variable"] == "Kp") & (ts["index"] == 1)].sort_values("t")
    kd = ts[(ts["run"] == run) & (ts["variable"] == "Kd") & (ts["index"] == 1)].sort_values("t")
    np.testing.assert_allclose(line.get_ydata(), kp["value"])
    assert np.ptp(kp["value"]) > 0.01 * kp["value"].mean()  # time-varying, not a constant gain
    np.testing.assert_allclose(kd["value"].to_numpy(), 0.5 * kp["value"].to_numpy(), rtol=1e-6)  # K = k [I, 0.5 I]
    levels = {l.get_label() for l in ax_kp.get_lines()}
    assert {"paper: joint 1 = 13", "paper: joint 2 = 10"} <= levels
    assert "paper: joints 1, 2 = 0.2" in {l.get_label() for l in ax_kd.get_lines()}


def test_sweep_figure_shows_every_sweep_planner(results):
    res = load_results(results)
    ax = _figure(res, "sweep-planners").figure.axes[0]
    labels = [l.get_label() for l in ax.get_lines() if not l.get_label().startswith("_")]
    assert labels == ["method", "optimal", "rigid"]  # the study's order, the optimal included


def test_warning_flags_read_codes_and_value_columns_not_text():
    row = {"warning_codes": "deflection_desired deflection_simulated", "peak_deflection_ratio_desired": 0.157,
           "peak_deflection_ratio_sim": 0.156, "warnings": "reworded prose the flag never reads"}
    assert warning_flag(row) == "⚠ 15.7 % L"
    assert warning_flag({**row, "warning_codes": "deflection_simulated"}) == "⚠ 15.6 % L"
    assert warning_flag({"warning_codes": float("nan"), "warnings": "text"}) == warning_flag({}) == ""
    assert warning_flag({**row, "warning_codes": "torque_saturated " + row["warning_codes"]}) == "⚠ 15.7 % L, u sat."
    assert warning_flag({"warning_codes": "sampled_loop_unstable zoh_gain_bound"}) == "⚠ ρ ≥ 1, T_s bound"
    assert warning_flag({"warning_codes": "some_future_code"}) == "⚠ some_future_code"  # never silently dropped


def test_every_warning_code_has_a_distinct_flag():
    from flexopt.diagnostics import WARNING_CODES

    tags = {c: warning_flag({"warning_codes": c}) for c in WARNING_CODES}
    assert all(t.startswith("⚠ ") and t != "⚠ " for t in tags.values())
    assert len(set(tags.values())) >= len(tags) - 2  # the two deflection codes share "% L", the two stops "stopped"


def test_html_table_flags_warnings_and_lists_them_once(results):
    """The summary table shows a short flag with the full text as a tooltip; the full texts follow the table."""
    res = load_results(results)
    summary = res.summary.copy()
    long = ("desired tip deflection reaches 0.157 of the link length (validity threshold 0.1); "
            "simulated tip deflection reaches 0.203 of the link length (validity threshold 0.1)")
    summary["warnings"] = summary["warnings"].astype(object)
    summary["warning_codes"] = summary["warning_codes"].astype(object)
    summary.loc[1, "warnings"] = long
    summary.loc[1, "warning_codes"] = "deflection_desired deflection_simulated"
    summary.loc[1, ["peak_deflection_ratio_desired", "peak_deflection_ratio_sim"]] = [0.157, 0.203]
    html = html_text(replace(res, summary=summary), figures=[])
    table = html[html.index('<h2 id="summary">'):html.index('<h3 id="warnings">')]
    cells = re.findall(r"<td[^>]*>.*?</td>", table)
    flagged = [c for c in cells if "⚠" in c]
    assert len(flagged) == (summary["warnings"].fillna("") != "").sum()  # one flag per row with warnings
    (flag,) = [c for c in flagged if long in c]
    assert "⚠ 20.3 % L" in flag and f'title="{long}"' in flag and 'href="#warn-1"' in flag
    assert all(len(re.sub(r'title="[^"]*"', "", c)) < 120 for c in cells)  # no long text in the table itself
    assert html.count(long) == 2  # the tooltip and the list below the table
    item = re.search(r'<li id="warn-1">(.*?)</li>', html, re.S).group(1)
    row = summary.loc[1]
    assert long in item and row["planner"] in item and f"{row['scenario']} plant" in item
    # the optimiser's own warning on the real results (maxiter) is flagged too
    assert any("⚠ no conv." in c for c in flagged)


def test_summary_table_names_the_controller_and_its_period(results, rendered):
    html = rendered.html.read_text("utf-8")
    assert ">controller, T_s</th>" in html
    assert html.count(">scheduled, 0.1 ms</td>") == 1 and html.count(">paper, 1 ms</td>") == 8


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


def test_a_registered_figure_reaches_the_report(results):
    """The report-figure recipe: one function, one registration; the HTML and the PDF include it."""
    from flexopt.reports import figures
    from flexopt.reports.base import FIGURES, ReportFigure, new_figure, report_figure

    @report_figure(99, "toy-residuals")
    def toy(res):
        fig, axes = new_figure(1)
        s = res.summary
        axes[0, 0].bar(range(len(s)), s["residual_peak_m"])
        return ReportFigure("toy-residuals", "Toy: residual peak of every run", "A registered figure.", fig)

    try:
        res = load_results(results)
        keys = [f.key for f in build_figures(res)]
        assert keys[-1] == "toy-residuals"
        assert "Toy: residual peak of every run" in html_text(res)
    finally:
        FIGURES[:] = [f for f in FIGURES if f[1] != "toy-residuals"]
    assert "toy-residuals" not in [f.key for f in figures.build_figures(load_results(results))]


PDFTOTEXT = shutil.which("pdftotext")


def _report_texts(res, tmp_path: Path) -> tuple[str, str]:
    """The HTML text and the PDF text (pdftotext) of ``res`` without figures (the tables only)."""
    from flexopt.reports import render_html, render_pdf

    html = render_html(res, tmp_path / "index.html", figures=[]).read_text("utf-8")
    pdf = render_pdf(res, tmp_path / "report.pdf", figures=[])
    text = subprocess.run([PDFTOTEXT, "-layout", str(pdf), "-"], check=True, capture_output=True, text=True,
                          timeout=60).stdout
    return html, text


@pytest.mark.skipif(PDFTOTEXT is None, reason="pdftotext not installed (poppler-utils)")
def test_a_registered_display_table_reaches_the_html_and_the_pdf(results, tmp_path):
    """The display-table recipe: one function, one registration; the HTML and the PDF draw it, and removing
    the registration removes it from both."""
    from flexopt.reports.base import DISPLAY_TABLES, DisplayTable, register_display_table, unregister_display_table
    from flexopt.reports.tables import build_tables

    @register_display_table("toy-planners", "Toy planners", section="checks", order=15)
    def toy(res):
        planners = sorted(set(res.summary["planner"]))
        return DisplayTable("toy-planners", "Toy table: the planners of the study", ["planner", "runs"],
                            [[p, str(int((res.summary["planner"] == p).sum()))] for p in planners],
                            "A registered display table.")

    res = load_results(results)
    n_method = str(int((res.summary["planner"] == "method").sum()))
    try:
        assert [t.key for t in build_tables(res, sections=("checks",))][-1] == "toy-planners"
        html, pdf = _report_texts(res, tmp_path)
        assert '<h2 id="toy-planners">Toy table: the planners of the study</h2>' in html
        assert '<li><a href="#toy-planners">Toy planners</a></li>' in html  # the contents list
        assert f'<tr><td class="text">method</td><td class="">{n_method}</td></tr>' in html
        assert "Toy table: the planners of the study" in pdf and "A registered display table." in pdf
        assert re.search(rf"method\s+{n_method}\b", pdf)
    finally:
        unregister_display_table("toy-planners")
    assert "toy-planners" not in [e.key for e in DISPLAY_TABLES]
    html, pdf = _report_texts(res, tmp_path)
    assert "toy-planners" not in html and "Toy table" not in html
    assert "Toy table" not in pdf and "A registered display table." not in pdf


def test_display_tables_are_registered_in_a_known_section():
    from flexopt.reports.base import DISPLAY_TABLES, TABLE_SECTIONS, register_display_table

    with pytest.raises(ValueError, match="section"):
        register_display_table("toy", "Toy", section="nowhere", order=1)
    assert {e.section for e in DISPLAY_TABLES} <= set(TABLE_SECTIONS)
    assert [e.key for e in DISPLAY_TABLES] == ["crosschecks", "mintime", "adapt", "remedies", "robustness"]
