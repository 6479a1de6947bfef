"""Run a study: expand it into independent tasks, execute them on a backend, write the result files.

The physics lives in the layers below and the task functions in
:mod:`flexopt.studies.tasks`; this module only orchestrates: it expands the
study into jobs (plan, closed-loop run, sweep point), keys them, loads the
cached points, sends the rest to a :class:`~flexopt.studies.backend.Backend`,
and writes the tables (:mod:`flexopt.studies.tables`) and the metadata.

Statuses are those of :data:`flexopt.studies.tasks.TASK_STATUSES`.
``failed`` and ``error`` are *run failures*, and so is ``diverged`` for the
planned runs (the requested run could not be simulated); in the t_f sweep a
diverged recursion or an unstable loop is a data point.  After failures the
results are still written and the CLI exits with code 1.

Caching
-------
Each task has a key, a hash of everything that determines its result (arm,
motion, t_f, planner options, controller, simulation options, scenario,
flexopt version, and :func:`code_hash` of the code that computes results).
Results are stored as JSON points
(:class:`~flexopt.studies.results.ResultStore`); a re-run loads every point
whose key is present and recomputes only the missing ones.  The tables, the
metadata and this module are not part of the key: changing them reuses every
point.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import platform
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Protocol

import numpy as np
import pandas as pd

from .. import __version__
from . import tables
from .backend import Backend, SerialBackend
from .results import ADAPT, CROSSCHECKS, METADATA, PLANS, STUDY_COPY, SUMMARY, SWEEP, TIMESERIES, ResultStore, to_jsonable
from .schema import LoadedStudy, Study, TfGrid, spec_hash
from .tasks import execute_task


def _f(v) -> float | None:
    """Finite float or None."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if np.isfinite(x) else None

__all__ = [
    "run_study", "StudyRun", "Progress", "NullProgress", "code_hash", "RESULTS_VERSION", "FAILURE_STATUSES",
    "TASK_CODE", "execute_task",
]

RESULTS_VERSION = 2
FAILURE_STATUSES = ("failed", "error")
RUN_FAILURE_STATUSES = FAILURE_STATUSES + ("diverged",)  # for planned runs: no simulation was possible

TASK_CODE = ("numerics", "model", "trajectories", "control", "simulation", "planners", "diagnostics.py",
             "solvers.py", "studies/tasks.py", "studies/specs.py", "studies/planners")
"""The code that determines a point's result, relative to the flexopt package (hashed into every key)."""


class Progress(Protocol):
    """What the runner reports while it works (the CLI draws rich progress bars)."""

    def phase(self, name: str, total: int, reused: int) -> None:
        """A phase starts with ``total`` tasks of which ``reused`` come from the cache."""

    def advance(self, name: str, label: str, status: str) -> None:
        """One task of the phase finished."""

    def log(self, text: str) -> None:
        """A line of information (verbose)."""


class NullProgress:
    """Progress sink that ignores everything."""

    def phase(self, name: str, total: int, reused: int) -> None:
        """Ignored."""
        pass

    def advance(self, name: str, label: str, status: str) -> None:
        """Ignored."""
        pass

    def log(self, text: str) -> None:
        """Ignored."""
        pass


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


@dataclass
class _Job:
    group: str
    name: str
    key: str
    payload: dict
    result: dict | None = None
    reused: bool = False
    meta: dict = field(default_factory=dict)


def _common(study: Study) -> dict:
    return {"arm": study.arm.model_dump(mode="json"), "theta0": list(study.motion.theta0),
            "thetaf": list(study.motion.thetaf), "rtol": study.simulation.rtol, "atol": study.simulation.atol}


@lru_cache(maxsize=4)
def code_hash(root: str | Path | None = None) -> str:
    """Hash of the source that computes results (:data:`TASK_CODE` under ``root``, default this flexopt).

    Part of every point's key: results computed by other code are not reused.  Tables, reports,
    metadata and orchestration are not hashed.
    """
    root = Path(__file__).resolve().parents[1] if root is None else Path(root)
    h = hashlib.sha256()
    for part in TASK_CODE:
        p = root / part
        for f in (sorted(p.rglob("*.py")) if p.is_dir() else [p]):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _key(*parts) -> str:
    return spec_hash({"v": RESULTS_VERSION, "flexopt": __version__, "code": code_hash(), "parts": parts}, n=16)


def _tf_label(tf: float) -> str:
    return f"tf{tf:08.4f}"


