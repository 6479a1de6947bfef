"""HTML and PDF reports rendered from saved study results only (never recomputes).

>>> from flexopt.reports import render_report        # doctest: +SKIP
>>> render_report("reports/quick", formats=("html", "pdf")).paths  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..studies.results import StudyResults, atomic_write_text, load_results
from .figures import ReportFigure, build_figures, figure_png
from .html import html_text, render_html
from .pdf import PDF_DPI, ReportError, render_pdf

__all__ = ["ReportFiles", "render_report", "render_html", "render_pdf", "build_figures", "ReportFigure",
           "ReportError", "Progress"]

Progress = Callable[[str, int, int], None]
"""``progress(step, done, total)``: called by :func:`render_report` as it goes (steps "figures", "html",
"images", "pdf")."""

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


def _probe_writable(root: Path) -> None:
    """OSError unless a file can be created in ``root`` (what the report's atomic writes need)."""
    import os
    import tempfile

    fd, probe = tempfile.mkstemp(prefix=".flexopt-probe.", dir=root)
    os.close(fd)
    os.unlink(probe)


def render_report(results: str | Path | StudyResults, formats=FORMATS, progress: Progress | None = None) -> ReportFiles:
    """Render ``index.html`` and/or ``report.pdf`` into the results directory.

    Parameters
    ----------
    results : path or StudyResults
        A results directory written by :func:`flexopt.studies.run_study` (read with
        :func:`~flexopt.studies.results.load_results`) or the loaded results.
    formats : iterable of {"html", "pdf"}
    progress : callable, optional
        ``progress(step, done, total)`` (:data:`Progress`).

    Raises
    ------
    ValueError
        For an unknown format.
    flexopt.studies.ResultsError
        When the directory holds no results.
    ReportError
        When the PDF cannot be printed (no chromium); the HTML is written first.
    """
    formats = [str(f).lower() for f in formats]
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ValueError(f"formats must be a non-empty subset of {FORMATS}, got {list(formats)}")
    say = progress or (lambda step, done, total: None)
    res = results if isinstance(results, StudyResults) else load_results(results)
    _probe_writable(Path(res.root))  # before the figures: an unwritable directory fails at once
    say("figures", 0, 1)
    figures = build_figures(res)
    say("figures", 1, 1)
    html = pdf = None
    if "html" in formats:
        say("html", 0, 1)
        html = res.root / "index.html"
        atomic_write_text(html, html_text(res, figures))
        say("html", 1, 1)
    if "pdf" in formats:
        pngs = {}
        for i, f in enumerate(figures):
            say("images", i, len(figures))
            pngs[f.key] = figure_png(f.figure, dpi=PDF_DPI)
        say("images", len(figures), len(figures))
        say("pdf", 0, 1)
        pdf = render_pdf(res, figures=figures, pngs=pngs)
        say("pdf", 1, 1)
    return ReportFiles(html=html, pdf=pdf, n_figures=len(figures))
