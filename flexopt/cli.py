"""The ``flexopt`` command line (typer): thin wrappers over flexopt.studies and flexopt.reports.

Exit codes: 0 ok; 1 some task failed (the results were still written), or the
results directory failed after some points were computed; 2 bad input or usage
(bad study file, a study beyond the resource limits, bad option, missing
results, a results directory that cannot be created or written): a one-line
message and detail lines on stderr, no traceback, nothing written;
3 ``export`` refused: a check failed (the run's closed loop, the study's
[limits], continuity), nothing written;
130 interrupted by SIGINT, 143 by SIGTERM (the workers are stopped, finished
points are kept, the metadata says what is missing; a re-run resumes).

A run holds a lock on its results directory: a second run on the same
directory waits for the first (then reuses its points), with a message.

Option names mean one thing in every command: ``--out-dir`` a results directory (run, sweep, robustness,
compare), ``--output`` a file (export), ``--format`` report formats (run, sweep, robustness, report),
``--file-format`` a file format (export). The old spellings (``--out`` for both, export's ``--format``/``-f``)
still work and print a deprecation warning on stderr; the exit code is the same.

The module imports only typer, rich and the standard library at load; each command imports the layers it
uses when it runs (``flexopt --help`` and ``--version`` load neither numpy nor Pyomo, ``validate`` neither numba
nor Pyomo; ``tests/test_cli.py`` checks it, ``bench/cli_bench.py`` times it).
"""

from __future__ import annotations

import contextlib
import inspect
import json
import math
import re
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Callable, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table as _RichTable
from rich.text import Text

from . import __version__

__all__ = ["app", "main"]

EXIT_OK, EXIT_FAILURES, EXIT_BAD_INPUT = 0, 1, 2

app = typer.Typer(
    name="flexopt",
    help="Rest-to-rest motion of planar flexible manipulators through backward recursion: "
         "run studies, sweep t_f, compare planners, render reports.",
    epilog="Examples:\n\n"
           "  flexopt validate studies/*.toml\n\n"
           "  flexopt run studies/paper.toml\n\n"
           "  flexopt sweep studies/sweep.toml --tf 1:8:0.25\n\n"
           "  flexopt robustness studies/paper.toml\n\n"
           "  flexopt report reports/paper --format html,pdf\n\n"
           "  flexopt arm table1 --theta 0,1.57 --modes 2\n\n"
           "Renamed options (the old spelling still works, with a warning): --out is --out-dir in run, sweep, "
           "robustness and compare, --output in export; export's --format/-f is --file-format.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
)


def _command(epilog: str) -> Callable:
    """``@app.command`` with the docstring as help and the epilog, both shown as written: a bracketed section
    name like "[robustness]" is text, not rich markup."""
    def register(fn: Callable) -> Callable:
        text = re.sub(r"(?<!\n)\n(?!\n)", " ", inspect.getdoc(fn) or "")  # a paragraph is one line: rich wraps it
        return app.command(help=escape(text), epilog=escape(epilog))(fn)

    return register


def _show_version(value: bool) -> None:
    if value:
        typer.echo(f"flexopt {__version__}")
        raise typer.Exit(EXIT_OK)


@app.callback()
def _root(version: Annotated[bool, typer.Option("--version", callback=_show_version, is_eager=True,
                                                help="Print the version and exit.")] = False) -> None:
    """Rest-to-rest motion of planar flexible manipulators through backward recursion."""


_out = Console(highlight=False, soft_wrap=True, width=None if sys.stdout.isatty() else 150)
_err = Console(stderr=True, highlight=False, soft_wrap=True)

Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="Print only errors.")]
Verbose = Annotated[bool, typer.Option("--verbose", "-v", help="Print one line per finished task.")]
OutDir = Annotated[Optional[Path], typer.Option("--out-dir", "-o", file_okay=False,
                                                 help="Results directory (default: reports/<study-name>); "
                                                      "was --out.")]
OldOutDir = Annotated[Optional[Path], typer.Option("--out", file_okay=False, hidden=True,
                                                    help="Deprecated spelling of --out-dir.")]
Workers = Annotated[int, typer.Option("--workers", "-j", min=1, max=64,
                                      help="Worker processes for independent tasks (1: serial).")]
Formats = Annotated[Optional[str], typer.Option("--format", "-f",
                                                help=escape("Report formats, comma separated: html,pdf "
                                                            "(default: the study's [report] formats)."))]
NoReport = Annotated[bool, typer.Option("--no-report", help="Write the result files only.")]
BackendName = Annotated[Optional[str], typer.Option("--backend", "-b",
                                                     help="Execution backend: serial, process, dask (default: serial "
                                                          "for -j 1, else process; dask with --scheduler); "
                                                          "registered: see flexopt.studies.BACKENDS.")]
Scheduler = Annotated[Optional[str], typer.Option("--scheduler", metavar="ADDRESS",
                                                  help="Dask scheduler address, e.g. tcp://host:8786 (implies "
                                                       "--backend dask; default $DASK_SCHEDULER_ADDRESS; neither: "
                                                       "a LocalCluster of -j worker processes).")]


def _limit_option(name: str):
    """A resource-limit option, from its one declaration (flexopt.studies.bounds.LIMITS)."""
    from .studies.bounds import LIMITS

    spec = LIMITS[name]
    return Annotated[Optional[str], typer.Option(spec.option, help=escape(spec.help), show_default=False)]


MaxSamples = _limit_option("max_samples")
MaxMemory = _limit_option("max_memory")
MaxGeneration = _limit_option("max_generation")
_TF_HELP = escape("t_f grid START:STOP:STEP (stop included) or a list 2,3,5 (s); overrides [sweep].")
_RATE_HELP = escape("Controller rate in Hz (default: the study's [export] rate, 1000).")


