"""What every report figure module shares: the figure registry, the figure record and the drawing helpers.

A figure module (:mod:`~flexopt.reports.figures`, :mod:`~flexopt.reports.robustness`,
:mod:`~flexopt.reports.remedies`, or a new one) imports this module, draws with
:func:`new_figure` and :func:`line_colors`, and registers each figure once with
:func:`report_figure`; :func:`flexopt.reports.figures.build_figures` calls every
registered function in order.  Tables for the HTML, the PDF and the CLI are
:class:`DisplayTable` objects whose cells are :func:`format_value` text; a table module registers each
table once with :func:`register_display_table` (the display-table registry :data:`DISPLAY_TABLES`), and
:func:`flexopt.reports.tables.build_tables` calls every registered function in order.

This module imports no figure module, so the figure modules import it and never
each other.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..studies.results import StudyResults
from .style import PALETTE as STYLE_PALETTE

__all__ = ["ReportFigure", "FigureFn", "FIGURES", "SECTIONS", "report_figure", "new_figure", "figure_png",
           "line_colors", "format_value", "DisplayTable", "STYLE", "PALETTE", "TableFn", "TableEntry",
           "DISPLAY_TABLES", "TABLE_SECTIONS", "register_display_table", "unregister_display_table",
           "outside_legend"]

#: matplotlib rc settings the figures are drawn with
STYLE = {"font.size": 9}
#: the line colours, in the order lines are first named (the planners' colours: :mod:`~flexopt.reports.style`)
PALETTE = STYLE_PALETTE


@dataclass(frozen=True)
class ReportFigure:
    """One report figure: a key (anchor), a title, a caption and the matplotlib figure; ``group`` the name it
    was registered under and ``section`` the report section it belongs to ("" for the figures section, e.g.
    "robustness"), both set by :func:`~flexopt.reports.figures.build_figures` from :func:`report_figure`."""

    key: str
    title: str
    caption: str
    figure: Figure
    group: str = ""
    section: str = ""


def new_figure(nrows: int = 1, ncols: int = 1, height: float = 2.3, width: float = 7.5, sharex: bool = True):
    """A figure (Agg canvas, constrained layout) and its axes as a 2-D array (``squeeze=False``).

    Parameters
    ----------
    nrows, ncols : int
        The grid of axes.
    height : float
        Height of one row in inches (plus 0.6 in for the title).
    width : float
        Width of the figure in inches.
    sharex : bool
        Whether the axes share their x axis.

    Returns
    -------
    (Figure, numpy.ndarray)
        The figure and its axes, ``axes[row, column]``.
    """
    fig = Figure(figsize=(width, 0.6 + height * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    return fig, axes


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """PNG bytes of a figure (fast zlib level: the PDF re-compresses them)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, pil_kwargs={"compress_level": 1})
    return buf.getvalue()


def line_colors(names) -> dict:
    """One :data:`PALETTE` colour per distinct name, in the order the names first appear (cycling); for lines
    that are no planner's (a planner's colour is :meth:`~flexopt.reports.style.StudyStyle.color`)."""
    return {name: PALETTE[i % len(PALETTE)] for i, name in enumerate(dict.fromkeys(names))}


def outside_legend(fig: Figure, axes, fontsize: float = 7) -> None:
    """One legend for the whole figure, outside the data (right of the panels): every labelled artist once."""
    handles, labels = [], []
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(handles, labels, loc="outside right upper", fontsize=fontsize, frameon=False)


# ----------------------------------------------------------------------------- the registry
FigureFn = Callable[[StudyResults], "list[ReportFigure] | ReportFigure | None"]
FIGURES: list[tuple[float, str, FigureFn]] = []
"""The registered report figures: (order, name, function of the loaded results), in report order."""
SECTIONS: dict[str, str] = {}
"""Registered name -> report section of the figures that do not belong to the figures section."""


