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
import json
import os
import platform
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable, Protocol

import numpy as np
import pandas as pd

from .. import __version__
from . import tables
from .backend import Backend, SerialBackend
from .bounds import Limits
from .errors import StudyError
from .results import (_TIMESERIES_CSV, ADAPT, CROSSCHECKS, METADATA, MINTIME, PLANS, REMEDIES, REPORT_FILES, ROBUSTNESS,
                      STUDY_COPY, SUMMARY, SWEEP, TABLES, TIMESERIES, OutputDirError, ResultStore, to_jsonable)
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
    "TASK_CODE", "execute_task", "check_resources", "remedies_setup", "adapt_setup",
]

RESULTS_VERSION = 2
FAILURE_STATUSES = ("solver_failed", "failed", "error")
"""Task statuses that are failures: counted in ``metadata.failures`` (exit code 1) and never reused from the cache."""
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
            "thetaf": list(study.motion.thetaf), "rtol": study.simulation.rtol, "atol": study.simulation.atol,
            "limits": study.limits.model_dump(mode="json")}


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
    """t_f in a point's name: ``tf005.0000`` (sorts as text); bounded for any t_f (the value is in the point)."""
    return f"tf{tf:08.4f}" if tf < 1e4 else f"tf{tf:.4e}"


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
        store.save_point(j.group, j.name, j.key, result, {"tf": j.meta.get("tf"), "group": j.group})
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


def _ipopt() -> dict:
    """Whether an Ipopt interface really solves, and its version (never a version nobody can use)."""
    try:
        from ..solvers import ipopt_status

        return ipopt_status()
    except Exception as exc:  # noqa: BLE001 - metadata only
        return {"working": False, "solver": None, "version": None, "message": f"{type(exc).__name__}: {exc}"}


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


def _plan_job(study: Study, p, q, tf: float, common: dict, variant: bool = False) -> _Job:
    """The plan job of planner entry ``p`` (or its variant ``q``) at ``t_f``."""
    pl = _planner_payload(q)
    payload = {**common, "task": "plan", "tf": tf, **pl}
    name = f"{p.label}-{_tf_label(tf)}" + (f"-m{q.physics()['m']}" if variant else "")
    key = _key("plan", common["arm"], common["theta0"], common["thetaf"], tf, pl["planner"],
               common["rtol"], common["atol"], *([common["limits"]] if q.uses_limits else []))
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
                planned = pj.result.get("planned_gain")  # the gains a plan was shaped for, if it records them
                payload = {**common, "task": "run", **pl, "trajectory": pj.result["trajectory"],
                           "controller": ctrl, "simulation": sim, "scenario": scd, "series": True,
                           **({"planned_gain": planned} if planned else {})}
                key = _key("run", common["arm"], pj.result["trajectory"], pl["planner"], ctrl, sim,
                           scd, common["rtol"], common["atol"], *([planned] if planned else []))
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


def _is_nominal_plant(pert) -> bool:
    """True for the nominal plant: no parameter, initial-state or measurement error (any noise seed)."""
    from ..simulation import Perturbation

    a, b = pert.as_dict(), Perturbation().as_dict()
    a.pop("seed", None), b.pop("seed", None)
    return a == b


def remedies_setup(study: Study) -> dict | None:
    """What :func:`~flexopt.studies.tables.remedies_table` needs of the study (None: the study writes no
    ``remedies.csv``; it does when it declares ``[adapt]`` or ``[robustness.monte_carlo]``).

    ``nominal``: the first scenario without any error; ``disturbed``: the ``[adapt]`` scenario, else the
    first scenario that changes the plant's parameters; ``method``: the ``[adapt]`` planner, else the first
    ``optimal`` planner, else the first planner of role "method"; ``controllers``: per planner, the
    controllers that run it on the nominal or the disturbed plant."""
    rb_mc = study.robustness is not None and study.robustness.monte_carlo is not None
    if study.adapt is None and not rb_mc:
        return None
    seed = study.simulation.seed
    nominal = next((sc.name for sc in study.scenarios if _is_nominal_plant(sc.build(seed))), None)
    if study.adapt is not None:
        disturbed = adapt_setup(study)[0].name
    else:
        disturbed = next((sc.name for sc in study.scenarios if sc.build(seed).changes_parameters), None)
    method = (study.adapt.planner if study.adapt is not None and study.adapt.planner is not None else
              next((p.label for p in study.planners if p.kind == "optimal"),
                   next((p.label for p in study.planners if p.role == "method"), None)))
    scen = [s for s in (nominal, disturbed) if s is not None]
    controllers = {}
    tfs = {}
    for p in study.planners:
        tfs[p.label] = [float(t) for t in study.planner_tfs(p)]
        controllers[p.label] = [c.label for c in study.controller_specs
                                if any(c.applies(p.label, tf, sc) for tf in tfs[p.label] for sc in scen)]
    return {"planners": [(p.label, p.kind, p.role) for p in study.planners], "tfs": tfs,
            "controllers": controllers, "method": method, "nominal": nominal, "disturbed": disturbed,
            "monte_carlo": rb_mc,
            "adapt_controller": adapt_setup(study)[1].label if study.adapt is not None else None}