# ----------------------------------------------------------------------------- helpers
def _bad_input(summary: str, details: list[str] | tuple[str, ...] = ()) -> typer.Exit:
    _err.print(f"error: {summary}", markup=False)
    for line in details:
        _err.print(line, markup=False)
    return typer.Exit(EXIT_BAD_INPUT)


def _renamed(old: str, new: str, old_value, new_value):
    """The value of an option given by its new or its old spelling (the old one with a warning on stderr);
    both at once is bad input."""
    if old_value is None:
        return new_value
    if new_value is not None:
        raise _bad_input(f"{old} and {new} both given: {old} is the old spelling of {new}; give {new} only")
    _err.print(f"warning: {old} is deprecated (renamed {new}); it still works, for now", markup=False)
    return old_value


def _load(path: Path):
    from .studies import StudyError, load_study

    try:
        return load_study(path)
    except StudyError as exc:
        raise _bad_input(exc.summary, exc.detail_lines()) from None


def _formats(text: str | None, default: list[str]) -> list[str]:
    if text is None:
        return list(default)
    vals = [f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in vals if f not in ("html", "pdf")]
    if not vals or bad:
        raise _bad_input(f"--format {text!r}: expected a comma-separated subset of html,pdf")
    return list(dict.fromkeys(vals))


def _out_dir(out: Path | None, name: str) -> Path:
    d = out if out is not None else Path("reports") / name
    if d.exists() and not d.is_dir():
        raise _bad_input(f"--out-dir {d}: exists and is not a directory")
    return d


class Table(_RichTable):
    """rich Table whose headers and cells are plain text (units like "[m]" are not markup)."""

    def add_column(self, header="", *args, **kw):
        return super().add_column(Text(str(header)), *args, **kw)

    def add_row(self, *cells, **kw):
        return super().add_row(*[Text(str(c)) for c in cells], **kw)


class _RichProgress:
    """rich progress bars for the runner's phases (plan, run, sweep)."""

    def __init__(self, enabled: bool, verbose: bool):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self.verbose = verbose
        self.enabled = enabled
        self.bar = Progress(SpinnerColumn(), TextColumn("{task.description:<22}"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), console=_err, disable=not enabled, transient=False)
        self.tasks: dict[str, int] = {}

    def __enter__(self):
        self.started = False  # the bars start with the first phase (after the checks, the lock, the metadata)
        return self

    def __exit__(self, *exc):
        if self.started:
            self.bar.stop()

    def phase(self, name: str, total: int, reused: int) -> None:
        if not self.started:
            self.bar.start()
            self.started = True
        label = {"plan": "planning", "run": "closed-loop runs", "sweep": "t_f sweep",
                 "robustness plans": "robustness: planning",
                 "robustness": "robustness: plants"}.get(name, name)
        if reused:
            label += f" ({reused} cached)"
        self.tasks[name] = self.bar.add_task(label, total=total, completed=reused)

    def advance(self, name: str, label: str, status: str) -> None:
        self.bar.advance(self.tasks[name])
        if self.verbose and self.enabled:
            self.bar.console.print(f"  {name:<5} {label}: {status}", markup=False)

    def log(self, text: str) -> None:
        if self.verbose and self.enabled:
            self.bar.console.print(text, markup=False)


def _fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


_TEXT_COLS = ("planner", "scenario", "controller", "status")


def _summary_table(df, title: str = "summary") -> Table:
    cols = [("planner", "planner"), ("scenario", "scenario"), ("controller", "controller"), ("tf_s", "t_f [s]"),
            ("status", "status"),
            ("residual_peak_m", "resid. tip [m]"), ("final_error_rad", "|e_θ(t_f)| [rad]"),
            ("e2", "|e|²"), ("peak_u1_Nm", "peak u1 [Nm]"), ("peak_u2_Nm", "peak u2 [Nm]"), ("valid", "valid")]
    cols = [(c, h) for c, h in cols if c in df.columns]
    t = Table(title=title, show_lines=False)
    for _, h in cols:
        t.add_column(h, overflow="fold")
    for _, row in df.iterrows():
        t.add_row(*[_fmt(row[c]) if c not in _TEXT_COLS else str(row[c]) for c, _ in cols])
    return t


class _ReportProgress:
    """rich progress bars for the report's steps (figures, HTML, the PDF's images, the PDF print)."""

    LABELS = {"figures": "report: figures", "html": "report: HTML", "images": "report: PDF images",
              "pdf": "report: PDF (chromium)"}

    def __init__(self, enabled: bool):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self.bar = Progress(SpinnerColumn(), TextColumn("{task.description:<24}"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), console=_err, disable=not enabled, transient=False)
        self.tasks: dict[str, int] = {}

    def __enter__(self):
        self.bar.start()
        return self

    def __exit__(self, *exc):
        self.bar.stop()

    def __call__(self, step: str, done: int, total: int) -> None:
        if step not in self.tasks:
            self.tasks[step] = self.bar.add_task(self.LABELS.get(step, f"report: {step}"), total=total)
        self.bar.update(self.tasks[step], completed=done, total=total)


def _render(out_dir: Path, formats: list[str], quiet: bool, code: int = EXIT_FAILURES) -> list[Path]:
    from .reports import ReportError, render_report

    try:
        with _ReportProgress(not quiet) as progress:
            files = render_report(out_dir, formats=formats, progress=progress)
    except OSError as exc:
        _err.print(f"error: cannot write the report in {out_dir}: {exc.strerror or exc}", markup=False)
        raise typer.Exit(code) from None
    except ReportError as exc:
        _err.print(f"error: {out_dir}: {exc} [{exc.code}]", markup=False)
        if "html" in formats and "pdf" in formats and (Path(out_dir) / "index.html").is_file():
            _err.print(f"  the HTML was written: {Path(out_dir) / 'index.html'}", markup=False)
        raise typer.Exit(code) from None
    if not quiet:
        for f in files.paths:
            _out.print(f"report: {f}", markup=False)
    return files.paths


