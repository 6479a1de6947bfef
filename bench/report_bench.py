"""The report of the paper study (issue 24, item 7): how long ``flexopt report`` takes, and how big its files are.

``flexopt report DIR`` is run as a fresh process (the console script: ``from flexopt.cli import app; app()``)
on a copy of a results directory of the paper study (the tables only: the per-point caches are not copied;
the report never reads them), writing ``index.html`` and ``report.pdf`` (the study's ``[report] formats``).
Measured: wall time and CPU time (user + system of the child and its children: the image processes and
chromium), the size of the HTML and of the PDF, the PDF's pages.

The baseline is the same command on the code before the change (``--baseline REF``, by default the merge
base with ``main`` when it differs from HEAD; ``flexopt/`` of that commit extracted with ``git archive``), on
its own copy of the same results, in the same process and interleaved with the new runs (so both see the
same load).  Without a baseline commit, the baseline is this code rendering the HTML only (``--format html``).

The results: ``--results DIR`` (default ``reports/paper``); write them once with
``flexopt run studies/paper.toml`` (a few minutes).  Target: at most 20 s wall on 2 cores, the HTML at most
8 MB.  The last line is one JSON object with ``report_s``, ``report_cpu_s``, ``html_mb``, ``pdf_mb``,
``pdf_pages``, ``baseline`` (the same keys for the baseline and its ref) and ``baseline_over_new`` (ratio of
the wall medians).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from compile_bench import baseline_ref, checkout_source  # noqa: E402  (the same baseline as compile_bench)

TARGET_S = 20.0
TARGET_HTML_MB = 8.0
_APP = "import sys; from flexopt.cli import app; sys.argv[0] = 'flexopt'; sys.exit(app())"


def copy_results(src: Path, dest: Path) -> Path:
    """The results' tables, metadata and study copy (no per-point caches, no earlier report)."""
    dest.mkdir(parents=True)
    for p in src.iterdir():
        if p.is_file() and p.name not in ("index.html", "report.pdf", ".flexopt.lock"):
            shutil.copy2(p, dest / p.name)
    return dest


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_report(code_root: Path, results: Path, tmp: Path, formats: str | None = None) -> dict:
    """One ``flexopt report`` process: wall and CPU seconds, file sizes, PDF pages."""
    env = dict(os.environ, PYTHONPATH=str(code_root), FLEXOPT_CACHE=str(tmp / "cache"))
    for name in ("index.html", "report.pdf"):
        (results / name).unlink(missing_ok=True)
    cmd = [sys.executable, "-P", "-c", _APP, "report", str(results.resolve()), "--quiet"] + (["--format", formats] if formats else [])
    cpu0, t0 = _children_cpu(), time.perf_counter()
    # run outside the repository: with ``-c`` the working directory comes first on sys.path, and the baseline
    # must import its own flexopt (PYTHONPATH), not this tree's
    r = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    if r.returncode != 0:
        raise SystemExit(f"flexopt report failed ({code_root}):\n{r.stderr[-3000:]}")
    html, pdf = results / "index.html", results / "report.pdf"
    pages = None
    if pdf.is_file() and shutil.which("pdfinfo"):
        info = subprocess.run(["pdfinfo", str(pdf)], capture_output=True, text=True).stdout
        m = re.search(r"^Pages:\s+(\d+)", info, re.M)
        pages = int(m.group(1)) if m else None
    return {"report_s": wall, "report_cpu_s": cpu, "html_mb": html.stat().st_size / 1e6 if html.is_file() else None,
            "pdf_mb": pdf.stat().st_size / 1e6 if pdf.is_file() else None, "pdf_pages": pages}


def _median(rows: list[dict]) -> dict:
    out = dict(rows[-1])
    for k in ("report_s", "report_cpu_s"):
        out[k] = statistics.median(r[k] for r in rows)
    return out


def line(name: str, r: dict) -> str:
    pdf = f", PDF {r['pdf_mb']:.2f} MB, {r['pdf_pages']} pages" if r.get("pdf_mb") is not None else ""
    html = f"HTML {r['html_mb']:.2f} MB" if r.get("html_mb") is not None else "no HTML"
    return f"{name:34s} {r['report_s']:6.2f} s wall, {r['report_cpu_s']:6.2f} s CPU; {html}{pdf}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=ROOT / "reports" / "paper",
                    help="a results directory of studies/paper.toml (default reports/paper)")
    ap.add_argument("--baseline", default=None, help="git ref of the code to compare against")
    ap.add_argument("--no-baseline", action="store_true", help="compare with this code's HTML-only render")
    ap.add_argument("--runs", type=int, default=1, help="timed runs of each (the median is reported)")
    ap.add_argument("--save", action="store_true", help="also write the JSON line to bench/results/report_bench.json")
    args = ap.parse_args()
    if not (args.results / "summary.csv").is_file():
        raise SystemExit(f"{args.results}: no results of the paper study; write them once with "
                         f"`flexopt run studies/paper.toml --out-dir {args.results}` or pass --results DIR")
    ref = None if args.no_baseline else baseline_ref(args.baseline)
    with tempfile.TemporaryDirectory(prefix="flexopt-report-bench-") as tmp_s:
        tmp = Path(tmp_s)
        new_dir = copy_results(args.results, tmp / "new")
        base_dir = copy_results(args.results, tmp / "base")
        base_root, base_formats, base_name = ROOT, "html", "this code, HTML only"
        if ref is not None and checkout_source(ref, tmp / "base-src"):
            base_root, base_formats, base_name = tmp / "base-src", None, f"baseline {ref[:10]}"
        run_report(ROOT, new_dir, tmp)  # untimed warm-up (bytecode, font cache)
        run_report(base_root, base_dir, tmp, base_formats)
        new, base = [], []
        for _ in range(max(1, args.runs)):  # interleaved: both see the same load
            new.append(run_report(ROOT, new_dir, tmp))
            base.append(run_report(base_root, base_dir, tmp, base_formats))
        new_r, base_r = _median(new), _median(base)
    print(line("flexopt report (this code)", new_r))
    print(line(base_name, base_r))
    ratio = base_r["report_s"] / new_r["report_s"]
    print(f"target: <= {TARGET_S:g} s wall ({'met' if new_r['report_s'] <= TARGET_S else 'NOT met'}), HTML <= "
          f"{TARGET_HTML_MB:g} MB ({'met' if (new_r['html_mb'] or 0) <= TARGET_HTML_MB else 'NOT met'}); "
          f"baseline / new wall: {ratio:.2f}; load average {os.getloadavg()[0]:.2f}")
    out = json.dumps({**{k: (round(v, 3) if isinstance(v, float) else v) for k, v in new_r.items()},
                      "target_s": TARGET_S, "target_html_mb": TARGET_HTML_MB,
                      "baseline": {"ref": ref if base_formats is None else None, "formats": base_formats or "study",
                                   **{k: (round(v, 3) if isinstance(v, float) else v) for k, v in base_r.items()}},
                      "baseline_over_new": round(ratio, 3), "runs": max(1, args.runs),
                      "load_average": round(os.getloadavg()[0], 2)})
    if args.save:
        (ROOT / "bench" / "results" / "report_bench.json").write_text(out + "\n")
    print(out)


if __name__ == "__main__":
    main()
