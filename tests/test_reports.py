"""Reports from saved results: one self-contained HTML checked in headless chromium, a paginated PDF."""

from __future__ import annotations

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
PDFTOTEXT = shutil.which("pdftotext")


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


def _specs(html: str) -> dict[str, dict]:
    """Figure key -> its Plotly figure (the JSON the page draws)."""
    import json

    out = {}
    for target, text in re.findall(r'<script type="application/json" class="plot-spec" data-target="plot-([^"]+)">'
                                   r"(.*?)</script>", html, re.S):
        out[target] = json.loads(text)
    return out


def test_html_is_one_self_contained_file(results, rendered):
    """Every figure interactive (one Plotly spec each), plotly.js embedded once, nothing fetched from elsewhere."""
    html = rendered.html.read_text("utf-8")
    assert rendered.html == results / "index.html"
    specs = _specs(html)
    assert len(specs) == rendered.n_figures > 0
    assert len(re.findall(r'<figure id="[^"]+" class="report-figure">', html)) == rendered.n_figures
    assert html.count("<script>/**\n* plotly.js") + html.count("<script>/**\n * plotly.js") == 1  # embedded once
    assert all(spec["data"] and "layout" in spec for spec in specs.values())
    assert not re.findall(r"<img", html)  # no static image in the interactive page
    markup = re.sub(r"<script\b[^>]*>.*?</script>", "", html, flags=re.S)  # the page, without the scripts
    assert not re.search(r'(src|href)="(https?:|//|file:)', markup)  # no external resources
    res = load_results(results)
    for planner in set(res.summary["planner"]):  # the summary table lists every run
        assert f">{planner}<" in html
    summary = html[html.index('<table class="summary">'):]
    summary = summary[:summary.index("</table>")]
    assert summary.count("<tr class=") == len(res.summary)
    assert "critical t_f" in html.lower()
    assert 'content="interactive"' in html


def test_html_without_plotly_shows_the_static_images(results, monkeypatch):
    """Without the plotly package the page says so (a status value) and embeds every figure as a PNG."""
    from flexopt.reports import html as html_mod

    monkeypatch.setattr(html_mod, "plotly_js", lambda: None)
    res = load_results(results)
    figures = build_figures(res)[:2]
    html = html_mod.html_text(res, figures=figures)
    assert '<meta name="flexopt-figures" content="plotly_missing">' in html
    srcs = re.findall(r'<img[^>]*src="(data:image/png;base64,[^"]+)"', html)
    assert len(srcs) == len(figures) and not _specs(html)


def _chromium(args, tmp_path) -> subprocess.CompletedProcess:
    """Headless chromium with the network disabled (every host unresolvable, a dead proxy)."""
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9",
           f"--user-data-dir={tmp_path / 'chromium-profile'}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


_PROBE = """<script>
window.addEventListener("load", function () {
  setTimeout(function () {
    var t = document.querySelector("table.headline").getBoundingClientRect();
    var plots = Array.prototype.slice.call(document.querySelectorAll("div.plot"));
    var drawn = plots.filter(function (d) { return d._fullLayout && d.data && d.data.length; })
                     .map(function (d) { return d.getAttribute("data-figure"); });
    var p = document.createElement("pre"); p.id = "probe";
    p.textContent = JSON.stringify({top: t.top, bottom: t.bottom, right: t.right, width: window.innerWidth,
                                    height: window.innerHeight, scroll: window.scrollY, drawn: drawn,
                                    plotly: typeof Plotly});
    document.body.appendChild(p);
  }, 3000);
});
</script>"""