def _finish(run, quiet: bool) -> None:
    if not quiet:
        counts = ", ".join(f"{g} {c['computed']} computed/{c['reused']} cached" for g, c in run.counts.items())
        _out.print(f"results: {run.out_dir}  ({counts}; {run.seconds:.1f} s)", markup=False)
        if run.critical_tf is not None:
            _out.print(f"critical t_f (|e|² criterion): {run.critical_tf:g} s", markup=False)
    if run.failures:
        _err.print(f"{len(run.failures)} task(s) failed (results were written):", markup=False)
        for f in run.failures[:20]:
            _err.print(f"  {f}", markup=False)
        raise typer.Exit(EXIT_FAILURES)


def _backend(name: str | None, workers: int, scheduler: str | None = None):
    from .studies import BACKENDS, make_backend
    from .studies.errors import did_you_mean

    if name is not None and name not in BACKENDS:
        hint = did_you_mean(name, BACKENDS)
        raise _bad_input(f"--backend {name!r}: no such backend" + (f"; did you mean {hint!r}?" if hint else ""),
                         [f"  expected one of: {', '.join(BACKENDS)}"])
    if scheduler is None:
        return make_backend(workers, name)
    if name not in (None, "dask"):
        raise _bad_input(f"--scheduler {scheduler!r} needs --backend dask, not {name!r}")
    return make_backend(workers, "dask", scheduler=scheduler)


def _start(chosen, quiet: bool):
    """Enter the backend: one that cannot start (unreachable scheduler) is bad input, before anything is written."""
    from .studies import BackendUnavailable

    try:
        backend = chosen.__enter__()
    except BackendUnavailable as exc:
        raise _bad_input(str(exc)) from None
    describe = getattr(backend, "describe", None)
    if not quiet and callable(describe):
        _err.print(describe(), markup=False)
    return backend


def _limits(max_samples: str | None, max_memory: str | None, max_generation: str | None):
    from .studies.bounds import Limits

    try:
        return Limits.from_text(max_samples=max_samples, max_memory=max_memory, max_generation=max_generation)
    except ValueError as exc:
        raise _bad_input(str(exc)) from None


def _interrupted(exc: BaseException, out_dir: Path | None) -> typer.Exit:
    import signal

    from .studies.interrupts import exit_code

    code = exit_code(exc)
    name = signal.Signals(code - 128).name if code > 128 else "interrupt"
    where = f"; the finished points are stored under {out_dir}; run again to resume" if out_dir else ""
    _err.print(f"interrupted ({name}){where}", markup=False)
    return typer.Exit(code)


def _execute(loaded, out_dir: Path, parts, workers: int, quiet: bool, verbose: bool, tf_grid=None,
             command: str = "run", backend: str | None = None, scheduler: str | None = None, limits=None):
    from .studies import OutputDirError, StudyError, run_study
    from .studies.runner import check_resources

    chosen = _backend(backend, workers, scheduler)
    try:
        # beyond the limits: refused before a backend starts (a Dask cluster takes seconds) and nothing written
        check_resources(loaded, parts, tf_grid, int(getattr(chosen, "workers", 1) or 1), limits)
        with ExitStack() as stack:
            backend = _start(chosen, quiet)
            stack.push(chosen)  # its __exit__ closes it (cancelling on an error)
            progress = stack.enter_context(_RichProgress(not quiet, verbose))
            return run_study(loaded, out_dir, backend=backend, parts=parts, tf_grid=tf_grid, progress=progress,
                             command=command, limits=limits,
                             on_wait=lambda msg: _err.print(f"waiting: {msg}", markup=False))
    except StudyError as exc:  # beyond the resource limits: nothing was written
        raise _bad_input(exc.summary, exc.detail_lines()) from None
    except OutputDirError as exc:
        _err.print(f"error: cannot write the results: {exc}" + (" (the points computed so far are kept where they "
                   "could be written)" if exc.partial else ""), markup=False)
        raise typer.Exit(EXIT_FAILURES if exc.partial else EXIT_BAD_INPUT) from None


@contextlib.contextmanager
def _interruptible(out_dir: Path | None = None):
    """SIGINT/SIGTERM end the command with 130/143 (flexopt.studies.interrupts), never a traceback."""
    from .studies.interrupts import guard

    try:
        with guard():
            yield
    except KeyboardInterrupt as exc:
        raise _interrupted(exc, out_dir) from None


def _study_or_example(study: Path | None, example: str | None) -> Path:
    """The study file: the argument, or the shipped study ``--example`` names (``list``: print the names, exit 0)."""
    from .studies.examples import example_names, example_path

    if (study is None) == (example is None):
        raise _bad_input("give a study file or --example NAME (not both)",
                         [f"  shipped studies: {', '.join(example_names())}"])
    if example is None:
        return study
    if example == "list":
        typer.echo("\n".join(example_names()))
        raise typer.Exit(0)
    try:
        return example_path(example)
    except KeyError as exc:
        raise _bad_input(str(exc.args[0])) from None


# ----------------------------------------------------------------------------- commands
@_command("Examples:\n\n  flexopt run studies/paper.toml\n\n"
          "  flexopt run studies/quick.toml --out-dir /tmp/quick --format html -j 1\n\n"
          "  flexopt run --example paper\n\n"
          "Re-running recomputes only the points whose configuration changed or whose files are missing.")
