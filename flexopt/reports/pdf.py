"""``report.pdf``: the HTML report's print layout printed by headless chromium.

The PDF is the same page as ``index.html`` (:func:`~flexopt.reports.html.html_text` with ``static=True``:
the static matplotlib figures as images, a print stylesheet) printed with ``chromium --headless
--print-to-pdf --no-pdf-header-footer --generate-pdf-document-outline``: a contents page with links, one
bookmark per heading (the PDF outline), a page number on every page (CSS ``@page`` margin boxes), a caption
under every figure and tables that wrap instead of cutting text.  Why this route: ``docs/reports.md``.

Chromium is found on the ``PATH`` (``chromium``, ``chromium-browser``, ``google-chrome``) or named by
``$FLEXOPT_CHROMIUM``; without it the PDF fails with :class:`ReportError` (code ``chromium_missing``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from ..studies.results import StudyResults, atomic_write_bytes
from .figures import ReportFigure, build_figures, figure_png

__all__ = ["render_pdf", "ReportError", "find_chromium", "print_to_pdf", "PDF_DPI", "CHROMIUM_TIMEOUT_S"]

#: resolution of the figures printed in the PDF
PDF_DPI = 110
#: the longest a chromium print may take
CHROMIUM_TIMEOUT_S = 180.0
_NAMES = ("chromium", "chromium-browser", "google-chrome")


class ReportError(RuntimeError):
    """A report that cannot be written for a reason outside the results: ``code`` (``chromium_missing``,
    ``chromium_failed``) and the sentence."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


def find_chromium() -> str | None:
    """The chromium executable: ``$FLEXOPT_CHROMIUM``, else the first of chromium, chromium-browser,
    google-chrome on the PATH; None when there is none."""
    named = os.environ.get("FLEXOPT_CHROMIUM")
    if named:
        return shutil.which(named) or (named if Path(named).is_file() else None)
    return next((p for p in map(shutil.which, _NAMES) if p), None)


def print_to_pdf(html_path: Path, pdf_path: Path, profile: Path) -> None:
    """Print an HTML file to PDF with headless chromium (no network, no header or footer, with an outline)."""
    exe = find_chromium()
    if exe is None:
        raise ReportError("chromium_missing", "the PDF report needs chromium (apt install chromium, or set "
                                              "FLEXOPT_CHROMIUM); render the HTML only with --format html")
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-extensions", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-default-apps", "--mute-audio", "--proxy-server=127.0.0.1:9", "--proxy-bypass-list=<-loopback>",
           f"--user-data-dir={profile}", "--no-pdf-header-footer", "--generate-pdf-document-outline",
           f"--print-to-pdf={pdf_path}", html_path.resolve().as_uri()]
    try:
        env = dict(os.environ, DBUS_SESSION_BUS_ADDRESS="disabled:", DBUS_SYSTEM_BUS_ADDRESS="disabled:")  # no bus
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=CHROMIUM_TIMEOUT_S, env=env)
    except subprocess.TimeoutExpired:
        raise ReportError("chromium_failed", f"chromium did not print the PDF within {CHROMIUM_TIMEOUT_S:g} s") \
            from None
    if r.returncode != 0 or not pdf_path.is_file() or pdf_path.stat().st_size == 0:
        tail = (r.stderr or "").strip().splitlines()[-3:]
        raise ReportError("chromium_failed", f"chromium could not print the PDF (exit {r.returncode})"
                          + (": " + " | ".join(tail) if tail else ""))


def render_pdf(res: StudyResults, path: str | Path | None = None, figures: list[ReportFigure] | None = None,
               pngs: dict[str, bytes] | None = None) -> Path:
    """Write ``report.pdf`` (default: in the results directory), atomically.

    Parameters
    ----------
    res : StudyResults
        The loaded results.
    path : path, optional
        The PDF to write.
    figures : list of ReportFigure, optional
        The figures (default: :func:`~flexopt.reports.figures.build_figures`).
    pngs : dict, optional
        Figure key -> PNG bytes already drawn at :data:`PDF_DPI` (the others are drawn here).

    Raises
    ------
    ReportError
        Without chromium, or when chromium fails.
    """
    from .html import html_text

    path = Path(path) if path is not None else res.root / "report.pdf"
    figures = build_figures(res) if figures is None else figures
    pngs = dict(pngs or {})
    for f in figures:
        if f.key not in pngs:
            pngs[f.key] = figure_png(f.figure, dpi=PDF_DPI)
    text = html_text(res, figures, dpi=PDF_DPI, static=True, pngs=pngs)
    with tempfile.TemporaryDirectory(prefix="flexopt-pdf-") as tmp:
        page, out = Path(tmp) / "report.html", Path(tmp) / "report.pdf"
        page.write_text(text, "utf-8")
        print_to_pdf(page, out, Path(tmp) / "profile")
        atomic_write_bytes(path, out.read_bytes())
    return path