def test_html_in_headless_chromium_headline_first_every_figure_interactive(rendered, tmp_path):
    """In a real browser, offline, 1400 x 900: the headline table within the first screen, every figure drawn by
    plotly.js (its JavaScript object, the plot's data and layout, exists)."""
    import json

    if CHROMIUM is None:
        pytest.skip("chromium not installed")
    page = tmp_path / "probe.html"  # a copy of the report with the test's probe appended
    page.write_text(rendered.html.read_text("utf-8").replace("</body>", _PROBE + "</body>"), "utf-8")
    r = _chromium(["--window-size=1400,900", "--virtual-time-budget=30000", "--dump-dom", page.as_uri()], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    m = re.search(r'<pre id="probe">(.*?)</pre>', r.stdout, re.S)
    assert m, "the probe did not run"
    probe = json.loads(m.group(1).replace("&quot;", '"'))
    assert probe["plotly"] == "object" and probe["scroll"] == 0
    assert probe["width"] == 1400  # laid out 1400 px wide: the table ends above 900 px
    assert 0 <= probe["top"] < probe["bottom"] <= 900 and probe["right"] <= probe["width"]
    keys = re.findall(r'<figure id="([^"]+)" class="report-figure">', rendered.html.read_text("utf-8"))
    assert sorted(probe["drawn"]) == sorted(keys) and len(keys) == rendered.n_figures
    ready = re.search(r'data-plots-total="(\d+)" data-plots-ready="(\d+)"', r.stdout)
    assert ready and ready.group(1) == ready.group(2) == str(rendered.n_figures)


def _pdf_pages(pdf: Path) -> list[str]:
    text = subprocess.run([PDFTOTEXT, "-layout", str(pdf), "-"], check=True, capture_output=True, text=True,
                          timeout=60).stdout
    return text.split("\f")[:-1]


def _outline(pdf: Path) -> list[tuple[int, str]]:
    """(page, title) of every bookmark of the PDF's outline (poppler's pdftohtml -xml)."""
    import html as html_lib

    xml = subprocess.run([shutil.which("pdftohtml"), "-xml", "-i", "-stdout", str(pdf)], check=True,
                         capture_output=True, text=True, timeout=60).stdout
    return [(int(p), html_lib.unescape(t)) for p, t in re.findall(r'<item page="(\d+)">(.*?)</item>', xml)]


@pytest.mark.skipif(PDFTOTEXT is None or shutil.which("pdftohtml") is None, reason="poppler-utils not installed")
def test_pdf_has_contents_bookmarks_page_numbers_and_captions(rendered, results):
    """The PDF read back: the headline on page 1, a contents page listing every section, a bookmark per section
    (its page holds the section's title), "page k of n" on every page, a numbered caption under every figure."""
    from flexopt.reports.html import html_text

    pages = _pdf_pages(rendered.pdf)
    n = len(pages)
    assert n >= 3
    for k, page in enumerate(pages, start=1):
        assert re.search(rf"page {k} of {n}\b", page), f"page {k} has no page number"
    assert "Headline: residual vibration after t_f" in pages[0]
    res = load_results(results)
    figures = build_figures(res)
    html = html_text(res, figures=figures, static=True, pngs={f.key: b"" for f in figures})
    sections = [t for t in re.findall(r'<li><a href="#[^"]+">([^<]+)</a>', html.split('<nav id="contents">')[1]
                                      .split("</nav>")[0])]
    (contents,) = [p for p in pages if re.search(r"^\s*Contents\s*$", p, re.M)]
    outline = _outline(rendered.pdf)
    titles = [t for _, t in outline]
    h2 = re.findall(r'<h2 id="[^"]+">([^<]+)</h2>', html)
    assert len(h2) >= 6
    for title in h2:  # every section: in the contents page and bookmarked, its bookmark on a page showing it
        assert title in titles, title
        page = dict((t, p) for p, t in outline)[title]
        assert title.split(":")[0] in pages[page - 1]
    assert all(t.split(":")[0] in contents for t in sections if not t.startswith("Figure"))
    text = "\n".join(pages)
    for k in range(1, rendered.n_figures + 1):
        assert re.search(rf"Figure {k}\. ", text), f"no caption for figure {k}"
    assert "[...]" not in text


def test_pdf_pages_are_not_blank(rendered, tmp_path):
    pdf = rendered.pdf.read_bytes()
    assert pdf[:5] == b"%PDF-"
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


def _planner_of(name: str, planners: set[str]) -> str | None:
    """The planner a trace belongs to by its legend name ("quintic", "quintic · paper", "rigid actual", ...)."""
    for p in sorted(planners, key=len, reverse=True):
        if name == p or name.startswith((f"{p} ·", f"{p} desired", f"{p} actual", f"{p} (")):
            return p
    return None


def test_each_planner_has_one_colour_across_all_figures(rendered, results):
    res = load_results(results)
    planners = set(res.summary["planner"])
    colours: dict[str, set] = {}
    for key, spec in _specs(rendered.html.read_text("utf-8")).items():
        for trace in spec["data"]:
            p = _planner_of(trace.get("name", ""), planners)
            if p is not None:
                colours.setdefault(p, set()).add((trace.get("line") or trace.get("marker") or {}).get("color"))
    assert set(colours) == planners  # every planner is drawn somewhere
    assert all(len(c) == 1 for c in colours.values()), colours
    assert len({next(iter(c)) for c in colours.values()}) == len(planners)  # and no two share one


def test_tip_figure_draws_the_residual_on_its_own_scale(results):
    """The residual window: max |w_i| over [t, t_f + t_after] on a log axis; at t_f it is the summary's residual."""
    res = load_results(results)
    fig = next(f for f in build_figures(res) if f.key.startswith("tips-"))
    tf = float(fig.key.split("-tf")[1].split("-")[0])
    scenario = fig.key.split("-", 2)[2]
    right = [ax for ax in fig.figure.axes if ax.get_yscale() == "log"]
    assert len(right) == 2  # one residual panel per link
    s = res.summary[(res.summary["tf_s"] == tf) & (res.summary["scenario"] == scenario)
                    & (res.summary["controller"] == "paper")]
    for i, ax in enumerate(right, start=1):
        lines = {l.get_label(): l for l in ax.get_lines()}
        for rec in s.to_dict("records"):
            line = lines[rec["planner"] if len(set(res.summary["controller"])) == 1
                         else f"{rec['planner']} · paper"]
            x, y = line.get_xdata(), line.get_ydata()
            assert x[0] >= tf - 1e-9 and np.all(np.diff(y[np.isfinite(y)]) <= 1e-12)  # an envelope, decreasing
            ts = res.timeseries
            w = ts[(ts["run"] == rec["run"]) & (ts["variable"] == "tip") & (ts["index"] == i) & (ts["t"] >= tf)]
            assert y[0] == 1e3 * np.abs(w["value"]).max()  # at t_f: the stored samples' peak over the window,
            # which the summary's peak (on the integrator's finer grid) bounds from above
            assert y[0] <= 1e3 * rec[f"residual_peak_tip{i}_m"] * (1 + 1e-12)


def test_summary_and_headline_give_tip_deflections_in_mm(results, rendered):
    html = rendered.html.read_text("utf-8")
    headers = re.findall(r"<th[^>]*>([^<]*)</th>", html)
    assert not [h for h in headers if "residual" in h and "[m]" in h]
    assert [h for h in headers if "residual tip" in h and "[mm]" in h]
    for h in headers:  # SI units in brackets on every numeric column of the headline and the summary
        if any(w in h for w in ("residual", "peak", "t_f")):
            assert re.search(r"\[[^\]]+\]", h), h


def test_headline_table_per_tf_with_the_ratio_to_the_baseline(results):
    from flexopt.reports.headline import headline_rows

    res = load_results(results)
    headers, rows, css, roles = headline_rows(res)
    assert roles == {"method": "method", "baseline": "rigid"}  # no study_role: the first of each role
    s = res.summary
    assert len(rows) == len(s[["tf_s", "planner", "controller"]].drop_duplicates())
    col = headers.index("residual tip, nominal plant [mm]")
    base = 1e3 * s[(s["planner"] == "rigid") & (s["scenario"] == "nominal")]["residual_peak_m"].item()
    for row in rows:
        planner = row[1].split(" (")[0]
        rec = s[(s["planner"] == planner) & (s["controller"] == row[2]) & (s["scenario"] == "nominal")]
        if rec.empty:
            continue
        mm = 1e3 * rec["residual_peak_m"].item()
        assert float(row[col]) == pytest.approx(mm, rel=5e-3)  # 3 significant digits
        assert float(row[col + 1]) == pytest.approx(mm / base, rel=5e-3)
    assert [r[1] for r in rows if "(method)" in r[1]] == ["method (method)"] * 2
    # the study names its method: the headline follows it (not a planner's name, not the first of the role)
    meta = {**res.metadata, "planners": [{**p, "study_role": "method" if p["name"] == "optimal" else None}
                                         for p in res.metadata["planners"]]}
    _, rows2, css2, roles2 = headline_rows(replace(res, metadata=meta))
    assert roles2["method"] == "optimal" and any(r[1] == "optimal (method)" for r in rows2)
    assert [c for r, c in zip(rows2, css2) if r[1] == "optimal (method)"][0].split().count("method") == 1


def test_study_role_names_the_method_once_and_changes_no_plan():
    """``study_role`` on a planner entry: at most one "method" (the schema says where), bookkeeping only."""
    from conftest import study_toml
    from flexopt.studies import StudyError, parse_study
    from flexopt.studies.planners import study_planner

    quintic, optimal, rigid = ({"name": "a", "kind": "quintic"}, {"name": "b", "kind": "optimal", "m": 1},
                               {"name": "c", "kind": "rigid"})
    with pytest.raises(StudyError) as info:
        parse_study(study_toml(planners=[{**quintic, "study_role": "method"}, {**optimal, "study_role": "method"}]),
                    "dup.toml")
    (issue,) = info.value.issues
    assert issue.path == "planners[1].study_role" and "planners[0]" in issue.message
    plain = parse_study(study_toml(planners=[quintic, optimal, rigid]), "plain.toml").study.planners
    assert study_planner(plain, "method") == "a" and study_planner(plain, "baseline") == "c"  # the first of each role
    named = parse_study(study_toml(planners=[quintic, {**optimal, "study_role": "method"}, rigid]),
                        "named.toml").study.planners
    assert study_planner(named, "method") == "b"  # declared: not the first of its role, whatever its name
    assert named[1].physics() == plain[1].physics()  # no plan (and no cache key) changes


def test_sections_only_with_content(results, rendered):
    """The quick study asks for no remedy and no robustness: neither section appears, nor an empty heading."""
    html = rendered.html.read_text("utf-8")
    assert 'id="remedies"' not in html and 'id="robustness"' not in html
    for block in re.split(r"<section ", html)[1:]:
        body = re.sub(r"<h[23][^>]*>.*?</h[23]>", "", block.split("</section>")[0], flags=re.S)
        assert re.search(r"<(table|figure|p)\b", body), block[:200]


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
    assert [e.key for e in DISPLAY_TABLES] == ["headline", "crosschecks", "mintime", "adapt", "remedies",
                                               "robustness"]
