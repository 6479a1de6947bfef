"""Run a study: expand it into independent tasks, execute them on a backend, write the result files.

The physics lives in the layers below; this module only wires them.  The
task functions (:func:`plan_task`, :func:`run_task`, :func:`sweep_task`, all
dispatched by :func:`execute_task`) are top-level functions of plain data
returning plain data, so any :class:`~flexopt.studies.backend.Backend` can run
them in other processes.  They never raise: an exception becomes a result
with ``status = "error"``.

Statuses
--------
``success``     the task produced its result;
``unstable``    the closed loop blew up (a physical outcome: e.g. the plain
                quintic at small t_f, Sec. 4.2) -- recorded, not a failure;
``diverged``    the backward recursion grew without bound (Remark 2) -- recorded;
``skipped``     not applicable (e.g. an input shaper longer than t_f);
``failed``      the task could not produce its result (integrator failure, planner error);
``error``       an unexpected exception (message and traceback stored).

``failed`` and ``error`` are *run failures*, and so is ``diverged`` for the
planned runs (the requested run could not be simulated); in the t_f sweep a
diverged recursion or an unstable loop is a data point.  After failures the
results are still written and the CLI exits with code 1.

Caching
-------
Each task has a key, a hash of everything that determines its result (arm,
motion, t_f, planner options, controller, simulation options, scenario,
flexopt version).  Results are stored as JSON points
(:class:`~flexopt.studies.results.ResultStore`); a re-run loads every point
whose key is present and recomputes only the missing ones.
"""

from __future__ import annotations

import datetime as _dt
import platform
import time
import traceback
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np
import pandas as pd

from .. import __version__
from .backend import Backend, SerialBackend
from .results import METADATA, PLANS, STUDY_COPY, SUMMARY, SWEEP, TIMESERIES, ResultStore, to_jsonable
from .schema import ArmSpec, LoadedStudy, Study, TfGrid, spec_hash

__all__ = [
    "execute_task", "plan_task", "run_task", "sweep_task", "run_study", "StudyRun", "Progress",
    "NullProgress", "code_hash", "RESULTS_VERSION", "FAILURE_STATUSES", "METHOD_KINDS", "BASELINE_KINDS",
]

RESULTS_VERSION = 1
FAILURE_STATUSES = ("failed", "error")
RUN_FAILURE_STATUSES = FAILURE_STATUSES + ("diverged",)  # for planned runs: no simulation was possible
METHOD_KINDS = ("quintic", "optimal", "collocation")  # backward recursion + Eq. (10) feedforward
BASELINE_KINDS = ("rigid", "shaped")  # rigid computed torque (Q_d = 0)
TIMESERIES_PERIOD = 0.01  # s, spacing of the stored time series (metrics use every sample)
PLAN_SAMPLES = 201  # samples of each planned trajectory in plans.csv


# ============================================================================= plain-data helpers
@lru_cache(maxsize=16)
def _model_from_key(arm_json: str):
    import json

    from ..model.dynamics import ArmModel

    return ArmModel(ArmSpec.model_validate(json.loads(arm_json)).build())


def _model(arm: dict):
    import json

    return _model_from_key(json.dumps(arm, sort_keys=True))


def _traj_to_data(traj) -> dict:
    return {"x": traj.breakpoints.tolist(), "c": traj.coefficients.tolist(), "name": traj.name}


def _traj_from_data(d: dict):
    from ..trajectories import JointTrajectory

    return JointTrajectory.from_coefficients(np.asarray(d["x"]), np.asarray(d["c"]), name=d.get("name", "plan"))


def _weight(w):
    return None if w == "identity" else np.asarray(w, float)