def run(study: Annotated[Optional[Path], typer.Argument(help="Study file (TOML).")] = None,
        example: Annotated[Optional[str], typer.Option(
            "--example", help="Run a shipped study by name (paper, quick, ...); '--example list' lists them.")] = None,
        out: OutDir = None, workers: Workers = 2, backend: BackendName = None, scheduler: Scheduler = None,
        format: Formats = None, no_report: NoReport = False, quiet: Quiet = False, verbose: Verbose = False,
        max_samples: MaxSamples = None, max_memory: MaxMemory = None, max_generation: MaxGeneration = None,
        out_old: OldOutDir = None) -> None:
    """Run everything in a study (planners x t_f x scenarios, the t_f sweep, the robustness analysis) and write
    the report."""
    out = _renamed("--out", "--out-dir", out_old, out)
    loaded = _load(_study_or_example(study, example))
    fmts = _formats(format, loaded.study.report.formats)
    limits = _limits(max_samples, max_memory, max_generation)
    out_dir = _out_dir(out, loaded.name)
    parts = ("runs",) + (("sweep",) if loaded.study.sweep is not None else ()) + (
        ("robustness",) if loaded.study.robustness is not None else ())
    with _interruptible(out_dir):
        result = _execute(loaded, out_dir, parts, workers, quiet, verbose, backend=backend, scheduler=scheduler,
                          limits=limits)
        if not quiet and not result.summary.empty:
            _out.print(_summary_table(result.summary, f"{loaded.name}: summary"))
        if not quiet:
            _print_remedies(out_dir, loaded.name)
        if not no_report:
            _render(out_dir, fmts, quiet)
    _finish(result, quiet)


@_command("Examples:\n\n  flexopt sweep studies/sweep.toml\n\n"
          "  flexopt sweep studies/paper.toml --tf 1:8:0.25\n\n"
          "  flexopt sweep studies/paper.toml --tf 2,3,5 --no-report")
def sweep(study: Annotated[Path, typer.Argument(help="Study file (TOML).")],
          tf: Annotated[Optional[str], typer.Option("--tf", help=_TF_HELP)] = None,
          out: OutDir = None, workers: Workers = 2, backend: BackendName = None, scheduler: Scheduler = None,
          format: Formats = None, no_report: NoReport = False, quiet: Quiet = False, verbose: Verbose = False,
          max_samples: MaxSamples = None, max_memory: MaxMemory = None, max_generation: MaxGeneration = None,
          out_old: OldOutDir = None) -> None:
    """Sweep the travelling time t_f: |e|^2(t_f) of the quintic (Fig. 3) and the sweep planners' closed loops."""
    from .studies import parse_tf_grid

    out = _renamed("--out", "--out-dir", out_old, out)
    loaded = _load(study)
    grid = None
    if tf is not None:
        try:
            grid = parse_tf_grid(tf)
        except ValueError as exc:
            raise _bad_input(str(exc)) from None
    elif loaded.study.sweep is None:
        raise _bad_input(f"{study}: no [sweep] section; give a grid with --tf START:STOP:STEP")
    from .studies.schema import sweep_issues

    for issue in sweep_issues(loaded.study):
        raise _bad_input(f"{study}: cannot sweep: {issue.describe()}")
    fmts = _formats(format, loaded.study.report.formats)
    limits = _limits(max_samples, max_memory, max_generation)
    out_dir = _out_dir(out, loaded.name)
    with _interruptible(out_dir):
        result = _execute(loaded, out_dir, ("sweep",), workers, quiet, verbose, tf_grid=grid, command="sweep",
                          backend=backend, scheduler=scheduler, limits=limits)
        if not no_report:
            _render(out_dir, fmts, quiet)
    _finish(result, quiet)


@_command("Examples:\n\n  flexopt robustness studies/paper.toml\n\n"
          "  flexopt robustness studies/paper.toml -j 2 --no-report\n\n"
          "Resumable: each chunk of plants of one plan is a point; a re-run computes only the missing ones.")
def robustness(study: Annotated[Path, typer.Argument(help=escape("Study file (TOML) with a [robustness] section."))],
               out: OutDir = None, workers: Workers = 2, backend: BackendName = None, scheduler: Scheduler = None,
               format: Formats = None, no_report: NoReport = False, quiet: Quiet = False,
               verbose: Verbose = False, max_samples: MaxSamples = None, max_memory: MaxMemory = None,
               max_generation: MaxGeneration = None, out_old: OldOutDir = None) -> None:
    """Run the study's [robustness] analysis only: sensitivity curves, the 2-D map, the Monte Carlo."""
    out = _renamed("--out", "--out-dir", out_old, out)
    loaded = _load(study)
    if loaded.study.robustness is None:
        raise _bad_input(f"{study}: no [robustness] section", ["  add [robustness] with [robustness.sensitivity], "
                                                              "[robustness.map] or [robustness.monte_carlo]"])
    fmts = _formats(format, loaded.study.report.formats)
    limits = _limits(max_samples, max_memory, max_generation)
    out_dir = _out_dir(out, loaded.name)
    with _interruptible(out_dir):
        result = _execute(loaded, out_dir, ("robustness",), workers, quiet, verbose, command="robustness",
                          backend=backend, scheduler=scheduler, limits=limits)
        if not quiet:
            _out.print(_robustness_table(out_dir, loaded.name))
            _print_remedies(out_dir, loaded.name)
        if not no_report:
            _render(out_dir, fmts, quiet)
    _finish(result, quiet)


def _print_remedies(out_dir: Path, name: str) -> None:
    """The display tables of the "remedies" section (:func:`flexopt.reports.tables.build_tables`), when written."""
    from .reports.tables import build_tables
    from .studies.results import REMEDIES, load_results

    if not (out_dir / REMEDIES).exists():
        return
    for t in build_tables(load_results(out_dir), sections=("remedies",)):
        table = Table(title=f"{name}: {t.title}", caption=t.note if len(t.note) < 400 else None)
        for h in t.headers:
            table.add_column(h, overflow="fold")
        for r in t.rows:
            table.add_row(*r)
        _out.print(table)


