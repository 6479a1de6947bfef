"""HTML and PDF reports rendered from saved study results only (never recomputes).

>>> from flexopt.reports import render_report        # doctest: +SKIP
>>> render_report("reports/quick", formats=("html", "pdf")).paths  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..studies.results import StudyResults, atomic_write_text, load_results
from .figures import FIGURES, ReportFigure, build_figures, figure_png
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
    figures = build_figures(res, progress=lambda done, total: say("figures", done, total))
    say("figures", len(FIGURES), len(FIGURES))
    html = pdf = None
    with _ImageDrawer(figures if "pdf" in formats else [], PDF_DPI) as images:
        if "html" in formats:  # while the images for the PDF are drawn in the background
            say("html", 0, 1)
            html = res.root / "index.html"
            atomic_write_text(html, html_text(res, figures))
            say("html", 1, 1)
        if "pdf" in formats:
            pngs = images.collect(lambda done: say("images", done, len(figures)))
            say("pdf", 0, 1)
            pdf = render_pdf(res, figures=figures, pngs=pngs)
            say("pdf", 1, 1)
    return ReportFiles(html=html, pdf=pdf, n_figures=len(figures))


_DRAWING: list[ReportFigure] = []  # the figures a forked drawing process inherits


def _draw(args: tuple[int, int]) -> bytes:
    index, dpi = args
    return figure_png(_DRAWING[index].figure, dpi=dpi)


class _ImageDrawer:
    """PNG images of the figures, drawn by :data:`IMAGE_WORKERS` forked processes while the caller goes on (the
    figures are inherited, not pickled); serially where fork is not available or with one worker."""

    def __init__(self, figures: list[ReportFigure], dpi: int):
        self.figures, self.dpi = figures, dpi
        self.pool = None
        self.futures: list = []

    def __enter__(self) -> "_ImageDrawer":
        import multiprocessing as mp
        import os

        workers = min(IMAGE_WORKERS, os.cpu_count() or 1, len(self.figures))
        if workers >= 2 and "fork" in mp.get_all_start_methods():
            from concurrent.futures import ProcessPoolExecutor

            _DRAWING[:] = self.figures
            self.pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"))
            order = sorted(range(len(self.figures)), key=lambda i: -len(self.figures[i].figure.axes))
            futures = {i: self.pool.submit(_draw, (i, self.dpi)) for i in order}  # the biggest first
            self.futures = [futures[i] for i in range(len(self.figures))]
        return self

    def collect(self, progress: Callable[[int], None]) -> dict[str, bytes]:
        """Figure key -> PNG bytes, every figure (``progress(done)`` as they come)."""
        out: dict[str, bytes] = {}
        for i, f in enumerate(self.figures):
            progress(i)
            out[f.key] = self.futures[i].result() if self.futures else figure_png(f.figure, dpi=self.dpi)
        progress(len(self.figures))
        return out

    def __exit__(self, *exc) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
        _DRAWING.clear()


#: processes drawing the PDF's images (at most the CPUs)
IMAGE_WORKERS = 2