def _f(v) -> float | None:
    """Finite float or None."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if np.isfinite(x) else None


def _error(exc: BaseException) -> dict:
    return {"status": "error", "message": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


# ============================================================================= task: plan
def _plan_polynomial(model, p: dict, th0, thf, tf, rtol, atol) -> dict:
    """Eq. (15)-(16) by shooting (Nelder-Mead / L-BFGS-B / SLSQP on the backward recursion)."""
    from ..planners.shooting import OptimalPlanProblem

    prob = OptimalPlanProblem(model, th0, thf, tf, m=int(p["m"]), K1=_weight(p["K1"]), K2=_weight(p["K2"]),
                              torque_weight=float(p["torque_weight"]), u_max=p.get("u_max"), rtol=rtol, atol=atol)
    kw: dict[str, Any] = {"method": p.get("optimizer", "nelder-mead")}
    if p.get("maxiter"):
        kw["maxiter"] = int(p["maxiter"])
    if p.get("target_ratio"):
        kw["target"] = float(p["target_ratio"]) * float(prob.cost(np.zeros(prob.shape)))
    res = prob.solve(**kw)
    return {
        "trajectory": res.trajectory, "B": np.asarray(res.B).tolist(), "J": _f(res.J),
        "J_tilde": _f(getattr(res, "J_tilde", None)), "J_quintic": _f(getattr(res, "J_quintic", None)),
        "solver_status": str(getattr(res, "status", "")), "solver_message": str(getattr(res, "message", "")),
        "converged": bool(getattr(res, "success", False)), "iterations": getattr(res, "iterations", None),
        "n_recursions": getattr(res, "n_recursions", None), "method": kw["method"],
    }


def _plan_collocation(model, p: dict, th0, thf, tf, rtol, atol) -> dict:
    """Eq. (16) by direct collocation (pyomo.dae + Ipopt), or the free joint trajectory."""
    opts: dict[str, Any] = {"nfe": int(p["nfe"]), "ncp": int(p["ncp"]), "rtol": rtol}
    if p.get("scheme"):
        opts["scheme"] = p["scheme"]
    common = {"K1": _weight(p["K1"]), "K2": _weight(p["K2"]), "torque_weight": float(p["torque_weight"]),
              "u_max": p.get("u_max")}
    if p.get("free"):
        from ..planners.free_trajectory import FreeTrajectoryProblem

        if p.get("jerk_weight") is not None:
            common["jerk_weight"] = float(p["jerk_weight"])
        if p.get("u_bound") is not None:
            common["u_bound"] = p["u_bound"]
        prob = FreeTrajectoryProblem(model, th0, thf, tf, **common, **opts)
    else:
        from ..planners.collocation import CollocationPlanProblem

        prob = CollocationPlanProblem(model, th0, thf, tf, m=int(p["m"]), **common, **opts)
    res = prob.solve()
    B = getattr(res, "B", None)
    return {
        "trajectory": res.trajectory, "B": None if B is None else np.asarray(B).tolist(), "J": _f(res.J),
        "J_tilde": _f(getattr(res, "J_tilde", None)), "J_quintic": None,
        "solver_status": str(res.status), "solver_message": str(getattr(res, "message", "")),
        "converged": bool(getattr(res, "success", res.status == "optimal")),
        "iterations": getattr(res, "iterations", None), "n_recursions": None,
        "method": "ipopt-free" if p.get("free") else "ipopt",
        "J_recursion": _f(getattr(res, "J_recursion", None)),
    }


def plan_task(task: dict) -> dict:
    """Plan one joint trajectory (planner x t_f) and evaluate its backward recursion (Eq. 11-12).

    ``task``: ``arm`` (ArmSpec data), ``theta0``, ``thetaf``, ``tf``, ``planner``
    (planner data), ``rtol``, ``atol``.  Returns ``status``, ``trajectory`` (PPoly
    data), ``e2``, ``J`` (Eq. 14), solver information and timings.
    """
    start = time.perf_counter()
    try:
        from ..control import backward_recursion
        from ..trajectories import quintic

        model = _model(task["arm"])
        p = task["planner"]
        kind = p["kind"]
        th0, thf, tf = np.asarray(task["theta0"], float), np.asarray(task["thetaf"], float), float(task["tf"])
        rtol, atol = float(task["rtol"]), float(task["atol"])
        out: dict[str, Any] = {"kind": kind, "m": p.get("m"), "solver_status": "", "converged": True}
        if kind in ("quintic", "rigid"):
            out["trajectory"] = quintic(th0, thf, tf)
        elif kind == "shaped":
            from ..simulation.baselines import shaped_desired

            try:
                src = shaped_desired(model, th0, thf, tf, kind=p.get("shaper", "zvd"))
            except ValueError as exc:  # shaper longer than the motion: not applicable at this t_f
                return {"status": "skipped", "message": str(exc), "kind": kind, "seconds": time.perf_counter() - start}
            out["trajectory"] = src.trajectory
            out["shaper"] = {"times": src.shaper.times.tolist(), "amplitudes": src.shaper.amplitudes.tolist(),
                             "name": src.shaper.name}
        elif kind == "optimal":
            out.update(_plan_polynomial(model, p, th0, thf, tf, rtol, atol))
        elif kind == "collocation":
            out.update(_plan_collocation(model, p, th0, thf, tf, rtol, atol))
        else:
            raise ValueError(f"unknown planner kind {kind!r}")
        traj = out.pop("trajectory")
        out["trajectory"] = _traj_to_data(traj)
        out["status"], out["message"] = "success", ""
        if kind in METHOD_KINDS:
            rec = backward_recursion(model, traj, rtol=rtol, atol=atol)
            out["recursion_status"] = rec.status
            out["e2"] = _f(rec.e2)
            out["peak_deflection_ratio"] = _f(rec.peak_deflection_ratio)
            if kind == "quintic":
                from ..planners.cost import initial_elastic_cost

                out["J"] = _f(initial_elastic_cost(rec.Q0, rec.dQ0))
            if not rec.ok:
                out["status"] = "diverged" if rec.status == "diverged" else "failed"
                out["message"] = f"backward recursion {rec.status}: {rec.message}"
        if out.get("solver_status") and not out.get("converged", True):
            out["message"] = (out["message"] + "; " if out["message"] else "") + \
                f"optimiser did not converge ({out['solver_status']}: {out.get('solver_message', '')})"
        out["seconds"] = time.perf_counter() - start
        return to_jsonable(out)
    except Exception as exc:  # noqa: BLE001 - a task never raises
        return {**_error(exc), "seconds": time.perf_counter() - start}


# ============================================================================= task: run (closed loop)
def _perturbation(scenario: dict, seed: int):
    """The simulation layer's Perturbation for a scenario (preset, then explicit overrides)."""
    from ..simulation import Perturbation

    s = scenario
    seed = int(s["seed"]) if s.get("seed") is not None else int(seed)
    base = Perturbation.paper(seed=seed) if s.get("preset") == "paper" else Perturbation(seed=seed)
    upd: dict[str, Any] = {}
    for key in ("m_tip_scale", "EI_scale", "plant_damping"):
        if s.get(key) is not None:
            upd[key] = float(s[key])
    if s.get("dtheta0") is not None:
        v = s["dtheta0"]
        upd["dtheta0"] = tuple(v) if isinstance(v, list) else float(v)
    if s.get("dq0") is not None:
        upd["dq0"] = tuple(s["dq0"])
    elif s.get("dq0_first_mode") is not None:
        upd["dq0"] = float(s["dq0_first_mode"])  # scalar: first mode of each link
    if s.get("noise") is not None:
        upd["noise_theta"] = upd["noise_dtheta"] = float(s["noise"])
    return replace(base, **upd) if upd else base