def report_figure(order: float, name: str | None = None, section: str = "") -> Callable[[FigureFn], FigureFn]:
    """Decorator: register ``fn(results) -> ReportFigure | list[ReportFigure] | None`` as a report figure.

    ``order`` places it in the report (run figures 10, gains 20, plans 30, cross-checks 35, |e|^2 40,
    sweep 50, remedies 58, sensitivity 60, map 62, Monte Carlo 64); ``section`` "robustness" draws it in
    the robustness section, next to its tables, instead of the figures section; re-registering a name
    replaces it.
    """

    def deco(fn: FigureFn) -> FigureFn:
        key = name or fn.__name__
        FIGURES[:] = [f for f in FIGURES if f[1] != key]
        FIGURES.append((float(order), key, fn))
        FIGURES.sort(key=lambda f: f[0])
        SECTIONS.pop(key, None)
        if section:
            SECTIONS[key] = section
        return fn

    return deco


# ----------------------------------------------------------------------------- tables
def format_value(v) -> str:
    """Table cell text: 3 significant digits for floats, '-' for missing."""
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(float(v)):
            return "-"
        return f"{float(v):.3g}"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    s = str(v)
    return "-" if s in ("nan", "None", "") else s


class DisplayTable:
    """A titled table of text cells (headers, rows, a note) for the HTML, PDF and CLI output.

    ``text_columns``: the indices of the left-aligned (text) columns (default: the first); ``pdf_note``: a
    shorter note for the PDF page (default: ``note``); ``section``: the report section it is drawn in, set by
    :func:`~flexopt.reports.tables.build_tables` from :func:`register_display_table`; ``label``: the name in
    the HTML's contents list (default: the title; the registered title for a table registered alone);
    ``row_css``: one CSS class per row ("" for none: "method", "baseline", "invalid", "group").
    """

    def __init__(self, key: str, title: str, headers: list[str], rows: list[list[str]], note: str = "",
                 text_columns: Iterable[int] | None = None, pdf_note: str | None = None, section: str = "",
                 row_css: list[str] | None = None):
        self.key, self.title, self.headers, self.rows, self.note = key, title, headers, rows, note
        self.row_css = list(row_css) if row_css is not None else [""] * len(rows)
        self.text_columns = frozenset((0,) if text_columns is None else text_columns)
        self.pdf_note = note if pdf_note is None else pdf_note
        self.section = section
        self.label = title


# ----------------------------------------------------------------------------- the display-table registry
TableFn = Callable[[StudyResults], "list[DisplayTable] | DisplayTable | None"]
#: the report sections a display table can be registered in: where each renderer draws them
TABLE_SECTIONS = ("headline", "checks", "limits", "adapt", "remedies", "robustness")


@dataclass(frozen=True)
class TableEntry:
    """One registered display table: its key, title, report section, order and builder."""

    key: str
    title: str
    section: str
    order: float
    fn: TableFn


DISPLAY_TABLES: list[TableEntry] = []
"""The registered display tables, in report order (by ``order``, then registration)."""


def register_display_table(key: str, title: str, section: str, order: float) -> Callable[[TableFn], TableFn]:
    """Decorator: register ``fn(results) -> DisplayTable | list[DisplayTable] | None`` as a display table.

    ``section`` (one of :data:`TABLE_SECTIONS`) places it in the report: "headline" first (the key result),
    "checks" after the summary
    (cross-checks 10), "limits" (minimum time 20), "adapt" (run-to-run adaptation 30, HTML and CLI only),
    "remedies" (40) and "robustness" (the robustness tables 50); ``order`` sorts the tables;
    ``title`` names the table in listings.  Re-registering a key replaces it.
    """
    if section not in TABLE_SECTIONS:
        raise ValueError(f"display table {key!r}: section must be one of {TABLE_SECTIONS}, got {section!r}")

    def deco(fn: TableFn) -> TableFn:
        unregister_display_table(key)
        DISPLAY_TABLES.append(TableEntry(key, title, section, float(order), fn))
        DISPLAY_TABLES.sort(key=lambda e: e.order)
        return fn

    return deco


def unregister_display_table(key: str) -> None:
    """Remove the display table registered under ``key`` (nothing when there is none)."""
    DISPLAY_TABLES[:] = [e for e in DISPLAY_TABLES if e.key != key]