def _robustness_table(out_dir: Path, name: str) -> Table:
    """Insensitivity widths and Monte Carlo percentiles per planner x t_f (robustness.csv)."""
    from .studies.results import ROBUSTNESS, read_table

    df = read_table(out_dir / ROBUSTNESS)
    t = Table(title=f"{name}: robustness (widths: band where the residual stays within tolerance)")
    if df.empty:
        return t
    cols = [("planner", "planner"), ("tf_s", "t_f [s]"), ("analysis", "analysis"), ("parameter", "parameter"),
            ("residual_nominal_mm", "nominal [mm]"), ("width_pct", "width (% tol.)"), ("width_abs", "width (mm tol.)"),
            ("median_mm", "median [mm]"), ("p90_mm", "p90 [mm]"), ("p99_mm", "p99 [mm]"), ("max_mm", "max [mm]"),
            ("fraction_above_abs", "> tol [mm]"), ("n_failed", "failed")]
    cols = [(c, h) for c, h in cols if c in df.columns]
    for _, h in cols:
        t.add_column(h, overflow="fold")
    for _, row in df.iterrows():
        t.add_row(*[_fmt(row[c]) for c, _ in cols])
    return t


@_command("Examples:\n\n  flexopt compare studies/planners.toml\n\n"
          "  flexopt compare studies/paper.toml --scenario disturbed")
def compare(study: Annotated[Path, typer.Argument(help="Study file (TOML).")],
            scenario: Annotated[Optional[str], typer.Option("--scenario", "-s",
                                                            help="Only this scenario.")] = None,
            out: OutDir = None, workers: Workers = 2, backend: BackendName = None, scheduler: Scheduler = None,
            quiet: Quiet = False, verbose: Verbose = False, max_samples: MaxSamples = None,
            max_memory: MaxMemory = None, max_generation: MaxGeneration = None, out_old: OldOutDir = None) -> None:
    """Run the study's planners (no sweep) and print them side by side: one column per planner."""
    out = _renamed("--out", "--out-dir", out_old, out)
    loaded = _load(study)
    names = [s.name for s in loaded.study.scenarios]
    if scenario is not None and scenario not in names:
        from .studies.errors import did_you_mean

        hint = did_you_mean(scenario, names)
        raise _bad_input(f"--scenario {scenario!r}: no such scenario" + (f"; did you mean {hint!r}?" if hint else ""),
                         [f"  expected one of: {', '.join(names)}"])
    limits = _limits(max_samples, max_memory, max_generation)
    out_dir = _out_dir(out, loaded.name)
    with _interruptible(out_dir):
        result = _execute(loaded, out_dir, ("runs",), workers, quiet, verbose, command="compare", backend=backend,
                          scheduler=scheduler, limits=limits)
    df = result.summary
    if scenario is not None and not df.empty:
        df = df[df["scenario"] == scenario]
    if not df.empty:
        _out.print(_comparison_table(df, loaded.name))
    _finish(result, quiet)


def _comparison_table(df, name: str) -> Table:
    rows = [("status", "status"), ("J", "J (Eq. 14)"), ("J_recursion", "J by recursion"), ("e2", "|e|²"),
            ("residual_peak_m", "residual tip [m]"),
            ("final_error_rad", "|e_θ(t_f)| [rad]"), ("peak_u1_Nm", "peak u1 [Nm]"), ("peak_u2_Nm", "peak u2 [Nm]"),
            ("plan_seconds", "plan time [s]"), ("iterations", "iterations"), ("valid", "valid")]
    rows = [(c, h) for c, h in rows if c in df.columns]
    t = Table(title=f"{name}: planners side by side")
    t.add_column("")
    many = "controller" in df.columns and df["controller"].nunique() > 1
    labels = [f"{r.planner}\n{r.scenario}, t_f={r.tf_s:g}" + (f"\n{r.controller}" if many else "")
              for r in df.itertuples()]
    for lab in labels:
        t.add_column(lab, overflow="fold")
    for c, h in rows:
        t.add_row(h, *[_fmt(v) if c != "status" else str(v) for v in df[c].tolist()])
    return t


@_command("Examples:\n\n  flexopt report reports/paper\n\n  flexopt report reports/quick --format pdf")
def report(results_dir: Annotated[Path, typer.Argument(help="Results directory written by run/sweep/compare.")],
           format: Formats = None, quiet: Quiet = False) -> None:
    """Render index.html (interactive figures) / report.pdf (printed by headless chromium) from saved results,
    never recomputing anything; the progress goes to stderr."""
    from .studies import ResultsError, load_results

    try:
        res = load_results(results_dir)
    except ResultsError as exc:
        raise _bad_input(str(exc)) from None
    fmts = _formats(format, res.formats)
    if not res.complete and not quiet:
        _err.print(f"warning: {results_dir} holds the results of a run that did not finish ({res.state}); "
                   f"{len(res.missing)} point(s) missing" + (":" if res.missing else ""), markup=False)
        for m in res.missing[:20]:
            _err.print(f"  {m}", markup=False)
        if len(res.missing) > 20:
            _err.print(f"  ... and {len(res.missing) - 20} more (listed in the report)", markup=False)
    with _interruptible():
        _render(results_dir, fmts, quiet, code=EXIT_BAD_INPUT)


@_command("Examples:\n\n  flexopt export reports/paper --run optimal-tf003.0000-nominal-paper --rate 1000\n\n"
          "  flexopt export reports/paper --run planner=optimal,tf=3,scenario=nominal,controller=paper "
          "--file-format ros2\n\n  flexopt export reports/quick --run method-tf005.0000-nominal-scheduled "
          "--rate 10000 --file-format json --output /tmp/ref.json\n\n"
          "  flexopt export reports/paper --run optimal-tf005.0000-nominal-paper --file-format rosbag2 --no-effort\n\n"
          "Exit codes: 0 written; 2 bad input (nothing written); 3 a check failed (the run's closed loop, its "
          "valid flag, the [limits], continuity; nothing written; --allow-invalid writes a run flagged not valid "
          "or outside the limits, flagged in its metadata).")