def _options(sim: dict):
    from ..simulation import SimulationOptions

    sp = None if sim["sample_period"] == "continuous" else float(sim["sample_period"])
    out = sim.get("output_period")
    if out is None:
        out = sp * max(1, round(TIMESERIES_PERIOD / sp)) if sp else TIMESERIES_PERIOD
    elif sp:
        out = sp * max(1, round(float(out) / sp))
    extra: dict[str, Any] = {}
    if sim.get("velocity", "exact") != "exact":
        extra["velocity"] = sim["velocity"]
    if sim.get("velocity_filter_hz") is not None:
        extra["velocity_filter_hz"] = float(sim["velocity_filter_hz"])
    if sim.get("encoder_counts") is not None:
        c = sim["encoder_counts"]
        extra["encoder_counts"] = tuple(int(x) for x in c) if isinstance(c, list) else int(c)
    if sim.get("u_limit") is not None:
        u = sim["u_limit"]
        extra["u_limit"] = tuple(float(x) for x in u) if isinstance(u, list) else float(u)
    return SimulationOptions(sample_period=sp, t_after=float(sim["t_after"]), rtol=float(sim["rtol"]),
                             atol=float(sim["atol"]), output_period=float(out),
                             validity_threshold=float(sim["validity_threshold"]), **extra)