def _adapt_jobs(study: Study, common: dict) -> list[_Job]:
    """One ``adapt`` task per t_f of ``[adapt]``."""
    from .robustness import monte_carlo_plants, monte_carlo_tfs

    sc, c, p, tfs = adapt_setup(study)
    ctrl, sim = _controller_data(study, c)
    mc = monte_carlo_plants(study)  # each adapted plan also runs on the Monte Carlo plants (the same draw)
    mc_plants = [pert.as_dict() for pert in mc[0]] if mc is not None else []
    mc_tfs = monte_carlo_tfs(study)
    jobs = []
    for tf in tfs:
        pl = _planner_payload(p) if p is not None else {"planner": None, "planner_module": None}
        plants = mc_plants if mc_tfs is None or any(abs(float(tf) - x) <= 1e-9 for x in mc_tfs) else []
        payload = {**common, "task": "adapt", "tf": float(tf), "adapt": study.adapt.model_dump(mode="json"),
                   **pl, "controller": ctrl, "simulation": sim, "scenario": sc.physics(), "plants": plants}
        key = _key("adapt", common["arm"], float(tf), study.adapt.model_dump(mode="json"), pl["planner"], ctrl,
                   sim, sc.physics(), common["rtol"], common["atol"], common["theta0"], common["thetaf"],
                   *([plants] if plants else []))
        meta = {"tf": float(tf), "scenario": sc.name, "controller": c.label, "plants": len(plants),
                "cost": (50.0 + study.adapt.iterations * len(plants)) * _run_cost(tf, sim)}
        jobs.append(_Job("points/adapt", f"adapt-{_tf_label(tf)}-{sc.name}", key, payload, meta=meta))
    return jobs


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
                       scd, common["rtol"], common["atol"], *([common["limits"]] if p.uses_limits else []))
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


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _expected(jobs: list[_Job]) -> list[dict]:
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
        self.jobs: dict[str, list[_Job]] = {"plan": [], "run": [], "sweep": []}
        self.run_names: list[_Job] = []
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
            "planners": [{"name": p.label, "kind": p.kind, "role": p.role} for p in study.planners],
            "limits": _limits_meta(study),
            "ipopt_version": ipopt.get("version") if ipopt.get("working") else None,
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
            old = json.loads(path.read_text("utf-8"))
        except (OSError, ValueError):
            return {}
        if not isinstance(old, dict) or old.get("study", {}).get("sha256") != self.loaded.sha256:
            return {}  # results of another study version: do not mix their bookkeeping
        return {k: v for k, v in (old.get("parts") or {}).items() if k not in self.parts and isinstance(v, dict)}

    def _part_jobs(self, part: str) -> list[_Job]:
        if part == "runs":
            runs = self.jobs["run"] or self.run_names
            return self.jobs["plan"] + runs + self.jobs.get("adapt", [])
        if part == "robustness":  # its jobs are known when it has run (an interrupted one lists none)
            return self.jobs.get("robustness_plan", []) + self.jobs.get("robustness", [])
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
        meta = {**self.base, "created": self.started, "parts": parts,
                "complete": all(p.get("complete", True) for p in parts.values()),
                "state": state if not done or all(p.get("complete", True) for p in parts.values()) else "partial"}
        meta["failures"] = [f for p in parts.values() for f in p.get("failures", [])]
        meta["missing"] = [m for p in parts.values() for m in p.get("missing", [])]
        meta["counts"] = {g: c for p in parts.values() for g, c in p.get("counts", {}).items()}
        if "sweep" in parts:
            meta["sweep"] = {k: v for k, v in (parts["sweep"].get("sweep") or {}).items() if k != "envelope"}
        meta["timings"] = self.timings
        self.store.write_json(METADATA, to_jsonable(meta))

    # -- phases ---------------------------------------------------------------------------------
    def begin(self, plans: list[_Job], runs: list[_Job], sweeps: list[_Job]) -> None:
        self.jobs["plan"], self.run_names, self.jobs["sweep"] = plans, runs, sweeps
        self.old_parts = self._old_parts()
        self.store.write_text(STUDY_COPY, self.loaded.text)
        self._write_metadata("running")  # first: from now on the directory says it is incomplete
        self.store.remove_stale_temporaries()  # left by a killed run (we hold the lock: nobody else writes)
        self.store.remove(*[t for part in self.parts for t in TABLES[part]], *REPORT_FILES)

    def checkpoint(self) -> None:
        self._write_metadata("running")

    def tally(self, group: str, jobs: list[_Job]) -> None:
        real = [j for j in jobs if j.key]
        self.counts[group] = {"computed": sum(not j.reused and j.result is not None for j in real),
                              "reused": sum(j.reused for j in real), "total": len(jobs)}
        bad = FAILURE_STATUSES if group == "sweep" else RUN_FAILURE_STATUSES
        self.failures.extend(_failure_line(j) for j in real if (j.result or {}).get("status") in bad)

    @property
    def computed(self) -> int:
        return sum(1 for js in self.jobs.values() for j in js if j.key and j.result is not None and not j.reused)

    def write_tables(self, finished_only: bool = False) -> None:
        keep = (lambda js: [j for j in js if j.result is not None]) if finished_only else (lambda js: js)
        if "runs" in self.parts:
            plans = keep(self.jobs["plan"])
            runs = [j for j in keep(self.jobs["run"]) if j.meta["plan"].result is not None]
            self.summary = tables.summary_table(runs)
            self.store.write_csv(SUMMARY, self.summary)
            self.store.write_parquet(TIMESERIES, tables.timeseries_table(runs))
            self.store.remove(_TIMESERIES_CSV)  # the pre-Parquet file of an older run
            self.store.write_csv(PLANS, tables.plans_table(plans))
            self.store.write_csv(CROSSCHECKS, tables.crosscheck_table(plans))
            self.files += [SUMMARY, TIMESERIES, PLANS, CROSSCHECKS]
            mt = tables.min_time_table(plans)
            if not mt.empty:
                self.store.write_csv(MINTIME, mt)
                self.files.append(MINTIME)
            if self.jobs.get("adapt"):
                self.store.write_csv(ADAPT, tables.adapt_table(keep(self.jobs["adapt"])))
                self.files.append(ADAPT)
        if "sweep" in self.parts:
            self.store.write_csv(SWEEP, tables.sweep_table(keep(self.jobs["sweep"]), self.critical))
            self.files.append(SWEEP)

    def write_remedies(self) -> None:
        """``remedies.csv`` from the tables in the directory (this run's and those of parts run before)."""
        setup = remedies_setup(self.loaded.study)
        if setup is None:
            return
        from .results import read_table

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
                        critical_tf=self.critical.get("critical_tf"), files=tuple(self.files),
                        summary=self.summary)