def export(results_dir: Annotated[Path, typer.Argument(help="Results directory written by run/compare.")],
           run: Annotated[str, typer.Option("--run", "-r", help="A run name of summary.csv, or key=value pairs: "
                                            "planner, tf, scenario, controller, kind (e.g. planner=optimal,tf=3).")],
           rate: Annotated[Optional[float], typer.Option("--rate", help=_RATE_HELP)] = None,
           file_format: Annotated[Optional[str], typer.Option("--file-format", metavar="FORMAT",
                                                              help="csv (units in the column names, "
                                                                   "metadata in <file>.meta.json), json, ros2 "
                                                                   "(trajectory_msgs/JointTrajectory YAML), "
                                                                   "follow_joint_trajectory (the action goal), "
                                                                   "jtc_config (joint_trajectory_controller "
                                                                   "parameters), rosbag2, rosbag2_mcap; default "
                                                                   "csv; was --format/-f.",
                                                              show_default=False)] = None,
           output: Annotated[Optional[Path], typer.Option("--output", "-o", help="Output file (default: "
                                                          "RESULTS_DIR/exports/<run>-<rate>hz.<suffix>); was --out.",
                                                          dir_okay=False)] = None,
           recompute: Annotated[bool, typer.Option("--recompute", help="Recompute the backward recursion and the "
                                                   "gains from the stored trajectory instead of using the stored "
                                                   "reference.")] = False,
           effort: Annotated[bool, typer.Option("--effort/--no-effort", help="Write the Eq. (10) feedforward as the "
                                                "points' effort (joint_trajectory_controller accepts it only on an "
                                                "effort command interface).")] = True,
           allow_invalid: Annotated[bool, typer.Option("--allow-invalid", help=escape(
               "Write a run flagged not valid or outside [limits] (flagged in its metadata)."))] = False,
           quiet: Quiet = False,
           format_old: Annotated[Optional[str], typer.Option("--format", "-f", hidden=True,
                                                             help="Deprecated spelling of --file-format.")] = None,
           out_old: Annotated[Optional[Path], typer.Option("--out", hidden=True, dir_okay=False,
                                                           help="Deprecated spelling of --output.")] = None) -> None:
    """Write a stored run's reference for a real controller: Theta_d, Theta_d', Theta_d'', u_ff (Eq. 10),
    the desired tip deflections and the gains, sampled at the controller's rate, after the checks."""
    from .studies.export import ExportError, export_run

    file_format = _renamed("--format/-f", "--file-format", format_old, file_format)
    output = _renamed("--out", "--output", out_old, output)
    try:
        with _interruptible():  # Ctrl-C: exit 130, nothing written (the file is written atomically)
            res = export_run(results_dir, run, rate=rate, fmt=(file_format or "csv").strip().lower(), out=output,
                             recompute=recompute, effort=effort, allow_invalid=allow_invalid)
    except ExportError as exc:
        _err.print(f"error: {exc.summary}", markup=False)
        for line in exc.details:
            _err.print(line, markup=False)
        raise typer.Exit(exc.exit_code) from None
    if not quiet:
        ref = res.reference
        m = ref.metadata
        c = m["checks"]
        passed = ("checks passed: status, validity, limits "
                  f"[{', '.join(c['limits']) or 'none declared'}], continuity" if not c["allowed_invalid"] else
                  f"NOT VALID ({', '.join(c['invalid_codes'])}), written with --allow-invalid; continuity passed")
        _out.print(f"export: {res.path}  ({res.format}, run {m['run']}, {ref.n_samples} samples at {ref.rate:g} Hz, "
                   f"t_f = {m['tf_s']:g} s, {m['source']} reference, effort {'on' if m['effort'] else 'off'}; "
                   f"{passed}; reference sha256 {m['reference_sha256'][:12]})", markup=False)
        for extra in (f for f in res.files if f != res.path):
            _out.print(f"  also: {extra}", markup=False)
        for note in res.notes:
            _err.print(f"note: {note}", markup=False)


@_command("Examples:\n\n  flexopt identify studies/lab.toml lab/run1.bag --reference reports/lab/exports/plan.bag\n\n"
          "  flexopt identify studies/lab.toml run1.csv --reference plan.csv --reference-sha256 SHA "
          "--identify m_tip,EI,viscous\n\n"
          "Writes the fragment (default STUDY_DIR/identified.toml) and its report page (the same name, .html); "
          "a study includes it with [arm] from = \"identified.toml\" and `flexopt run` re-plans on it.\n\n"
          "Exit codes: 0 written; 1 the fit failed (nothing written); 2 bad input: the study, the record (a "
          "missing topic or column, stamps, dropped samples, NaNs, degrees, a short record) or a reference "
          "that does not match (nothing written).")