def _gain(model, controller: dict, source, sample_period: float | None):
    """Eq. (13) gains: the study's constant ones (default: the paper's) or k(t) [I, ratio I] scheduled
    along the desired motion (for the controller's zero-order hold when it is sampled)."""
    from ..control import ConstantGain, schedule_gain

    if controller["kind"] == "scheduled":
        kw: dict[str, Any] = {"ratio": float(controller["ratio"]), "sample_period": sample_period}
        if controller.get("margin") is not None:
            kw["margin"] = float(controller["margin"])
        return schedule_gain(model, source, **kw)
    if controller.get("Kp") is None and controller.get("Kd") is None:
        return ConstantGain.paper()
    paper = ConstantGain.paper()
    Kp = controller.get("Kp") if controller.get("Kp") is not None else paper.Kp
    Kd = controller.get("Kd") if controller.get("Kd") is not None else paper.Kd
    return ConstantGain(np.asarray(Kp, float), np.asarray(Kd, float))


_RUN_STATUS = {"success": "success", "blow_up": "unstable", "skipped": "skipped", "integrator_failed": "failed"}


def _classify_sim(status: str) -> str:
    return _RUN_STATUS[status]


def _series(res, gain) -> dict:
    """Time series the report figures need (decimated by the simulation's output period)."""
    g = gain.sample(res.t)
    return {"t": res.t, "theta": res.theta, "theta_d": res.theta_d, "tip": res.tip, "tip_d": res.tip_d,
            "u": res.u, "Kp": g.Kp, "Kd": g.Kd}


def run_task(task: dict) -> dict:
    """One closed-loop run (planner x t_f x scenario): Eq. (13) on the (perturbed) plant.

    ``task``: ``arm``, ``kind`` (planner kind), ``trajectory`` (PPoly data),
    ``controller``, ``simulation``, ``scenario``, ``rtol``, ``atol``,
    ``series`` (store time series).  Returns ``status``, ``sim_status``,
    ``metrics`` (flat row), ``series`` and timings.
    """
    start = time.perf_counter()
    try:
        from ..control import backward_recursion
        from ..simulation import simulate
        from ..simulation.baselines import rigid_desired

        model = _model(task["arm"])
        traj = _traj_from_data(task["trajectory"])
        if task["kind"] in METHOD_KINDS:
            source = backward_recursion(model, traj, rtol=float(task["rtol"]), atol=float(task["atol"]))
            if not source.ok:
                st = "diverged" if source.status == "diverged" else "failed"
                return {"status": st, "message": f"backward recursion {source.status}: {source.message}",
                        "sim_status": "skipped", "metrics": {}, "seconds": time.perf_counter() - start}
        else:
            source = rigid_desired(model, traj)
        opts = _options(task["simulation"])
        gain = _gain(model, task["controller"], source, opts.sample_period)
        pert = _perturbation(task["scenario"], task["simulation"]["seed"])
        res = simulate(model, source, gain, opts, pert)
        status = _classify_sim(res.status)
        out = {"status": status, "message": "" if status == "success" else res.message, "sim_status": res.status,
               "metrics": res.metrics.as_row(), "seconds": time.perf_counter() - start,
               "sim_seconds": res.stats.seconds}
        if task.get("series", True):
            out["series"] = _series(res, gain)
        return to_jsonable(out)
    except Exception as exc:  # noqa: BLE001
        return {**_error(exc), "seconds": time.perf_counter() - start}


# ============================================================================= task: sweep point
def sweep_task(task: dict) -> dict:
    """One point of the t_f sweep.

    ``task["what"] == "e2"``: |e|^2 = |Q_d(t0)|^2 + |Q_d'(t0)|^2 of the quintic at
    this t_f (Fig. 3).  ``"closed_loop"``: plan with ``task["planner"]`` and run the
    closed loop (no stored time series); returns the plan and the metrics.
    """
    start = time.perf_counter()
    try:
        if task["what"] == "e2":
            from ..simulation.sweep import tf_sweep_point

            pt = tf_sweep_point(_model(task["arm"]), np.asarray(task["theta0"], float),
                                np.asarray(task["thetaf"], float), float(task["tf"]),
                                rtol=float(task["rtol"]), atol=float(task["atol"]))
            ok = pt.status == "success"
            return to_jsonable({"status": "success" if ok else pt.status,
                                "message": "" if ok else f"backward recursion {pt.status}",
                                "e2": _f(pt.e2), "recursion_status": pt.status,
                                "peak_deflection_ratio": _f(pt.peak_deflection_ratio),
                                "seconds": time.perf_counter() - start})
        plan = plan_task(task)
        if plan["status"] != "success":
            return {"status": plan["status"], "message": plan.get("message", ""), "plan": plan, "metrics": {},
                    "seconds": time.perf_counter() - start}
        run = run_task({**task, "kind": task["planner"]["kind"], "trajectory": plan["trajectory"], "series": False})
        plan = {k: v for k, v in plan.items() if k != "trajectory"}
        return {"status": run["status"], "message": run.get("message", ""), "plan": plan,
                "metrics": run.get("metrics", {}), "sim_status": run.get("sim_status"),
                "seconds": time.perf_counter() - start}
    except Exception as exc:  # noqa: BLE001
        return {**_error(exc), "seconds": time.perf_counter() - start}


