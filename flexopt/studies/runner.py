"""Run a study: expand it into independent tasks, execute them on a backend, write the result files.

The physics lives in the layers below and the task functions in
:mod:`flexopt.studies.tasks`; the jobs of each part are built by
:mod:`flexopt.studies.phases` (and :mod:`flexopt.studies.robustness`) and run by
the job engine :mod:`flexopt.studies.jobs`.  This module keeps a run's life
cycle: the resource check, the directory and its lock, the metadata, the
phases in order, the tables (:mod:`flexopt.studies.tables`), an interruption.

Statuses are those of :data:`flexopt.studies.tasks.TASK_STATUSES`.
``failed`` and ``error`` are *run failures*, and so is ``diverged`` for the
planned runs (the requested run could not be simulated); in the t_f sweep a
diverged recursion or an unstable loop is a data point.  After failures the
results are still written and the CLI exits with code 1.

Caching
-------
Each task has a key, a hash of everything that determines its result (arm,
motion, t_f, planner options, controller, simulation options, scenario,
flexopt version, and :func:`~flexopt.studies.jobs.code_hash` of the code that
computes results: the task module's import closure).
Results are stored as JSON points
(:class:`~flexopt.studies.results.ResultStore`); a re-run loads every point
whose key is present and recomputes only the missing ones.  The tables, the
metadata and this module are not part of the key: changing them reuses every
point.
"""

from __future__ import annotations

import datetime as _dt
import inspect
import json
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from .. import __version__
from . import tables
from .backend import Backend, SerialBackend
from .bounds import Limits, estimate
from .errors import StudyError
from .interrupts import acknowledge
from .jobs import FAILURE_STATUSES, RESULTS_VERSION, Job, NullProgress, Progress, code_hash, execute
from .phases import adapt_jobs, adapt_setup, plan_jobs, remedies_setup, run_jobs, setup_of, sweep_jobs
from .records import finite_or_none, to_jsonable
from .results import (ADAPT, METADATA, REMEDIES, REPORT_FILES, ROBUSTNESS, STUDY_COPY, SUMMARY, TABLES,
                      OutputDirError, ResultStore, RunInfo, read_table)
from .robustness import run_robustness
from .schema import LoadedStudy, Study, TfGrid, sweep_issues

__all__ = [
    "run_study", "StudyRun", "Progress", "NullProgress", "RESULTS_VERSION", "FAILURE_STATUSES",
    "check_resources", "remedies_setup", "adapt_setup",
]

RUN_FAILURE_STATUSES = FAILURE_STATUSES + ("diverged",)  # for planned runs: no simulation was possible


@dataclass(frozen=True)
class StudyRun:
    """What :func:`run_study` did.

    Attributes
    ----------
    out_dir : Path
        Results directory.
    counts : dict
        Per group ("plan", "run", "sweep"): ``computed`` and ``reused`` points.
    failures : tuple of str
        One line per failed task (status "failed" or "error").
    seconds : float
        Wall time.
    critical_tf : float or None
        The sweep's critical t_f (Fig. 3), when a sweep ran.
    files : tuple of str
        Result files written (relative to ``out_dir``).
    summary : pandas.DataFrame
        The summary table (empty if the runs were not part of this call).
    """

    out_dir: Path
    counts: dict
    failures: tuple[str, ...]
    seconds: float
    critical_tf: float | None
    files: tuple[str, ...]
    summary: pd.DataFrame = field(repr=False, default_factory=pd.DataFrame)

    @property
    def ok(self) -> bool:
        """True when no task failed."""
        return not self.failures

    @property
    def exit_code(self) -> int:
        """0 when every task succeeded (or had a physical outcome), 1 when some failed."""
        return 0 if self.ok else 1