def identify(study: Annotated[Path, typer.Argument(help=escape("Study file (TOML) whose [arm] is the nominal plant."))],
             record: Annotated[Path, typer.Argument(help="The recorded run: a rosbag2 directory (sqlite3 or mcap) "
                                                    "or a CSV file.")],
             reference: Annotated[Path, typer.Option("--reference", "-R", help="The export that was sent (any "
                                                     "format flexopt export writes, with samples).")],
             output: Annotated[Optional[Path], typer.Option("--output", "-o", dir_okay=False,
                                                            help="The TOML fragment (default: "
                                                                 "STUDY_DIR/identified.toml).")] = None,
             joint_states: Annotated[Optional[str], typer.Option("--joint-states", help=escape("JointState topic "
                                                                 "(default [record] joint_states)."))] = None,
             strain: Annotated[Optional[str], typer.Option("--strain", help=escape("Strain-gauge topic (default "
                                                           "[record] strain)."))] = None,
             reference_sha256: Annotated[Optional[str], typer.Option("--reference-sha256", help="The reference's "
                                                                     "sha256 when the record does not carry it "
                                                                     "(a CSV).")] = None,
             what: Annotated[Optional[str], typer.Option("--identify", help=escape(
                 "Comma-separated: m_tip, EI, damping, viscous, coulomb (default [record] identify)."))] = None,
             quiet: Quiet = False) -> None:
    """Identify the plant (tip masses, EI, damping, joint friction) from a recorded run, with 95 % intervals and
    the reduced chi-square, as a TOML fragment a study includes, and a report page."""
    from pydantic import ValidationError

    from .reports.identification import write_identification_page
    from .studies.identify import identify_recorded, write_fragment
    from .studies.recorded import RecordError
    from .studies.specs import RecordSpec

    loaded = _load(study)
    base = loaded.study.record.model_dump() if loaded.study.record is not None else {}
    over = {k: v for k, v in (("joint_states", joint_states), ("strain", strain),
                              ("reference_sha256", reference_sha256)) if v is not None}
    if what is not None:
        over["identify"] = [w.strip() for w in what.split(",") if w.strip()]
    try:
        spec = RecordSpec.model_validate({**base, **over})
    except ValidationError as exc:
        e = exc.errors()[0]
        raise _bad_input(f"record.{'.'.join(map(str, e['loc']))}: {e['msg']}") from None
    out = output if output is not None else Path(study).parent / "identified.toml"
    try:
        with _interruptible():
            run_ = identify_recorded(loaded, record, reference, spec)
    except RecordError as exc:
        raise _bad_input(exc.summary, exc.details) from None
    res = run_.result
    if res.status == "failed":
        _err.print(f"error: the fit failed ({res.message}); nothing written", markup=False)
        raise typer.Exit(EXIT_FAILURES)
    write_fragment(run_, out)
    page = write_identification_page(run_, out.with_suffix(".html"), out.name)
    if not quiet:
        _out.print(f"identify: {out}  (fit {res.status}, reduced chi2 {res.reduced_chi2:.3g}, "
                   f"{run_.recorded.record.n_samples} samples; page {page})", markup=False)
        for e in run_.estimates:
            _out.print(f"  {e.name} = {e.value:.6g} +- {e.ci95:.3g} (95 %){' ' + e.unit if e.unit else ''}",
                       markup=False)
        if res.status != "converged":
            _err.print(f"warning: the fit stopped at {res.status} ({res.message})", markup=False)


@_command("Examples:\n\n  flexopt validate studies/paper.toml\n\n  flexopt validate studies/*.toml")
def validate(studies: Annotated[list[Path], typer.Argument(help="Study files (TOML).")],
             quiet: Quiet = False, workers: Workers = 2, max_samples: MaxSamples = None,
             max_memory: MaxMemory = None, max_generation: MaxGeneration = None) -> None:
    """Check study files without running anything: the schema, the resource estimates (exit code 2 if any is
    invalid or beyond the limits) and sanity warnings (degrees for radians, a t_f below the first-mode period, an
    expensive optimizer, ...: printed, exit code 0)."""
    from .studies import StudyError, load_study
    from .studies.bounds import estimate
    from .studies.sanity import study_warnings

    limits = _limits(max_samples, max_memory, max_generation)
    bad = 0
    for path in studies:
        try:
            ld = load_study(path)
            parts = ("runs",) + (("sweep",) if ld.study.sweep is not None else ()) + (
                ("robustness",) if ld.study.robustness is not None else ())
            est = estimate(ld.study, parts, workers=workers)
            issues = est.issues(limits)
            if issues:
                raise StudyError(str(path), tuple(issues), kind="exceeds the resource limits")
        except StudyError as exc:
            bad += 1
            _err.print(f"error: {exc.summary}", markup=False)
            for line in exc.detail_lines():
                _err.print(line, markup=False)
            continue
        if not quiet:
            s = ld.study
            n_sweep = len(s.sweep.tf.grid()) if s.sweep is not None else 0
            _out.print(f"ok: {path} ({ld.name}: {len(s.planners)} planner(s), {len(s.scenarios)} scenario(s), "
                       f"{len(s.controller_specs)} controller(s), {len(s.closed_loop_runs())} closed-loop run(s), "
                       f"t_f {', '.join(f'{v:g}' for v in s.motion.tf_list)} s"
                       + (f", sweep of {n_sweep} points" if n_sweep else "") + f"; {est.describe()})", markup=False)
        for w in study_warnings(ld.study):
            _err.print(f"warning: {path}: {w.key}: {w.warning.text} [{w.code}]", markup=False)
    if bad:
        raise typer.Exit(EXIT_BAD_INPUT)


@_command("Examples:\n\n  flexopt schema\n\n  flexopt schema > study-file.md")
def schema() -> None:
    """Print the study-file reference, generated from the schema: every key with its type, unit, default,
    range, description and an example from the shipped studies (Markdown)."""
    from .studies.reference import study_reference

    typer.echo(study_reference(), nl=False)


@_command("Examples:\n\n  flexopt init --arm table1 --out my_study.toml\n\n"
          "  flexopt init --arm three_link --out three.toml --force")
def init(arm_preset: Annotated[str, typer.Option("--arm", help="Arm preset whose links the study spells out.")],
         output: Annotated[Path, typer.Option("--out", "--output", help="Study file to write (TOML).")],
         force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False) -> None:
    """Write a commented study of an arm preset, its links spelled out to edit (your own arm)."""
    from .studies.template import study_template

    if output.exists() and not force:
        raise _bad_input(f"{output}: exists already (--force overwrites it)")
    name = output.stem if output.stem.replace("_", "").replace("-", "").isalnum() else "my_study"
    try:
        text = study_template(arm_preset, name=name)
    except KeyError as exc:
        raise _bad_input(str(exc.args[0])) from None
    except ValueError as exc:
        raise _bad_input(str(exc)) from None
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
        tmp = output.with_name(output.name + ".tmp")
        tmp.write_text(text)
        tmp.replace(output)
    except OSError as exc:
        raise _bad_input(f"{output}: cannot write it ({exc.strerror or exc})") from None
    _out.print(f"wrote {output}: the {arm_preset} arm as [[arm.links]], 3 planners, 2 scenarios; next: "
               f"flexopt validate {output}", markup=False)