_TASKS: dict[str, Callable[[dict], dict]] = {"plan": plan_task, "run": run_task, "sweep": sweep_task}


def execute_task(task: dict) -> dict:
    """Dispatch a task by ``task["task"]`` ("plan", "run", "sweep"); never raises."""
    try:
        fn = _TASKS[task["task"]]
    except KeyError:
        return {"status": "error", "message": f"unknown task {task.get('task')!r}"}
    return fn(task)


# ============================================================================= orchestration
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
        pass

    def advance(self, name: str, label: str, status: str) -> None:
        pass

    def log(self, text: str) -> None:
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


def _planner_data(p) -> dict:
    d = p.model_dump(mode="json")
    d.pop("name", None)
    d.pop("tf", None)
    d.pop("compare_m", None)
    return d


_PHYSICS_PACKAGES = ("numerics", "model", "trajectories", "control", "simulation", "planners")


@lru_cache(maxsize=1)
def code_hash() -> str:
    """Hash of the source of the layers that compute results (and of this runner).

    Part of every point's key: results computed by other code are not reused.
    """
    import hashlib

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    files = [p for pkg in _PHYSICS_PACKAGES for p in sorted((root / pkg).rglob("*.py"))] + [Path(__file__)]
    for f in files:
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
def _plan_jobs(study: Study, common: dict) -> list[_Job]:
    jobs = []
    for p in study.planners:
        pdata = _planner_data(p)
        variants = [None] + [m for m in getattr(p, "compare_m", []) if m != getattr(p, "m", None)]
        for tf in study.planner_tfs(p):
            for m in variants:
                pd_ = pdata if m is None else {**pdata, "m": int(m)}
                payload = {**common, "task": "plan", "tf": tf, "planner": pd_}
                name = f"{p.label}-{_tf_label(tf)}" + ("" if m is None else f"-m{m}")
                key = _key("plan", common["arm"], common["theta0"], common["thetaf"], tf, pd_,
                           common["rtol"], common["atol"])
                jobs.append(_Job("points/plan", name, key, payload,
                                 meta={"planner": p.label, "kind": p.kind, "tf": tf, "variant": m is not None,
                                       "m": pd_.get("m")}))
    return jobs


def _controller_data(study: Study, c) -> tuple[dict, dict]:
    """(controller options, simulation options with the controller's period) of one controller's runs."""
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
            scd = {k: v for k, v in sc.model_dump(mode="json").items() if k != "name"}
            for c in study.controller_specs:
                if not c.applies(pj.meta["planner"], pj.meta["tf"], sc.name):
                    continue
                ctrl, sim = _controller_data(study, c)
                name = f"{pj.name}-{sc.name}" + (f"-{c.label}" if many else "")
                meta = {**pj.meta, "scenario": sc.name, "plan": pj, **_controller_meta(c, sim)}
                if pj.result is None or pj.result.get("status") != "success":
                    jobs.append(_Job("points/run", name, "", {}, result={
                        "status": "skipped" if pj.result and pj.result.get("status") in ("skipped", "diverged")
                        else "failed",
                        "message": f"plan {pj.result.get('status') if pj.result else 'missing'}: "
                                   f"{(pj.result or {}).get('message', '')}", "metrics": {}}, meta=meta))
                    continue
                payload = {**common, "task": "run", "kind": pj.meta["kind"], "trajectory": pj.result["trajectory"],
                           "controller": ctrl, "simulation": sim, "scenario": scd, "series": True}
                key = _key("run", common["arm"], pj.result["trajectory"], pj.meta["kind"], ctrl, sim,
                           scd, common["rtol"], common["atol"])
                jobs.append(_Job("points/run", name, key, payload, meta=meta))
    return jobs