def _interrupt_acknowledged() -> None:
    from .interrupts import acknowledge

    acknowledge()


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
    from .schema import sweep_issues

    for issue in sweep_issues(study):
        raise ValueError(f"cannot sweep: {issue.describe()}")
    return grid, tf_grid or (study.sweep.planner_tf if study.sweep is not None else None)


def _checked(loaded: LoadedStudy, parts, tf_grid, workers: int, limits: Limits | None):
    from .bounds import estimate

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
    common = _common(study)
    plans = _plan_jobs(study, common) if "runs" in parts else []
    run_names = _run_jobs(study, common, plans) if "runs" in parts else []  # names (keys need the plans)
    for j in run_names:
        j.result = None  # placeholders: expected, not computed yet
    sweeps = _sweep_jobs(study, common, grid, planner_grid) if "sweep" in parts else []
    store = ResultStore(Path(out_dir))
    store.prepare()
    with store.lock(on_wait):
        run = _Run(loaded, store, parts, command, est)
        run.begin(plans, run_names, sweeps)
        try:
            if "runs" in parts:
                t0 = time.perf_counter()
                _execute(plans, store, backend, progress, "plan")
                run.tally("plan", plans)
                run.timings["plan_s"] = time.perf_counter() - t0
                t0 = time.perf_counter()
                runs = _run_jobs(study, common, plans)
                run.jobs["run"] = runs
                run.checkpoint()  # the runs' keys are known now
                _execute([j for j in runs if j.key], store, backend, progress, "run")
                run.tally("run", runs)
                run.timings["run_s"] = time.perf_counter() - t0
                if study.adapt is not None:  # [adapt]: run-to-run identification and re-planning
                    t0 = time.perf_counter()
                    adapts = _adapt_jobs(study, common)
                    run.jobs["adapt"] = adapts
                    _execute(adapts, store, backend, progress, "adapt")
                    run.tally("adapt", adapts)
                    run.timings["adapt_s"] = time.perf_counter() - t0
            if "sweep" in parts:
                t0 = time.perf_counter()
                _execute(sweeps, store, backend, progress, "sweep")
                run.tally("sweep", sweeps)
                run.timings["sweep_s"] = time.perf_counter() - t0
                sw = study.sweep
                run.critical = _sweep_criterion(sweeps, sw.e2_threshold if sw else None,
                                                sw.e2_relative if sw else True)
            if "robustness" in parts:
                from .robustness import run_robustness

                t0 = time.perf_counter()
                part = run_robustness(study, common, store, backend, progress)  # writes its own tables
                for group, jobs in part.jobs.items():
                    run.jobs[group] = jobs
                    run.tally(group, jobs)
                run.timings["robustness_s"] = time.perf_counter() - t0
                run.files += part.files
            return run.finish()
        except BaseException as exc:
            _interrupt_acknowledged()
            try:
                backend.close(cancel=True)  # stop the workers before writing what is finished
            except Exception:  # noqa: BLE001
                pass
            try:
                run.abort(exc)
            except Exception:  # noqa: BLE001 - the original exception matters more
                pass
            raise