@_command("Examples:\n\n  flexopt doctor\n\n  flexopt doctor --json")
def doctor(as_json: Annotated[bool, typer.Option("--json", help="One JSON object on stdout.")] = False) -> None:
    """Report versions, the Ipopt solver (with a real test solve), chromium and pdftoppm."""
    from .solvers import doctor as run_doctor
    from .solvers import format_doctor

    rep = run_doctor()
    if as_json:
        typer.echo(json.dumps(rep.to_dict(), default=str))
    else:
        typer.echo(format_doctor(rep))
    if not rep.working_solvers:
        raise typer.Exit(EXIT_FAILURES)


def _floats(text: str, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise _bad_input(f"{what} {text!r}: expected comma-separated numbers, e.g. 0,1.57") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise _bad_input(f"{what} {text!r}: expected finite numbers")
    return vals


def _study_arm(path: Path, modes: str | None):
    """The Arm of a study file (its [arm] section; ``--modes`` overrides its modes)."""
    spec = _load(path).study.arm
    if modes is not None:
        spec = spec.model_copy(update={"modes": list(_modes(modes, spec.n_links))})
    return spec.build()


def _modes(text: str, n: int) -> tuple[int, ...]:
    try:
        m = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise _bad_input(f"--modes {text!r}: expected an integer or comma-separated integers") from None
    if len(m) == 1:
        m = m * n
    if len(m) != n or any(not 1 <= v <= 6 for v in m):
        raise _bad_input(f"--modes {text!r}: expected 1 or {n} integers between 1 and 6")
    return tuple(m)


@_command("Examples:\n\n  flexopt arm table1\n\n  flexopt arm table1 --theta 0,1.5708 --modes 3\n\n"
          "  flexopt arm studies/custom_arm.toml\n\n  flexopt arm table1 --modes 2,1 --json")
def arm(preset_name: Annotated[str, typer.Argument(metavar="PRESET_OR_STUDY",
                                                   help="Arm preset name (e.g. table1) or a study file (TOML).")],
        theta: Annotated[Optional[str], typer.Option("--theta", help="Joint angles (rad) for the locked "
                                                                     "frequencies, comma separated.")] = None,
        modes: Annotated[Optional[str], typer.Option("--modes", help="Modes per link: one integer or one per link "
                                                                     "(default: 2, or the study's).")] = None,
        as_json: Annotated[bool, typer.Option("--json", help="One JSON object on stdout.")] = False) -> None:
    """Link data, clamped-mode roots and tip values, and the locked natural frequencies at a configuration, of
    a preset or of a study's arm."""
    from .model.dynamics import ArmModel
    from .model.links import PRESETS, preset
    from .studies.errors import did_you_mean

    if preset_name.endswith(".toml") or Path(preset_name).is_file():
        built = _study_arm(Path(preset_name), modes)
        label = preset_name
    else:
        if preset_name not in PRESETS:
            hint = did_you_mean(preset_name, PRESETS)
            raise _bad_input(f"unknown arm preset {preset_name!r}" + (f"; did you mean {hint!r}?" if hint else ""),
                             [f"  known presets: {', '.join(sorted(PRESETS))}", "  or give a study file (*.toml)"])
        built = preset(preset_name, _modes(modes or "2", preset(preset_name).n))
        label = preset_name
    n = built.n
    th = [0.0] * n if theta is None else _floats(theta, "--theta")
    if len(th) != n:
        raise _bad_input(f"--theta {theta!r}: has {len(th)} angles but {label} has {n} joints")
    model = ArmModel(built)
    info = model.describe()
    omega = [float(w) for w in model.locked_frequencies(th)]
    data = {**info, "theta": th, "locked_frequencies_rad_s": omega,
            "locked_frequencies_hz": [w / (2 * math.pi) for w in omega]}
    if as_json:
        typer.echo(json.dumps(data))
        return
    _out.print(f"arm {info['name']}: {info['n_links']} links, modes {info['modes']}, gravity {info['gravity']:g} m/s², "
               f"boundary loads {info['boundary_loads']!r}", markup=False)
    t = Table(title="links")
    keys = ["length", "rho", "EI", "m_tip", "J_tip", "J_hub", "n_modes"]
    heads = ["L [m]", "ρ [kg/m]", "EI [N m²]", "m_tip [kg]", "J_tip [kg m²]", "J_hub [kg m²]", "modes"]
    t.add_column("link")
    for h in heads:
        t.add_column(h)
    for i, link in enumerate(info["links"], 1):
        t.add_row(str(i), *[_fmt(link[k], 4) for k in keys])
    _out.print(t)
    t = Table(title="clamped modes")
    for h in ("link", "mode", "λ = βL", "ω clamped [rad/s]", "φ(L)", "φ'(L)"):
        t.add_column(h)
    for i, link in enumerate(info["links"], 1):
        for j, (lam, w, ph, dph) in enumerate(zip(link["lambda"], link["omega_clamped"], link["phi_tip"],
                                                  link["phi_tip_slope"]), 1):
            t.add_row(str(i), str(j), _fmt(lam, 6), _fmt(w, 6), _fmt(ph, 5), _fmt(dph, 5))
    _out.print(t)
    t = Table(title=f"locked natural frequencies at θ = ({', '.join(f'{v:g}' for v in th)}) rad")
    for h in ("mode", "ω [rad/s]", "f [Hz]"):
        t.add_column(h)
    for k, w in enumerate(omega, 1):
        t.add_row(str(k), _fmt(w, 6), _fmt(w / (2 * math.pi), 5))
    _out.print(t)


def main() -> None:  # pragma: no cover - console entry point
    """Console entry point.  After an interruption (exit 130/143) everything is written already: the process
    ends at once instead of tearing the interpreter down (seconds with numba and Pyomo loaded)."""
    import os

    try:
        app()
    except SystemExit as exc:
        if exc.code in (130, 143):
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(int(exc.code))
        raise


if __name__ == "__main__":  # pragma: no cover
    main()
