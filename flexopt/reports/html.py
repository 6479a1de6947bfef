"""One self-contained ``index.html`` (figures embedded as base64 PNG) from saved results."""

from __future__ import annotations

import base64
from pathlib import Path

import jinja2

from .. import __version__
from ..studies.results import StudyResults, atomic_write_text
from .figures import (ReportFigure, build_figures, cell_text, figure_png, format_value, run_label, summary_columns,
                      warning_flag)
from .tables import build_tables

__all__ = ["render_html", "html_text"]

_TEXT_COLS = {"planner", "kind", "role", "scenario", "controller", "status", "solver_status", "partner",
              "partner_status"}
_HTML_DROP = {"kind", "role"}  # the planner names say it; kinds and roles are in summary.csv
_ROBUSTNESS_HEAD = ("remedies", "sensitivity")  # drawn directly after the remedies table
#: the display-table sections drawn after the summary, before the sweep, in this order
_HEAD_SECTIONS = ("checks", "limits", "adapt")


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
        out.append((f"{part}: timings", ", ".join(f"{k} {v:.2f}" for k, v in t.items() if isinstance(v, (int, float)))))
        out.append((f"{part}: points", "; ".join(f"{g}: {x.get('computed', 0)} computed, {x.get('reused', 0)} cached"
                                                  for g, x in c.items())))
    return [(k, str(v)) for k, v in out]


def _embed(fig: ReportFigure, dpi: int) -> dict:
    png = figure_png(fig.figure, dpi=dpi)
    w, h = fig.figure.get_size_inches() * dpi
    return {"key": fig.key, "title": fig.title, "caption": fig.caption,
            "png": base64.b64encode(png).decode("ascii"), "width": int(round(w)), "height": int(round(h))}


def html_text(res: StudyResults, figures: list[ReportFigure] | None = None, dpi: int = 100) -> str:
    """The report as HTML text (self-contained)."""
    figures = build_figures(res) if figures is None else figures
    headers, rows, warnings = _rows(res)
    tables = build_tables(res)
    m = res.metadata
    sweep = res.sweep
    n_points = int((sweep["series"] == "e2").sum()) if not sweep.empty and "series" in sweep else 0
    embedded = [_embed(f, dpi) for f in figures]
    # the robustness section: the remedies table, its figure and the sensitivity curves side by side, then the
    # robustness tables and the other robustness figures
    rb = [(f, e) for f, e in zip(figures, embedded) if f.section == "robustness"]
    rb_head = [e for f, e in rb if f.group in _ROBUSTNESS_HEAD]
    rb_tail = [e for f, e in rb if f.group not in _ROBUSTNESS_HEAD]
    others = [e for f, e in zip(figures, embedded) if f.section != "robustness"]
    return _env().get_template("report.html.j2").render(
        title=res.title, version=m.get("versions", {}).get("flexopt", __version__),
        study_name=res.name, description=m.get("study", {}).get("description", ""),
        study_file=m.get("study", {}).get("file", ""), sha256=m.get("study", {}).get("sha256", ""),
        ipopt=m.get("ipopt_version"), created=m.get("created", ""),
        headers=headers, rows=rows, warnings=warnings, figures=others, rb_head=rb_head, rb_tail=rb_tail,
        head_tables=[t for s in _HEAD_SECTIONS for t in tables if t.section == s],
        remedies=[t for t in tables if t.section == "remedies"],
        tables=[t for t in tables if t.section == "robustness"],
        sweep_info=m.get("sweep") if n_points else None, sweep_points=n_points,
        info=_info(res), failures=m.get("failures", []), study_text=res.study_text,
        incomplete=not res.complete, state=res.state, missing=list(res.missing),
    )


def render_html(res: StudyResults, path: str | Path | None = None, figures: list[ReportFigure] | None = None) -> Path:
    """Write ``index.html`` (default: in the results directory), atomically."""
    path = Path(path) if path is not None else res.root / "index.html"
    atomic_write_text(path, html_text(res, figures))
    return path
