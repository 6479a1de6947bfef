"""``report.pdf``: a title page with the summary table, then one page per figure (matplotlib PdfPages)."""

from __future__ import annotations

import io
import textwrap
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from .. import __version__
from ..studies.results import StudyResults, atomic_write_bytes
from .base import DisplayTable
from .figures import ReportFigure, build_figures, cell_text, format_value, run_label, summary_columns, warning_flag
from .tables import build_tables

__all__ = ["render_pdf"]

_A4_LANDSCAPE = (11.69, 8.27)
ROWS_PER_PAGE = 18
_WARNING_LINES = 22  # lines of validity warnings below a table page's rows
#: the display-table sections, in page order after the summary pages (the adaptation table is in the HTML only)
_PDF_SECTIONS = ("checks", "remedies", "robustness", "limits")
_PDF_DROP = {"warnings", "warning_codes", "kind", "role"}  # too wide for a page; the warnings get their own list


def _page() -> Figure:
    fig = Figure(figsize=_A4_LANDSCAPE)
    FigureCanvasAgg(fig)
    return fig


def _title_page(res: StudyResults) -> Figure:
    m = res.metadata
    fig = _page()
    fig.text(0.05, 0.93, res.title, fontsize=18, weight="bold")
    st = m.get("study", {})
    lines = [
        f"study {res.name}" + (f" - {st.get('description')}" if st.get("description") else ""),
        f"file {st.get('file', '')}",
        f"sha256 {st.get('sha256', '')}",
        f"flexopt {m.get('versions', {}).get('flexopt', __version__)}, "
        f"Ipopt {m.get('ipopt_version') or 'not available'}, "
        f"created {m.get('created', '')}",
    ]
    sweep = m.get("sweep") or {}
    if sweep.get("critical_tf") is not None:
        lines.append(f"critical t_f (|e|² criterion): {sweep['critical_tf']:g} s")
    for i, line in enumerate(lines):
        fig.text(0.05, 0.87 - 0.035 * i, line, fontsize=9, family="monospace")
    fails = m.get("failures") or []
    y = 0.87 - 0.035 * len(lines)
    if fails:
        fig.text(0.05, y, f"{len(fails)} failed task(s): " + "; ".join(fails)[:300], fontsize=8, color="darkred")
        y -= 0.035
    if not res.complete:
        fig.text(0.05, y, f"INCOMPLETE RESULTS ({res.state}): {len(res.missing)} point(s) missing: "
                 + "; ".join(res.missing)[:300], fontsize=8, color="darkred", wrap=True)
    return fig


def _table_pages(res: StudyResults) -> list[Figure]:
    df = res.summary
    if df.empty:
        return []
    cols = [(c, h) for c, h in summary_columns(df) if c not in _PDF_DROP]
    pages = []
    recs = df.to_dict("records")
    for start in range(0, len(recs), ROWS_PER_PAGE):
        chunk = recs[start:start + ROWS_PER_PAGE]
        fig = _page()
        fig.text(0.03, 0.95, "Summary: every planner × scenario" +
                 (f" (rows {start + 1}-{start + len(chunk)} of {len(recs)})" if len(recs) > ROWS_PER_PAGE else ""),
                 fontsize=12, weight="bold")
        ax = fig.add_axes((0.02, 0.25, 0.96, 0.66))
        ax.axis("off")
        flags = [warning_flag(r) for r in chunk]
        numbers, k = [], 0
        for f in flags:
            k += bool(f)
            numbers.append(k if f else None)
        cells = [[cell_text(r, c) for c, _ in cols] + [f"{f} [{n}]" if f else "-"]
                 for r, f, n in zip(chunk, flags, numbers)]
        heads = [h for _, h in cols] + ["warnings"]
        tab = ax.table(cellText=cells, colLabels=["\n".join(textwrap.wrap(h, 12)) for h in heads],
                       loc="upper center", cellLoc="right")
        tab.auto_set_font_size(False)
        tab.set_fontsize(6.5)
        tab.auto_set_column_width(list(range(len(heads))))
        tab.scale(1.0, 1.5)
        for (row, _), cell in tab.get_celld().items():
            if row == 0:
                cell.set_facecolor("#eeeeee")
                cell.set_height(cell.get_height() * 1.8)
        warn = [f"[{n}] {run_label(r)}: {format_value(r.get('warnings'))}" for r, n in zip(chunk, numbers) if n]
        if warn:
            wrapped = ["\n".join(textwrap.wrap(w, 200, subsequent_indent="      ")) for w in warn]
            if sum(w.count("\n") + 1 for w in wrapped) > _WARNING_LINES:
                wrapped = [textwrap.shorten(w, 200) for w in warn]
            text = "\n".join(wrapped)
            fig.text(0.03, 0.2, "Validity warnings:\n" + text, fontsize=6.5, va="top", family="monospace")
        pages.append(fig)
    return pages


def _display_page(t: DisplayTable) -> Figure:
    """A :class:`~flexopt.reports.base.DisplayTable` on one page (title, table, note)."""
    fig = _page()
    fig.text(0.03, 0.95, t.title, fontsize=12, weight="bold")
    ax = fig.add_axes((0.02, 0.3, 0.96, 0.6))
    ax.axis("off")
    tab = ax.table(cellText=t.rows or [["-"] * len(t.headers)],
                   colLabels=["\n".join(textwrap.wrap(h, 14)) for h in t.headers], loc="upper center",
                   cellLoc="right")
    tab.auto_set_font_size(False)
    tab.set_fontsize(6.5)
    tab.auto_set_column_width(list(range(len(t.headers))))
    tab.scale(1.0, 1.5)
    for (row, _), cell in tab.get_celld().items():
        if row == 0:
            cell.set_facecolor("#eeeeee")
            cell.set_height(cell.get_height() * 2.2)
    if t.pdf_note:
        fig.text(0.03, 0.25, "\n".join(textwrap.wrap(t.pdf_note, 190)), fontsize=7, va="top")
    return fig


def _figure_page(f: ReportFigure) -> Figure:
    fig = f.figure
    fig.set_size_inches(_A4_LANDSCAPE[0] * 0.9, min(fig.get_size_inches()[1], _A4_LANDSCAPE[1]))
    return fig


def render_pdf(res: StudyResults, path: str | Path | None = None, figures: list[ReportFigure] | None = None) -> Path:
    """Write ``report.pdf`` (default: in the results directory), atomically."""
    path = Path(path) if path is not None else res.root / "report.pdf"
    figures = build_figures(res) if figures is None else figures
    buf = io.BytesIO()
    with PdfPages(buf, metadata={"Title": res.title, "Creator": f"flexopt {__version__}"}) as pdf:
        pdf.savefig(_title_page(res))
        for page in _table_pages(res):
            pdf.savefig(page)
        tables = build_tables(res)
        robustness_figures = any(f.section == "robustness" for f in figures)
        remedies = [t for t in tables if t.section == "remedies"]
        for section in _PDF_SECTIONS:
            if section == "remedies" and robustness_figures:
                continue  # drawn just before the robustness figures
            for t in tables:
                if t.section == section:
                    pdf.savefig(_display_page(t))
        for f in figures:
            if remedies and robustness_figures and f.section == "robustness":  # the table just before the
                for t in remedies:  # robustness figures: its bars, then the sensitivity curves
                    pdf.savefig(_display_page(t))
                remedies = []
            pdf.savefig(_figure_page(f))
    atomic_write_bytes(path, buf.getvalue())
    return path