def _execute(jobs: list[_Job], store: ResultStore, backend: Backend, progress: Progress, phase: str) -> None:
    """Load cached points, compute the rest on the backend, store each as it finishes."""
    todo: list[_Job] = []
    for j in jobs:
        cached = store.load_point(j.group, j.key)
        if cached is not None and cached.get("status") not in FAILURE_STATUSES:
            j.result, j.reused = cached, True
        else:
            todo.append(j)
    progress.phase(phase, len(jobs), len(jobs) - len(todo))
    todo.sort(key=lambda j: -j.meta.get("cost", 0.0))  # longest first: less idle time at the end of a phase

    def done(i: int, result: dict) -> None:
        j = todo[i]
        j.result = result
        store.save_point(j.group, j.name, j.key, result)
        progress.advance(phase, j.name, str(result.get("status")))

    if todo:
        backend.map(execute_task, [j.payload for j in todo], on_done=done)


def _versions() -> dict:
    from importlib import metadata

    out = {"flexopt": __version__, "python": platform.python_version()}
    for pkg in ("numpy", "scipy", "sympy", "numba", "pyomo", "pandas", "matplotlib", "pydantic", "typer"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _ipopt_version() -> str | None:
    try:
        from ..solvers import ipopt_version

        return ipopt_version()
    except Exception:  # noqa: BLE001 - metadata only
        return None


def _failure_line(j: _Job) -> str:
    r = j.result or {}
    return f"{j.group} {j.name}: {r.get('status')}: {str(r.get('message', ''))[:300]}"


# ----------------------------------------------------------------------------- phases
def _planner_payload(p) -> dict:
    """A planner spec as task data: its physics and the module that registers its kind."""
    return {"planner": p.physics(), "planner_module": type(p).__module__}


def _planner_meta(p) -> dict:
    physics = p.physics()
    return {"planner": p.label, "kind": p.kind, "role": p.role, "m": physics.get("m"),
            "cross_check": getattr(p, "cross_check", None)}


#: closed-loop samples costing about one backward recursion (orders tasks; never part of a result)
SAMPLES_PER_RECURSION = 50.0


def _sizes(study: Study) -> tuple[int, int]:
    """(n joints, n_e modes) of the study's arm."""
    return study.arm.n_links, sum(study.arm.modes_tuple())


def _run_cost(tf: float, sim: dict) -> float:
    """Rough cost of one closed-loop run, in recursions: its samples (a 1 ms guess for continuous control)."""
    Ts = sim.get("sample_period")
    Ts = float(Ts) if isinstance(Ts, (int, float)) and Ts > 0 else 1e-3
    return 1.0 + (tf + float(sim.get("t_after", 0.0))) / Ts / SAMPLES_PER_RECURSION


def _plan_job(study: Study, p, q, tf: float, common: dict, variant: bool = False) -> _Job:
    """The plan job of planner entry ``p`` (or its variant ``q``) at ``t_f``."""
    pl = _planner_payload(q)
    payload = {**common, "task": "plan", "tf": tf, **pl}
    name = f"{p.label}-{_tf_label(tf)}" + (f"-m{q.physics()['m']}" if variant else "")
    key = _key("plan", common["arm"], common["theta0"], common["thetaf"], tf, pl["planner"],
               common["rtol"], common["atol"])
    return _Job("points/plan", name, key, payload,
                meta={**_planner_meta(p), "m": q.physics().get("m"), "tf": tf, "variant": variant,
                      "cost": q.cost_hint(*_sizes(study))})


def _plan_jobs(study: Study, common: dict) -> list[_Job]:
    return [_plan_job(study, p, q, tf, common, q is not p) for p in study.planners for tf in study.planner_tfs(p)
            for q in [p, *p.variants()]]


def _controller_data(study: Study, c) -> tuple[dict, dict]:
    """(controller data, simulation data with the controller's period) of one controller's runs."""
    sim = study.simulation.model_dump(mode="json")
    if c.sample_period is not None:
        sim["sample_period"] = c.sample_period
    return c.physics(), sim


def _controller_meta(c, sim: dict) -> dict:
    sp = sim["sample_period"]
    return {"controller": c.label, "controller_kind": c.kind,
            "sample_period_s": None if sp == "continuous" else float(sp)}


def _run_jobs(study: Study, common: dict, plans: list[_Job]) -> list[_Job]:
    jobs = []
    many = len(study.controller_specs) > 1
    for pj in plans:
        if pj.meta["variant"]:
            continue
        for sc in study.scenarios:
            scd = sc.physics()
            for c in study.controller_specs:
                if not c.applies(pj.meta["planner"], pj.meta["tf"], sc.name):
                    continue
                ctrl, sim = _controller_data(study, c)
                name = f"{pj.name}-{sc.name}" + (f"-{c.label}" if many else "")
                meta = {**pj.meta, "scenario": sc.name, "plan": pj, **_controller_meta(c, sim),
                        "cost": _run_cost(pj.meta["tf"], sim)}
                if pj.result is None or pj.result.get("status") != "success":
                    jobs.append(_Job("points/run", name, "", {}, result={
                        "status": "skipped" if pj.result and pj.result.get("status") in ("skipped", "diverged")
                        else "failed",
                        "message": f"plan {pj.result.get('status') if pj.result else 'missing'}: "
                                   f"{(pj.result or {}).get('message', '')}", "metrics": {}}, meta=meta))
                    continue
                pl = {k: pj.payload[k] for k in ("planner", "planner_module")}
                payload = {**common, "task": "run", **pl, "trajectory": pj.result["trajectory"],
                           "controller": ctrl, "simulation": sim, "scenario": scd, "series": True}
                key = _key("run", common["arm"], pj.result["trajectory"], pl["planner"], ctrl, sim,
                           scd, common["rtol"], common["atol"])
                jobs.append(_Job("points/run", name, key, payload, meta=meta))
    return jobs


def adapt_setup(study: Study) -> tuple:
    """(scenario, controller, re-planning planner or None, t_f list) of the study's ``[adapt]`` section."""
    a = study.adapt
    sc = (next(s for s in study.scenarios if s.name == a.scenario) if a.scenario is not None
          else next(s for s in study.scenarios if s.build(0).changes_parameters))
    c = study.controller_named(a.controller) if a.controller is not None else study.controller_specs[0]
    p = study.planner(a.planner) if a.planner is not None else None
    return sc, c, p, (list(a.tf) if a.tf is not None else study.motion.tf_list)


def _adapt_jobs(study: Study, common: dict) -> list[_Job]:
    """One ``adapt`` task per t_f of ``[adapt]``."""
    sc, c, p, tfs = adapt_setup(study)
    ctrl, sim = _controller_data(study, c)
    jobs = []
    for tf in tfs:
        pl = _planner_payload(p) if p is not None else {"planner": None, "planner_module": None}
        payload = {**common, "task": "adapt", "tf": float(tf), "adapt": study.adapt.model_dump(mode="json"),
                   **pl, "controller": ctrl, "simulation": sim, "scenario": sc.physics()}
        key = _key("adapt", common["arm"], float(tf), study.adapt.model_dump(mode="json"), pl["planner"], ctrl,
                   sim, sc.physics(), common["rtol"], common["atol"], common["theta0"], common["thetaf"])
        meta = {"tf": float(tf), "scenario": sc.name, "controller": c.label, "cost": 50.0 * _run_cost(tf, sim)}
        jobs.append(_Job("points/adapt", f"adapt-{_tf_label(tf)}-{sc.name}", key, payload, meta=meta))
    return jobs


def _adapt_table(jobs: list[_Job]) -> pd.DataFrame:
    """adapt.csv: one row per (t_f, iteration): residuals, identified values, CI, truth."""
    rows = []
    for j in jobs:
        res = j.result or {}
        base = {"tf": j.meta["tf"], "scenario": j.meta["scenario"], "controller": j.meta["controller"],
                "status": res.get("status"), "message": res.get("message", "")}
        for r in res.get("rows") or [{}]:
            rows.append({**base, **r})
    return pd.DataFrame(rows)


def _sweep_jobs(study: Study, common: dict, grid: TfGrid, planner_grid: TfGrid | None) -> list[_Job]:
    sw = study.sweep
    jobs = []
    for tf in grid.grid():
        payload = {**common, "task": "sweep", "what": "e2", "tf": tf}
        key = _key("sweep-e2", common["arm"], common["theta0"], common["thetaf"], tf, common["rtol"], common["atol"])
        jobs.append(_Job("sweep/points", f"{_tf_label(tf)}-e2", key, payload,
                         meta={"tf": tf, "series": "e2", "cost": 1.0}))
    if sw is None or not sw.planners:
        return jobs
    c = study.sweep_controller()
    ctrl, sim = _controller_data(study, c)
    sc = study.scenarios[0] if sw.scenario is None else next(s for s in study.scenarios if s.name == sw.scenario)
    scd = sc.physics()
    for tf in (planner_grid or grid).grid():
        for name in sw.planners:
            p = study.planner(name)
            pl = _planner_payload(p)
            payload = {**common, "task": "sweep", "what": "closed_loop", "tf": tf, **pl,
                       "controller": ctrl, "simulation": sim, "scenario": scd}
            key = _key("sweep-cl", common["arm"], common["theta0"], common["thetaf"], tf, pl["planner"], ctrl, sim,
                       scd, common["rtol"], common["atol"])
            jobs.append(_Job("sweep/points", f"{_tf_label(tf)}-{name}", key, payload,
                             meta={"tf": tf, "series": name, "kind": p.kind, "role": p.role, "scenario": sc.name,
                                   **_controller_meta(c, sim),
                                   "cost": p.cost_hint(*_sizes(study)) + _run_cost(tf, sim)}))
    return jobs


def _critical_tf(tf: np.ndarray, e2: np.ndarray, threshold: float | None, relative: bool) -> dict:
    """The simulation layer's critical-t_f criterion on the |e|^2 curve (Fig. 3): upper envelope from the right."""
    from ..simulation.sweep import critical_tf, upper_envelope

    kw = {"relative": bool(relative)}
    if threshold is not None:
        kw["threshold"] = float(threshold)
    crit = critical_tf(tf, e2, **kw)
    env = upper_envelope(e2)
    thr = kw.get("threshold", inspect_default(critical_tf, "threshold"))
    level = thr * env[-1] if relative and env.size else thr
    how = (f"largest t_f whose upper envelope max_(s >= t_f) |e|^2(s) reaches "
           + (f"{thr:g} x the slowest point's level" if relative else f"{thr:g}"))
    return {"critical_tf": _f(crit), "envelope": env.tolist(), "threshold": _f(level), "criterion": how,
            "relative": bool(relative), "factor": _f(thr)}


def inspect_default(fn, name: str):
    """Default value of a keyword parameter of ``fn``."""
    import inspect

    return inspect.signature(fn).parameters[name].default


def _sweep_criterion(jobs: list[_Job], threshold: float | None, relative: bool) -> dict:
    tf, e2 = tables.sweep_curve(jobs)
    if not tf.size:
        return {"critical_tf": None}
    try:
        return _critical_tf(tf, e2, threshold, relative)
    except Exception as exc:  # noqa: BLE001 - the curve is still written
        return {"critical_tf": None, "error": f"{type(exc).__name__}: {exc}"}


# ----------------------------------------------------------------------------- entry point
PARTS = ("runs", "sweep", "robustness")


def run_study(loaded: LoadedStudy, out_dir: str | Path, *, backend: Backend | None = None,
              parts: tuple[str, ...] | None = None, tf_grid: TfGrid | None = None, progress: Progress | None = None,
              command: str = "run") -> StudyRun:
    """Run (parts of) a study and write its result files under ``out_dir``.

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

    Returns
    -------
    StudyRun
    """
    t_start = time.perf_counter()
    if parts is None:
        parts = ("runs", "sweep") + (("robustness",) if loaded.study.robustness is not None else ())
    bad = [p for p in parts if p not in PARTS]
    if bad:
        raise ValueError(f"parts must be among {PARTS}, got {bad}")
    study = loaded.study
    backend = backend or SerialBackend()
    progress = progress or NullProgress()
    store = ResultStore(Path(out_dir))
    store.root.mkdir(parents=True, exist_ok=True)
    common = _common(study)
    counts: dict = {}
    timings: dict = {}
    failures: list[str] = []
    files: list[str] = []
    critical: dict = {}
    summary = pd.DataFrame()

    def tally(group: str, jobs: list[_Job]) -> None:
        real = [j for j in jobs if j.key]
        counts[group] = {"computed": sum(not j.reused for j in real), "reused": sum(j.reused for j in real),
                         "total": len(jobs)}
        bad = FAILURE_STATUSES if group == "sweep" else RUN_FAILURE_STATUSES
        failures.extend(_failure_line(j) for j in real if (j.result or {}).get("status") in bad)

    if "runs" in parts:
        t0 = time.perf_counter()
        plans = _plan_jobs(study, common)
        _execute(plans, store, backend, progress, "plan")
        tally("plan", plans)
        timings["plan_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        runs = _run_jobs(study, common, plans)
        _execute([j for j in runs if j.key], store, backend, progress, "run")
        tally("run", runs)
        timings["run_s"] = time.perf_counter() - t0
        summary = tables.summary_table(runs)
        store.write_csv(SUMMARY, summary)
        store.write_parquet(TIMESERIES, tables.timeseries_table(runs))
        store.path("timeseries.csv").unlink(missing_ok=True)  # the pre-Parquet file of an older run
        store.write_csv(PLANS, tables.plans_table(plans))
        store.write_csv(CROSSCHECKS, tables.crosscheck_table(plans))
        files += [SUMMARY, TIMESERIES, PLANS, CROSSCHECKS]
        if study.adapt is not None:
            t0 = time.perf_counter()
            adapts = _adapt_jobs(study, common)
            _execute(adapts, store, backend, progress, "adapt")
            tally("adapt", adapts)
            timings["adapt_s"] = time.perf_counter() - t0
            store.write_csv(ADAPT, _adapt_table(adapts))
            files.append(ADAPT)
    if "sweep" in parts:
        grid = tf_grid or (study.sweep.tf if study.sweep is not None else None)
        if grid is None:
            raise ValueError("this study has no [sweep] section; give a t_f grid (--tf)")
        planner_grid = tf_grid or (study.sweep.planner_tf if study.sweep is not None else None)
        t0 = time.perf_counter()
        sweeps = _sweep_jobs(study, common, grid, planner_grid)
        _execute(sweeps, store, backend, progress, "sweep")
        tally("sweep", sweeps)
        timings["sweep_s"] = time.perf_counter() - t0
        sw = study.sweep
        critical = _sweep_criterion(sweeps, sw.e2_threshold if sw else None, sw.e2_relative if sw else True)
        store.write_csv(SWEEP, tables.sweep_table(sweeps, critical))
        files.append(SWEEP)
    if "robustness" in parts:
        if study.robustness is None:
            raise ValueError("this study has no [robustness] section")
        from .robustness import run_robustness

        t0 = time.perf_counter()
        part = run_robustness(study, common, store, backend, progress)
        for group, jobs in part.jobs.items():
            tally(group, jobs)
        timings["robustness_s"] = time.perf_counter() - t0
        files += part.files
    seconds = time.perf_counter() - t_start
    timings["total_s"] = seconds
    meta = _metadata(loaded, store, command, parts, counts, timings, failures, critical)
    store.write_text(STUDY_COPY, loaded.text)
    store.write_json(METADATA, meta)
    files += [STUDY_COPY, METADATA]
    return StudyRun(out_dir=store.root, counts=counts, failures=tuple(failures), seconds=seconds,
                    critical_tf=critical.get("critical_tf"), files=tuple(files), summary=summary)


def _metadata(loaded: LoadedStudy, store: ResultStore, command, parts, counts, timings, failures, critical) -> dict:
    import json

    old: dict = {}
    if store.path(METADATA).exists():
        try:
            old = json.loads(store.path(METADATA).read_text("utf-8"))
        except (OSError, ValueError):
            old = {}
    if old.get("study", {}).get("sha256") != loaded.sha256:
        old = {}  # results of another study version: do not mix their bookkeeping
    study = loaded.study
    meta = {
        "results_version": RESULTS_VERSION,
        "study": {"name": loaded.name, "file": str(Path(loaded.path).resolve()), "sha256": loaded.sha256,
                  "description": study.description},
        "report": {"title": study.report.title or f"flexopt study: {loaded.name}",
                   "formats": list(study.report.formats)},
        "versions": _versions(),
        "code_hash": code_hash(),
        "planners": [{"name": p.label, "kind": p.kind, "role": p.role} for p in study.planners],
        "ipopt_version": _ipopt_version(),
        "platform": platform.platform(),
        "seeds": {"simulation": study.simulation.seed,
                  "scenarios": {s.name: (s.seed if s.seed is not None else study.simulation.seed)
                                for s in study.scenarios}},
        "controllers": [{"name": c.label, "kind": c.kind, **c.physics(),
                         "sample_period": c.sample_period or study.simulation.sample_period,
                         "runs": [r.model_dump(exclude_none=True) for r in c.runs]} for c in study.controller_specs],
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "parts": {**old.get("parts", {})},
    }
    entry = {"command": command, "timings": timings, "counts": counts, "failures": list(failures)}
    for part in parts:
        meta["parts"][part] = {**entry, **({"sweep": critical} if part == "sweep" else {})}
    meta["failures"] = [f for p in meta["parts"].values() for f in p.get("failures", [])]
    meta["counts"] = {g: c for p in meta["parts"].values() for g, c in p.get("counts", {}).items()}
    if "sweep" in meta["parts"]:
        meta["sweep"] = meta["parts"]["sweep"].get("sweep", {})
        meta["sweep"].pop("envelope", None)
    meta["timings"] = timings
    return to_jsonable(meta)
