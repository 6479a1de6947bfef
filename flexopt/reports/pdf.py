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
from .remedies import remedies_display
from .base import DisplayTable
from .robustness import robustness_tables
from .figures import (ReportFigure, build_figures, cell_text, crosscheck_columns, format_value, min_time_columns, run_label,
                      summary_columns, warning_flag)

__all__ = ["render_pdf"]

_A4_LANDSCAPE = (11.69, 8.27)
ROWS_PER_PAGE = 18
_WARNING_LINES = 22  # lines of validity warnings below a table page's rows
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
        f"flexopt {m.get('versions', {}).get('flexopt', __version__)}, Ipopt {m.get('ipopt_version') or 'not available'}, "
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
    if t.note:
        fig.text(0.03, 0.25, "\n".join(textwrap.wrap(t.note, 190)), fontsize=7, va="top")
    return fig


def _columns_page(df, columns, key: str, title: str, note: str) -> Figure | None:
    """A saved table on one page: the ``columns(df)`` (column, header) pairs, one row per record."""
    if df.empty:
        return None
    cols = columns(df)
    return _display_page(DisplayTable(key, title, [h for _, h in cols],
                                      [[cell_text(r, c) for c, _ in cols] for r in df.to_dict("records")], note))


def _crosscheck_page(res: StudyResults) -> Figure | None:
    """The cross-check table (crosschecks.csv) on one page."""
    return _columns_page(
        res.crosschecks, crosscheck_columns, "crosschecks", "Cross-checks: the same problem by shooting and by collocation",
        "J, J~: each planner's own values; \"J~ of its B by recursion\": the collocation's B re-evaluated by one "
        "backward recursion; B rel. diff.: max |ΔB| / max |B| (raw, and in the acceleration-orthonormal search "
        "coordinates); max |Δθ|: largest joint-trajectory difference.")


def _min_time_page(res: StudyResults) -> Figure | None:
    """The t_f,min table (mintime.csv) on one page."""
    return _columns_page(
        res.mintime, min_time_columns, "mintime", "Minimum time: t_f,min within the limits",
        "verified: optimal, the re-run (backward recursion) rest-to-rest and every limit met on the fine grid; "
        "binding: largest Ipopt multiplier (polynomial: largest activity).")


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
        xc = _crosscheck_page(res)
        if xc is not None:
            pdf.savefig(xc)
        remedies = remedies_display(res.remedies)
        robustness_figures = any(f.section == "robustness" for f in figures)
        if remedies is not None and not robustness_figures:
            pdf.savefig(_display_page(remedies))
        for t in robustness_tables(res.robustness):
            pdf.savefig(_display_page(t))
        mt = _min_time_page(res)
        if mt is not None:
            pdf.savefig(mt)
        for f in figures:
            if remedies is not None and f.section == "robustness":  # the table just before the robustness
                pdf.savefig(_display_page(remedies))  # figures: its bars, then the sensitivity curves
                remedies = None
            pdf.savefig(_figure_page(f))
    atomic_write_bytes(path, buf.getvalue())
    return path
