"""One self-contained ``index.html`` from saved results: the headline first, interactive Plotly figures.

The page is a list of :class:`Section` records (only those with content), each holding display tables and
figures; the template draws them in order, with a contents list after the headline.  Figures are
interactive (:mod:`~flexopt.reports.interactive`: plotly.js embedded once, the figure data as JSON, no
network at view time); without the ``plotly`` package, or for the PDF (``static=True``: the page that
:mod:`~flexopt.reports.pdf` prints), they are the static matplotlib images.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from pathlib import Path

import jinja2

from .. import __version__
from ..studies.results import StudyResults, atomic_write_text
from .base import DisplayTable
from .figures import (ReportFigure, build_figures, cell_text, figure_png, format_value, run_label, summary_columns,
                      warning_flag)
from .interactive import PLOTLY_MISSING, plot_height, plotly_js, plotly_json
from .tables import build_tables

__all__ = ["render_html", "html_text", "Section", "report_sections", "FIGURE_SECTIONS"]

_TEXT_COLS = {"planner", "kind", "role", "scenario", "controller", "status", "solver_status", "partner",
              "partner_status"}
_HTML_DROP = {"kind", "role"}  # the planner names say it; kinds and roles are in summary.csv
_ROBUSTNESS_HEAD = ("remedies", "sensitivity")  # drawn directly after the remedies table
#: the display-table sections drawn after the summary, before the sweep, in this order
_HEAD_SECTIONS = ("checks", "limits", "adapt")
#: registered figure name -> (section id, section title) for the figures outside the headline and robustness
FIGURE_SECTIONS = {"sweep": ("headline", ""), "e2": ("sweep", "t_f sweep"), "runs": ("runs", "Closed-loop runs"),
                   "gains": ("plans", "Plans and gains"), "plans": ("plans", "Plans and gains"),
                   "crosschecks": ("plans", "Plans and gains")}
_OTHER = ("figures", "Other figures")


@dataclass
class Section:
    """One report section: an id (anchor), a title and its items (``("table", DisplayTable)`` or
    ``("figure", dict)``, in order), and the text paragraphs drawn before them."""

    id: str
    title: str
    items: list = field(default_factory=list)
    paragraphs: list[str] = field(default_factory=list)
    label: str = ""
    """The name in the contents list (default: the title)."""


def _env() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.PackageLoader("flexopt.reports", "templates"),
                              autoescape=jinja2.select_autoescape(["html", "j2"]), trim_blocks=True,
                              lstrip_blocks=True, undefined=jinja2.StrictUndefined)


def _rows(res: StudyResults) -> tuple[list[dict], list[dict], list[dict]]:
    """Table headers, rows (the warnings column as a short flag with a tooltip) and the full warnings."""
    df = res.summary
    if df.empty:
        return [], [], []
    cols = [(c, h) for c, h in summary_columns(df) if c not in _HTML_DROP]
    headers = [{"label": h, "text": c in _TEXT_COLS or c == "warnings"} for c, h in cols]
    rows, warnings = [], []
    for rec in df.to_dict("records"):
        status = str(rec.get("status"))
        css = "bad" if status in ("failed", "error", "unstable", "diverged") else (
            "invalid" if rec.get("valid") is False else "")
        cells = []
        for c, _ in cols:
            if c == "warnings":
                flag = warning_flag(rec)
                cell = {"text": flag or "-", "css": "warn", "title": None, "href": None, "n": None}
                if flag:
                    wid = f"warn-{len(warnings) + 1}"
                    full = format_value(rec.get(c))
                    warnings.append({"id": wid, "n": len(warnings) + 1, "label": run_label(rec), "text": full})
                    cell.update(title=full, href=f"#{wid}", n=len(warnings))
                cells.append(cell)
                continue
            cls = "text" if c in _TEXT_COLS else ""
            cells.append({"text": cell_text(rec, c), "css": cls, "title": None, "href": None, "n": None})
        rows.append({"cells": cells, "css": css})
    return headers, rows, warnings


def _info(res: StudyResults) -> list[tuple[str, str]]:
    m = res.metadata
    out = [("study", m.get("study", {}).get("name", "")), ("study file", m.get("study", {}).get("file", "")),
           ("sha256", m.get("study", {}).get("sha256", "")), ("created", m.get("created", "")),
           ("platform", m.get("platform", "")), ("Ipopt", m.get("ipopt_version") or "not available")]
    for pkg, v in (m.get("versions") or {}).items():
        out.append((pkg, v or "-"))
    seeds = m.get("seeds") or {}
    out.append(("seeds", ", ".join(f"{k}={v}" for k, v in (seeds.get("scenarios") or {}).items())
                or str(seeds.get("simulation", "-"))))
    for part, p in (m.get("parts") or {}).items():
        t = p.get("timings", {})
        c = p.get("counts", {})
        out.append((f"{part}: timings [s]", ", ".join(f"{k} {v:.2f}" for k, v in t.items()
                                                      if isinstance(v, (int, float)))))
        out.append((f"{part}: points", "; ".join(f"{g}: {x.get('computed', 0)} computed, {x.get('reused', 0)} cached"
                                                  for g, x in c.items())))
    return [(k, str(v)) for k, v in out]


def embed_figure(fig: ReportFigure, number: int, interactive: bool, dpi: int = 100,
                 png: bytes | None = None) -> dict:
    """A figure for the template: the Plotly JSON (``interactive``) or the PNG (``png``, else drawn at ``dpi``)."""
    w, h = fig.figure.get_size_inches()
    out = {"key": fig.key, "title": fig.title, "caption": fig.caption, "number": number, "group": fig.group,
           "section": fig.section, "spec": None, "png": None, "width": int(round(w * dpi)),
           "height": int(round(h * dpi))}
    if interactive:
        out["spec"] = plotly_json(fig.figure)
        out["height"] = plot_height(fig.figure)
    else:
        png = png if png is not None else figure_png(fig.figure, dpi=dpi)
        out["png"] = base64.b64encode(png).decode("ascii")
    return out


def report_sections(res: StudyResults, figures: list[dict], tables: list[DisplayTable]) -> list[Section]:
    """The report's sections with content, in order: headline (its table and the t_f-sweep figure), summary,
    checks / limits / adaptation tables, t_f sweep, closed-loop runs, plans and gains, robustness and remedies,
    other figures.  ``figures``: :func:`embed_figure` records; ``tables``: :func:`build_tables`."""
    sections: dict[str, Section] = {}

    def sec(sid: str, title: str) -> Section:
        return sections.setdefault(sid, Section(sid, title))

    head = sec("headline", next((t.title for t in tables if t.section == "headline"), "Headline"))
    head.items += [("table", t) for t in tables if t.section == "headline"]
    head.items += [("figure", f) for f in figures if f["group"] == "sweep" and f["section"] != "robustness"]
    sec("summary", "Summary: every planner × controller × plant run")
    for t in (t for s in _HEAD_SECTIONS for t in tables if t.section == s):
        sec(t.key, t.title).items.append(("table", t))
        sections[t.key].label = t.label
    rb_figs = [f for f in figures if f["section"] == "robustness"]
    remedies = [t for t in tables if t.section == "remedies"]
    if not rb_figs:
        for t in remedies:
            sec(t.key, t.title).items.append(("table", t))
            sections[t.key].label = t.label
    sweep = res.metadata.get("sweep") or {}
    n_points = int((res.sweep["series"] == "e2").sum()) if not res.sweep.empty and "series" in res.sweep else 0
    if n_points:
        s = sec("sweep", "t_f sweep")
        crit = sweep.get("critical_tf")
        s.paragraphs.append(f"Critical t_f (|e|² criterion{': ' + sweep['criterion'] if sweep.get('criterion') else ''}"
                            f"): {crit:g} s; {n_points} points." if crit is not None else
                            f"No critical t_f on this grid; {n_points} points.")
    for f in figures:
        if f["section"] == "robustness" or f["group"] == "sweep":
            continue
        sid, title = FIGURE_SECTIONS.get(f["group"], _OTHER)
        sec(sid, title).items.append(("figure", f))
    rb_tables = [t for t in tables if t.section == "robustness"]
    if rb_figs:
        rb = sec("robustness", "Robustness and remedies")
        rb.items += [("table", t) for t in remedies]
        rb.items += [("figure", f) for f in rb_figs if f["group"] in _ROBUSTNESS_HEAD]
        rb.items += [("table", t) for t in rb_tables]
        rb.items += [("figure", f) for f in rb_figs if f["group"] not in _ROBUSTNESS_HEAD]
    else:
        for t in rb_tables:
            sec(t.key, t.title).items.append(("table", t))
            sections[t.key].label = t.label
    order = ["headline", "summary"] + [t.key for s in _HEAD_SECTIONS for t in tables if t.section == s] + \
        ([t.key for t in remedies] if not rb_figs else []) + ["sweep", "runs", "plans", "robustness"] + \
        ([t.key for t in rb_tables] if not rb_figs else []) + ["figures"]
    out = [s for s in (sections[k] for k in dict.fromkeys(order) if k in sections)
           if s.items or s.paragraphs or s.id == "summary"]
    number = 0
    for s in out:  # figures numbered in the order the reader meets them
        for kind, it in s.items:
            if kind == "figure":
                number += 1
                it["number"] = number
    return out


def html_text(res: StudyResults, figures: list[ReportFigure] | None = None, dpi: int = 100, static: bool = False,
              pngs: dict[str, bytes] | None = None) -> str:
    """The report as HTML text (self-contained).

    Parameters
    ----------
    res : StudyResults
        The loaded results.
    figures : list of ReportFigure, optional
        The figures (default: :func:`build_figures`).
    dpi : int
        Resolution of the static images.
    static : bool
        Static images instead of interactive figures, and the print layout (the page the PDF prints).
    pngs : dict, optional
        Figure key -> PNG bytes already drawn (the static images).
    """
    figures = build_figures(res) if figures is None else figures
    js = None if static or not figures else plotly_js()
    interactive = js is not None
    embedded = [embed_figure(f, i + 1, interactive, dpi, (pngs or {}).get(f.key)) for i, f in enumerate(figures)]
    tables = build_tables(res)
    headers, rows, warnings = _rows(res)
    m = res.metadata
    sections = report_sections(res, embedded, tables)
    return _env().get_template("report.html.j2").render(
        title=res.title, version=m.get("versions", {}).get("flexopt", __version__),
        study_name=res.name, description=m.get("study", {}).get("description", ""),
        study_file=m.get("study", {}).get("file", ""), sha256=m.get("study", {}).get("sha256", ""),
        ipopt=m.get("ipopt_version"), created=m.get("created", ""), sections=sections,
        headers=headers, rows=rows, warnings=warnings, n_figures=len(embedded),
        info=_info(res), failures=m.get("failures", []), study_text=res.study_text,
        incomplete=not res.complete, state=res.state, missing=list(res.missing),
        static=static, plotly_js=js, figure_mode="interactive" if interactive else (
            "static" if static or not figures else PLOTLY_MISSING),
    )


def render_html(res: StudyResults, path: str | Path | None = None, figures: list[ReportFigure] | None = None) -> Path:
    """Write ``index.html`` (default: in the results directory), atomically."""
    path = Path(path) if path is not None else res.root / "index.html"
    atomic_write_text(path, html_text(res, figures))
    return path