def _sweep_jobs(study: Study, common: dict, grid: TfGrid, planner_grid: TfGrid | None) -> list[_Job]:
    sw = study.sweep
    jobs = []
    for tf in grid.grid():
        payload = {**common, "task": "sweep", "what": "e2", "tf": tf}
        key = _key("sweep-e2", common["arm"], common["theta0"], common["thetaf"], tf, common["rtol"], common["atol"])
        jobs.append(_Job("sweep/points", f"{_tf_label(tf)}-e2", key, payload, meta={"tf": tf, "series": "e2"}))
    if sw is None or not sw.planners:
        return jobs
    c = study.sweep_controller()
    ctrl, sim = _controller_data(study, c)
    sc = study.scenarios[0] if sw.scenario is None else next(s for s in study.scenarios if s.name == sw.scenario)
    scd = {k: v for k, v in sc.model_dump(mode="json").items() if k != "name"}
    for tf in (planner_grid or grid).grid():
        for name in sw.planners:
            p = study.planner(name)
            pdata = _planner_data(p)
            payload = {**common, "task": "sweep", "what": "closed_loop", "tf": tf, "planner": pdata,
                       "controller": ctrl, "simulation": sim, "scenario": scd}
            key = _key("sweep-cl", common["arm"], common["theta0"], common["thetaf"], tf, pdata, ctrl, sim, scd,
                       common["rtol"], common["atol"])
            jobs.append(_Job("sweep/points", f"{_tf_label(tf)}-{name}", key, payload,
                             meta={"tf": tf, "series": name, "kind": p.kind, "scenario": sc.name,
                                   **_controller_meta(c, sim)}))
    return jobs


# ----------------------------------------------------------------------------- tables
def _summary_table(runs: list[_Job]) -> pd.DataFrame:
    rows = []
    for j in runs:
        r = j.result or {}
        plan = j.meta["plan"].result or {}
        row = {
            "run": j.name, "planner": j.meta["planner"], "kind": j.meta["kind"], "scenario": j.meta["scenario"],
            "controller": j.meta["controller"], "controller_kind": j.meta["controller_kind"],
            "sample_period_s": j.meta["sample_period_s"], "tf_s": j.meta["tf"], "status": r.get("status"), "sim_status": r.get("sim_status", ""),
            "plan_status": plan.get("status"), "solver_status": plan.get("solver_status", ""),
            "J": plan.get("J"), "J_recursion": plan.get("J_recursion"), "J_quintic": plan.get("J_quintic"),
            "plan_e2": plan.get("e2"),
            "iterations": plan.get("iterations"), "n_recursions": plan.get("n_recursions"),
            "plan_seconds": plan.get("seconds"), "run_seconds": r.get("seconds"),
        }
        metrics = dict(r.get("metrics") or {})
        metrics.pop("tf_s", None)
        warn = [w for w in (metrics.pop("warnings", "") or "").split("; ") if w]
        for msg in (plan.get("message"), r.get("message") if r.get("status") != "success" else None):
            if msg:
                warn.append(str(msg))
        row.update(metrics)
        row["warnings"] = "; ".join(dict.fromkeys(warn))
        rows.append(row)
    return pd.DataFrame(rows)


def _timeseries_table(runs: list[_Job]) -> pd.DataFrame:
    parts = []
    for j in runs:
        s = (j.result or {}).get("series")
        if not s:
            continue
        t = np.asarray(s["t"], float)
        for var in ("theta", "theta_d", "tip", "tip_d", "u", "Kp", "Kd"):
            a = np.asarray(s.get(var, []), float)
            if a.size == 0:
                continue
            a = a.reshape(t.size, -1)
            k, m = a.shape
            parts.append(pd.DataFrame({
                "run": j.name, "planner": j.meta["planner"], "kind": j.meta["kind"], "scenario": j.meta["scenario"],
                "controller": j.meta["controller"], "tf_s": j.meta["tf"], "t": np.repeat(t, m), "variable": var,
                "index": np.tile(np.arange(1, m + 1), k), "value": a.reshape(-1),
            }))
    if not parts:
        return pd.DataFrame(columns=["run", "planner", "kind", "scenario", "controller", "tf_s", "t", "variable",
                                     "index", "value"])
    return pd.concat(parts, ignore_index=True)


