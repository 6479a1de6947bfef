"""HTML and PDF reports rendered from saved study results only (never recomputes).

>>> from flexopt.reports import render_report        # doctest: +SKIP
>>> render_report("reports/quick", formats=("html", "pdf")).paths  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..studies.results import StudyResults, load_results
from .figures import ReportFigure, build_figures
from .html import render_html
from .pdf import render_pdf

__all__ = ["ReportFiles", "render_report", "render_html", "render_pdf", "build_figures", "ReportFigure"]

FORMATS = ("html", "pdf")


@dataclass(frozen=True)
class ReportFiles:
    """Files written by :func:`render_report`."""

    html: Path | None
    pdf: Path | None
    n_figures: int

    @property
    def paths(self) -> list[Path]:
        """The files written (HTML and/or PDF)."""
        return [p for p in (self.html, self.pdf) if p is not None]


def render_report(results: str | Path | StudyResults, formats=FORMATS) -> ReportFiles:
    """Render ``index.html`` and/or ``report.pdf`` into the results directory.

    Parameters
    ----------
    results : path or StudyResults
        A results directory written by :func:`flexopt.studies.run_study` (read with
        :func:`~flexopt.studies.results.load_results`) or the loaded results.
    formats : iterable of {"html", "pdf"}

    Raises
    ------
    ValueError
        For an unknown format.
    flexopt.studies.ResultsError
        When the directory holds no results.
    """
    formats = [str(f).lower() for f in formats]
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ValueError(f"formats must be a non-empty subset of {FORMATS}, got {list(formats)}")
    res = results if isinstance(results, StudyResults) else load_results(results)
    figures = build_figures(res)
    html = render_html(res, figures=figures) if "html" in formats else None
    pdf = render_pdf(res, figures=figures) if "pdf" in formats else None
    return ReportFiles(html=html, pdf=pdf, n_figures=len(figures))