def _versions() -> dict:
    from importlib import metadata

    out = {"flexopt": __version__, "python": platform.python_version()}
    for pkg in ("numpy", "scipy", "sympy", "numba", "pyomo", "pandas", "matplotlib", "pydantic", "typer"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _ipopt() -> dict:
    """Whether an Ipopt interface really solves, and its version (never a version nobody can use)."""
    try:
        from ..solvers import ipopt_status

        return ipopt_status()
    except Exception as exc:  # noqa: BLE001 - metadata only
        return {"working": False, "solver": None, "version": None, "message": f"{type(exc).__name__}: {exc}"}


def _planners_meta(planners) -> list[dict]:
    """The metadata's planner list, in the study's order: name, kind, role and the declared ``study_role``
    (the report resolves the study's method and baseline from it with
    :func:`~flexopt.studies.planners.study_planner`)."""
    return [{"name": p.label, "kind": p.kind, "role": p.role, "study_role": p.study_role} for p in planners]


def _limits_meta(study: Study) -> dict:
    """The limits the report draws as lines: ``[limits]`` torque per joint (N m) and the smallest tip-deflection
    bound delta L_i (m) of the planners that plan within limits (None when not declared)."""
    n = len(study.motion.theta0)
    lim = study.limits.build()
    torque = lim.vector("torque", n) if lim.torque is not None else None
    ratios = [float(p.deflection_ratio) for p in study.planners
              if getattr(p, "constrained", False) and getattr(p, "deflection_ratio", None) is not None]
    lengths = [float(link.length) for link in study.arm.build().links]
    delta = min(ratios) if ratios else None
    return {"torque_Nm": None if torque is None else [float(x) for x in torque], "deflection_ratio": delta,
            "tip_deflection_m": None if delta is None else [delta * L for L in lengths]}


def _critical_tf(tf: np.ndarray, e2: np.ndarray, threshold: float | None, relative: bool) -> dict:
    """The simulation layer's critical-t_f criterion on the |e|^2 curve (Fig. 3): upper envelope from the right."""
    from ..simulation.sweep import critical_tf, upper_envelope

    kw = {"relative": bool(relative)}
    if threshold is not None:
        kw["threshold"] = float(threshold)
    crit = critical_tf(tf, e2, **kw)
    env = upper_envelope(e2)
    thr = kw["threshold"] if "threshold" in kw else inspect.signature(critical_tf).parameters["threshold"].default
    level = thr * env[-1] if relative and env.size else thr
    how = (f"largest t_f whose upper envelope max_(s >= t_f) |e|^2(s) reaches "
           + (f"{thr:g} x the slowest point's level" if relative else f"{thr:g}"))
    return {"critical_tf": finite_or_none(crit), "envelope": env.tolist(), "threshold": finite_or_none(level),
            "criterion": how, "relative": bool(relative), "factor": finite_or_none(thr)}


def _sweep_criterion(jobs: list[Job], threshold: float | None, relative: bool) -> dict:
    tf, e2 = tables.sweep_curve(jobs)
    if not tf.size:
        return {"critical_tf": None}
    try:
        return _critical_tf(tf, e2, threshold, relative)
    except Exception as exc:  # noqa: BLE001 - the curve is still written
        return {"critical_tf": None, "error": f"{type(exc).__name__}: {exc}"}


# ----------------------------------------------------------------------------- entry point
PARTS = ("runs", "sweep", "robustness")


def _part_view(part: dict) -> dict:
    """A part's metadata with every key the run's summary reads (an older run's part may lack some)."""
    return {"complete": True, "failures": [], "missing": [], "counts": {}, "sweep": None, **part}


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _expected(jobs: list[Job]) -> list[dict]:
    """The points a part computes (a run whose plan failed is recorded, never computed: not expected)."""
    return [{"group": j.group, "name": j.name, "key": j.key or None} for j in jobs if j.key or j.result is None]


class _Run:
    """The bookkeeping of one :func:`run_study` call: metadata first (incomplete), tables and metadata last.

    ``begin`` removes the tables and reports this run replaces (the directory never shows tables of
    another run next to this run's metadata), writes the study copy and the metadata marked
    incomplete with every expected point; ``checkpoint`` rewrites it when more keys are known;
    ``abort`` (interrupted or failed) writes the tables of the finished points and the metadata with
    the missing points; ``finish`` writes the tables and the complete metadata.
    """

    def __init__(self, loaded: LoadedStudy, store: ResultStore, parts, command: str, estimate):
        self.loaded, self.store, self.parts, self.command = loaded, store, tuple(parts), command
        self.estimate = estimate
        self.t_start = time.perf_counter()
        self.started = _now()
        self.counts: dict = {}
        self.timings: dict = {}
        self.failures: list[str] = []
        self.critical: dict = {}
        self.jobs: dict[str, list[Job]] = {g: [] for g in ("plan", "run", "adapt", "sweep", "robustness_plan",
                                                             "robustness")}
        self.run_names: list[Job] = []
        self.files: list[str] = []
        self.summary = pd.DataFrame()
        self.base = self._static_metadata()

    # -- metadata -------------------------------------------------------------------------------
    def _static_metadata(self) -> dict:
        loaded, study = self.loaded, self.loaded.study
        ipopt = _ipopt()
        return {
            "results_version": RESULTS_VERSION,
            "study": {"name": loaded.name, "file": str(Path(loaded.path).resolve()), "sha256": loaded.sha256,
                      "description": study.description},
            "report": {"title": study.report.title or f"flexopt study: {loaded.name}",
                       "formats": list(study.report.formats)},
            "versions": _versions(),
            "code_hash": code_hash(),
            "planners": _planners_meta(study.planners),
            "limits": _limits_meta(study),
            "ipopt_version": ipopt["version"] if ipopt["working"] else None,
            "ipopt": ipopt,
            "platform": platform.platform(),
            "seeds": {"simulation": study.simulation.seed,
                      "scenarios": {s.name: (s.seed if s.seed is not None else study.simulation.seed)
                                    for s in study.scenarios}},
            "controllers": [{"name": c.label, "kind": c.kind, **c.physics(),
                             "sample_period": c.sample_period or study.simulation.sample_period,
                             "runs": [r.model_dump(exclude_none=True) for r in c.runs]}
                            for c in study.controller_specs],
            "estimate": {"samples": self.estimate.total_samples, "peak_memory_bytes": self.estimate.peak_memory,
                         "generation_s": self.estimate.generation_s},
        }

    def _old_parts(self) -> dict:
        path = self.store.path(METADATA)
        try:
            old = RunInfo.from_data(json.loads(path.read_text("utf-8")))
        except (OSError, ValueError):
            return {}
        if old.study_sha256 != self.loaded.sha256:
            return {}  # results of another study version: do not mix their bookkeeping
        return {k: v for k, v in old.parts.items() if k not in self.parts and isinstance(v, dict)}

    def _part_jobs(self, part: str) -> list[Job]:
        if part == "runs":
            runs = self.jobs["run"] or self.run_names
            return self.jobs["plan"] + runs + self.jobs["adapt"]
        if part == "robustness":  # its jobs are known when it has run (an interrupted one lists none)
            return self.jobs["robustness_plan"] + self.jobs["robustness"]
        return self.jobs["sweep"]

    def _write_metadata(self, state: str, error: str | None = None) -> None:
        done = state == "complete"
        parts = dict(self.old_parts)
        for part in self.parts:
            jobs = self._part_jobs(part)
            missing = [] if done else [f"{j.group} {j.name}" for j in jobs if j.result is None]
            parts[part] = {"command": self.command, "state": state, "complete": done, "started": self.started,
                           "finished": None if state == "running" else _now(), "pid": os.getpid(),
                           "timings": self.timings, "counts": self.counts, "failures": list(self.failures),
                           "expected": _expected(jobs), "missing": missing,
                           **({"error": error} if error else {}),
                           **({"sweep": self.critical} if part == "sweep" else {})}
        # (a part of an older run may lack a key: read through part_view)
        views = [_part_view(p) for p in parts.values()]
        complete = all(v["complete"] for v in views)
        meta = {**self.base, "created": self.started, "parts": parts, "complete": complete,
                "state": state if not done or complete else "partial"}
        meta["failures"] = [f for v in views for f in v["failures"]]
        meta["missing"] = [m for v in views for m in v["missing"]]
        meta["counts"] = {g: c for v in views for g, c in v["counts"].items()}
        if "sweep" in parts:
            meta["sweep"] = {k: v for k, v in (_part_view(parts["sweep"])["sweep"] or {}).items() if k != "envelope"}
        meta["timings"] = self.timings
        self.store.write_json(METADATA, to_jsonable(meta))

    # -- phases ---------------------------------------------------------------------------------
    def begin(self, plans: list[Job], runs: list[Job], sweeps: list[Job]) -> None:
        self.jobs["plan"], self.run_names, self.jobs["sweep"] = plans, runs, sweeps
        self.old_parts = self._old_parts()
        self.store.write_text(STUDY_COPY, self.loaded.text)
        self._write_metadata("running")  # first: from now on the directory says it is incomplete
        self.store.remove_stale_temporaries()  # left by a killed run (we hold the lock: nobody else writes)
        self.store.remove(*[t for part in self.parts for t in TABLES[part]], *REPORT_FILES)

    def checkpoint(self) -> None:
        self._write_metadata("running")

    def tally(self, group: str, jobs: list[Job]) -> None:
        real = [j for j in jobs if j.key]
        self.counts[group] = {"computed": sum(not j.reused and j.result is not None for j in real),
                              "reused": sum(j.reused for j in real), "total": len(jobs)}
        bad = FAILURE_STATUSES if group == "sweep" else RUN_FAILURE_STATUSES
        self.failures.extend(j.failure_line() for j in real if j.status in bad)

    @property
    def computed(self) -> int:
        return sum(1 for js in self.jobs.values() for j in js if j.key and j.result is not None and not j.reused)

    def write_tables(self, finished_only: bool = False) -> None:
        """Every registered result table of this run's parts (:data:`~flexopt.studies.tables.RESULT_TABLES`)."""
        keep = (lambda js: [j for j in js if j.result is not None]) if finished_only else (lambda js: js)
        inputs = tables.TableInputs(
            plans=keep(self.jobs["plan"]), runs=[j for j in keep(self.jobs["run"]) if j.plan.result is not None],
            sweep=keep(self.jobs["sweep"]), adapt=keep(self.jobs["adapt"]) if self.jobs["adapt"] else None,
            envelope=self.critical["envelope"] if "envelope" in self.critical else None)
        for t in tables.RESULT_TABLES.values():
            if t.part not in self.parts:
                continue
            df = t.build(inputs)
            if df is None:
                continue
            (self.store.write_parquet if t.fmt == "parquet" else self.store.write_csv)(t.file, df)
            self.store.remove(*t.replaces)  # e.g. the pre-Parquet time series of an older run
            self.files.append(t.file)
            if t.file == SUMMARY:
                self.summary = df

    def write_remedies(self) -> None:
        """``remedies.csv`` from the tables in the directory (this run's and those of parts run before)."""
        setup = remedies_setup(self.loaded.study)
        if setup is None:
            return
        df = tables.remedies_table(read_table(self.store.path(SUMMARY)), read_table(self.store.path(ADAPT)),
                                   read_table(self.store.path(ROBUSTNESS)), setup)
        self.store.write_csv(REMEDIES, df)
        self.files.append(REMEDIES)

    def abort(self, exc: BaseException) -> None:
        """After an interruption or a failure: the finished points' tables and the metadata (incomplete)."""
        if isinstance(exc, OutputDirError):
            exc.partial = self.computed > 0
            return  # the directory cannot be written: nothing more to write
        state = "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"
        self.timings["total_s"] = time.perf_counter() - self.t_start
        for group, jobs in self.jobs.items():
            if jobs and group not in self.counts:  # the phase that was running
                self.tally(group, jobs)
        try:
            self.write_tables(finished_only=True)
            self.write_remedies()
        except Exception:  # noqa: BLE001 - the metadata below still says what is missing
            pass
        self._write_metadata(state, error=None if state == "interrupted" else f"{type(exc).__name__}: {exc}")

    def finish(self) -> StudyRun:
        self.write_tables()
        self.write_remedies()
        seconds = time.perf_counter() - self.t_start
        self.timings["total_s"] = seconds
        self._write_metadata("complete")
        self.files += [STUDY_COPY, METADATA]
        return StudyRun(out_dir=self.store.root, counts=self.counts, failures=tuple(self.failures), seconds=seconds,
                        critical_tf=self.critical["critical_tf"] if self.critical else None, files=tuple(self.files),
                        summary=self.summary)


def _grids(study: Study, parts, tf_grid: TfGrid | None) -> tuple[TfGrid | None, TfGrid | None]:
    """(sweep grid, planner grid) of the parts (None without a sweep); ValueError for a sweep that cannot run."""
    bad = [p for p in parts if p not in PARTS]
    if bad:
        raise ValueError(f"parts must be among {PARTS}, got {bad}")
    if "robustness" in parts and study.robustness is None:
        raise ValueError("this study has no [robustness] section")
    if "sweep" not in parts:
        return None, None
    grid = tf_grid or (study.sweep.tf if study.sweep is not None else None)
    if grid is None:
        raise ValueError("this study has no [sweep] section; give a t_f grid (--tf)")
    for issue in sweep_issues(study):
        raise ValueError(f"cannot sweep: {issue.describe()}")
    return grid, tf_grid or (study.sweep.planner_tf if study.sweep is not None else None)


def _checked(loaded: LoadedStudy, parts, tf_grid, workers: int, limits: Limits | None):
    grid, planner_grid = _grids(loaded.study, parts, tf_grid)
    est = estimate(loaded.study, parts, grid, planner_grid, workers=max(1, int(workers)))
    issues = est.issues(limits or Limits())
    if issues:
        raise StudyError(loaded.path, tuple(issues), kind="exceeds the resource limits")
    return est, grid, planner_grid


def check_resources(loaded: LoadedStudy, parts: tuple[str, ...] = ("runs", "sweep"), tf_grid: TfGrid | None = None,
                    workers: int = 1, limits: Limits | None = None):
    """The study's resource estimate (:func:`flexopt.studies.bounds.estimate`) for these parts, checked
    against ``limits``: :class:`StudyError` (exit 2) when it exceeds one.  :func:`run_study` calls it before
    it writes anything; the CLI also before it starts a backend (a Dask cluster takes seconds)."""
    return _checked(loaded, parts, tf_grid, workers, limits)[0]


def run_study(loaded: LoadedStudy, out_dir: str | Path, *, backend: Backend | None = None,
              parts: tuple[str, ...] | None = None, tf_grid: TfGrid | None = None, progress: Progress | None = None,
              command: str = "run", limits: Limits | None = None,
              on_wait: Callable[[str], None] | None = None) -> StudyRun:
    """Run (parts of) a study and write its result files under ``out_dir``.

    Before anything is written, the study's resources are estimated (:mod:`flexopt.studies.bounds`)
    and checked against ``limits``; then the directory is created, locked (a second run on it waits,
    ``on_wait(message)``), and ``metadata.json`` is written marked incomplete with the expected points.
    Points are stored as they finish.  On an interruption (SIGINT, SIGTERM) or a failure the backend is
    closed with ``cancel=True``, the tables of the finished points and the metadata (incomplete, with
    the missing points) are written, and the exception propagates.

    Parameters
    ----------
    loaded : LoadedStudy
        A validated study (:func:`~flexopt.studies.schema.load_study`).
    out_dir : path
        Results directory (created).
    backend : Backend, optional
        Where tasks run (default :class:`SerialBackend`).
    parts : tuple of {"runs", "sweep", "robustness"}
        ``runs``: every planner x t_f x scenario (summary, time series, plans);
        ``sweep``: the t_f sweep (needs a ``[sweep]`` section or ``tf_grid``);
        ``robustness``: the ``[robustness]`` analyses (:mod:`flexopt.studies.robustness`).
        Default: runs and sweep, and robustness when the study declares it.
    tf_grid : TfGrid, optional
        Override of the sweep grid (CLI ``--tf``); also used for the planner comparison.
    progress : Progress, optional
        Progress sink.
    command : str
        Recorded in the metadata.
    limits : Limits, optional
        Resource limits (default :class:`~flexopt.studies.bounds.Limits`).
    on_wait : callable, optional
        Called with a message when another run holds the directory (this one then waits).

    Returns
    -------
    StudyRun

    Raises
    ------
    StudyError
        The study exceeds a resource limit (nothing written).
    OutputDirError
        The directory cannot be created, locked or written (``partial`` when points were computed).
    """
    if parts is None:
        parts = ("runs", "sweep") + (("robustness",) if loaded.study.robustness is not None else ())
    study = loaded.study
    backend = backend or SerialBackend()
    progress = progress or NullProgress()
    est, grid, planner_grid = _checked(loaded, parts, tf_grid, int(getattr(backend, "workers", 1) or 1), limits)
    setup = setup_of(study)
    plans = plan_jobs(study, setup) if "runs" in parts else []
    run_names = run_jobs(study, setup, plans) if "runs" in parts else []  # names (keys need the plans)
    for j in run_names:
        j.result = None  # placeholders: expected, not computed yet
    sweeps = sweep_jobs(study, setup, grid, planner_grid) if "sweep" in parts else []
    store = ResultStore(Path(out_dir))
    store.prepare()
    with store.lock(on_wait):
        run = _Run(loaded, store, parts, command, est)
        run.begin(plans, run_names, sweeps)
        try:
            if "runs" in parts:
                t0 = time.perf_counter()
                execute(plans, store, backend, progress, "plan")
                run.tally("plan", plans)
                run.timings["plan_s"] = time.perf_counter() - t0
                t0 = time.perf_counter()
                runs = run_jobs(study, setup, plans)
                run.jobs["run"] = runs
                run.checkpoint()  # the runs' keys are known now
                execute([j for j in runs if j.key], store, backend, progress, "run")
                run.tally("run", runs)
                run.timings["run_s"] = time.perf_counter() - t0
                if study.adapt is not None:  # [adapt]: run-to-run identification and re-planning
                    t0 = time.perf_counter()
                    adapts = adapt_jobs(study, setup)
                    run.jobs["adapt"] = adapts
                    execute(adapts, store, backend, progress, "adapt")
                    run.tally("adapt", adapts)
                    run.timings["adapt_s"] = time.perf_counter() - t0
            if "sweep" in parts:
                t0 = time.perf_counter()
                execute(sweeps, store, backend, progress, "sweep")
                run.tally("sweep", sweeps)
                run.timings["sweep_s"] = time.perf_counter() - t0
                sw = study.sweep
                run.critical = _sweep_criterion(sweeps, sw.e2_threshold if sw else None,
                                                sw.e2_relative if sw else True)
            if "robustness" in parts:
                t0 = time.perf_counter()
                part = run_robustness(study, setup, store, backend, progress)  # writes its own tables
                for group, jobs in part.jobs.items():
                    run.jobs[group] = jobs
                    run.tally(group, jobs)
                run.timings["robustness_s"] = time.perf_counter() - t0
                run.files += part.files
            return run.finish()
        except BaseException as exc:
            acknowledge()
            try:
                backend.close(cancel=True)  # stop the workers before writing what is finished
            except Exception:  # noqa: BLE001
                pass
            try:
                run.abort(exc)
            except Exception:  # noqa: BLE001 - the original exception matters more
                pass
            raise