def _plans_table(plans: list[_Job]) -> pd.DataFrame:
    from ..trajectories import JointTrajectory  # noqa: F401 - via _traj_from_data

    parts = []
    for j in plans:
        r = j.result or {}
        if r.get("status") != "success" or "trajectory" not in r:
            continue
        traj = _traj_from_data(r["trajectory"])
        t = np.linspace(traj.t0, traj.tf, PLAN_SAMPLES)
        s = traj.evaluate(t)
        n = traj.n
        parts.append(pd.DataFrame({
            "planner": j.meta["planner"], "kind": j.meta["kind"], "m": j.meta.get("m"),
            "variant": j.meta["variant"], "tf_s": j.meta["tf"], "J": r.get("J"), "e2": r.get("e2"),
            "t": np.repeat(t, n), "joint": np.tile(np.arange(1, n + 1), t.size),
            "theta": s.theta.reshape(-1), "dtheta": s.dtheta.reshape(-1), "ddtheta": s.ddtheta.reshape(-1),
        }))
    if not parts:
        return pd.DataFrame(columns=["planner", "kind", "m", "variant", "tf_s", "J", "e2", "t", "joint",
                                     "theta", "dtheta", "ddtheta"])
    return pd.concat(parts, ignore_index=True)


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


def _sweep_table(jobs: list[_Job], threshold: float | None, relative: bool = True) -> tuple[pd.DataFrame, dict]:
    e2_jobs = sorted((j for j in jobs if j.meta["series"] == "e2"), key=lambda j: j.meta["tf"])
    rows = []
    info: dict = {"critical_tf": None}
    tf = np.array([j.meta["tf"] for j in e2_jobs], float)
    e2 = np.array([(j.result or {}).get("e2") if (j.result or {}).get("e2") is not None else np.nan
                   for j in e2_jobs], float)
    env = np.full(tf.size, np.nan)
    if tf.size:
        try:
            info = _critical_tf(tf, e2, threshold, relative)
            env = np.asarray(info.get("envelope", env), float)
        except Exception as exc:  # noqa: BLE001 - the curve is still written
            info = {"critical_tf": None, "error": f"{type(exc).__name__}: {exc}"}
    for j, e, v in zip(e2_jobs, e2, env):
        r = j.result or {}
        rows.append({"series": "e2", "kind": "recursion", "tf_s": j.meta["tf"], "status": r.get("status"),
                     "e2": None if not np.isfinite(e) else float(e), "e2_envelope": _f(v),
                     "peak_deflection_ratio_desired": r.get("peak_deflection_ratio"), "seconds": r.get("seconds"),
                     "message": r.get("message", "")})
    order = {name: i for i, name in enumerate(dict.fromkeys(j.meta["series"] for j in jobs))}  # the study's order
    planner_jobs = (j for j in jobs if j.meta["series"] != "e2")
    for j in sorted(planner_jobs, key=lambda j: (order[j.meta["series"]], j.meta["tf"])):
        r = j.result or {}
        plan = r.get("plan") or {}
        m = dict(r.get("metrics") or {})
        m.pop("tf_s", None)
        rows.append({"series": j.meta["series"], "kind": j.meta["kind"], "tf_s": j.meta["tf"],
                     "status": r.get("status"), "e2": plan.get("e2"), "J": plan.get("J"),
                     "scenario": j.meta.get("scenario"), "controller": j.meta.get("controller"), **m,
                     "seconds": r.get("seconds"),
                     "message": r.get("message", "")})
    return pd.DataFrame(rows), info


# ----------------------------------------------------------------------------- entry point
PARTS = ("runs", "sweep")


def run_study(loaded: LoadedStudy, out_dir: str | Path, *, backend: Backend | None = None,
              parts: tuple[str, ...] = PARTS, tf_grid: TfGrid | None = None, progress: Progress | None = None,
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
    parts : tuple of {"runs", "sweep"}
        ``runs``: every planner x t_f x scenario (summary, time series, plans);
        ``sweep``: the t_f sweep (needs a ``[sweep]`` section or ``tf_grid``).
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
        summary = _summary_table(runs)
        store.write_csv(SUMMARY, summary)
        store.write_csv(TIMESERIES, _timeseries_table(runs), float_format="%.7g")
        store.write_csv(PLANS, _plans_table(plans))
        files += [SUMMARY, TIMESERIES, PLANS]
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
        table, critical = _sweep_table(sweeps, sw.e2_threshold if sw else None, sw.e2_relative if sw else True)
        store.write_csv(SWEEP, table)
        files.append(SWEEP)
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
