"""The task functions of a study: plain JSON data in, plain JSON data out, runnable in any process.

:func:`plan_task`, :func:`run_task`, :func:`sweep_task` and
:func:`robustness_task` (dispatched by
:func:`execute_task` on ``task["task"]``) re-validate the specs they carry
(:mod:`flexopt.studies.specs`, the planner registry) and call their
``build()`` / ``plan()``; the physics is in the layers below.  A task never
raises: an exception becomes a result with ``status = "error"``.

Task statuses (:data:`TASK_STATUSES`)
-------------------------------------
``success``     the task produced its result;
``unstable``    the closed loop blew up (a physical outcome: e.g. the plain
                quintic at small t_f, Sec. 4.2) -- recorded, not a failure;
``diverged``    the backward recursion grew without bound (Remark 2) -- recorded;
``skipped``     not applicable (e.g. an input shaper longer than t_f);
``solver_failed`` the planner's NLP solver (Ipopt) did not converge or could not run: the plan
                is not usable (its ``solver_exit`` and ``termination_condition`` are stored);
``failed``      the task could not produce its result (integrator failure, planner error, a plan
                whose status is one of :data:`~flexopt.planners.result.FAILED_STATUSES`);
``error``       an unexpected exception (message and traceback stored).

Each result carries ``warnings``: a list of
:class:`~flexopt.diagnostics.WarningRecord` as plain dicts.

This module, :mod:`~flexopt.studies.specs` and :mod:`~flexopt.studies.planners`
determine the results; :func:`flexopt.studies.runner.code_hash` hashes them
(and the physics packages), not the tables, reports or orchestration.
"""

from __future__ import annotations

import json
import time
import traceback
from functools import lru_cache
from typing import Any, Callable

import numpy as np

from ..diagnostics import RECURSION_DIVERGED, RECURSION_FAILED, WarningRecord
from ..planners.result import PlannerResult
from .planners import PlanNotApplicable, PlanProblem, planner_from_data
from .results import to_jsonable
from .specs import ArmSpec, ScenarioSpec, SimulationSpec, controller_from_data

__all__ = ["execute_task", "plan_task", "run_task", "sweep_task", "robustness_task", "model_of", "trajectory_to_data",
           "trajectory_from_data", "gain_to_data", "gain_from_data", "export_record", "plan_record", "TASK_STATUSES",
           "RUN_STATUS"]

TASK_STATUSES = ("success", "unstable", "diverged", "skipped", "solver_failed", "failed", "error")
RUN_STATUS = {"success": "success", "blow_up": "unstable", "skipped": "skipped", "integrator_failed": "failed"}
"""Task status of each :data:`~flexopt.simulation.closed_loop.SIMULATION_STATUSES` value."""


# ============================================================================= plain-data helpers
@lru_cache(maxsize=16)
def _model_from_key(arm_json: str):
    return ArmSpec.model_validate(json.loads(arm_json)).model()


def model_of(arm: dict):
    """The (memoised) ArmModel of ``[arm]`` data."""
    return _model_from_key(json.dumps(arm, sort_keys=True))


def trajectory_to_data(traj) -> dict:
    """A joint trajectory as plain data (PPoly breakpoints and coefficients)."""
    return {"x": traj.breakpoints.tolist(), "c": traj.coefficients.tolist(), "name": traj.name}


def trajectory_from_data(d: dict):
    """Inverse of :func:`trajectory_to_data`."""
    from ..trajectories import JointTrajectory

    return JointTrajectory.from_coefficients(np.asarray(d["x"]), np.asarray(d["c"]), name=d.get("name", "plan"))


def gain_to_data(gain) -> dict:
    """An Eq. (13) gain as plain data: ``{"kind": "constant", Kp, Kd}`` or ``{"kind": "scheduled", t, k, ratio, n}``."""
    from ..control import ConstantGain, ScheduledGain

    if isinstance(gain, ConstantGain):
        return {"kind": "constant", "Kp": gain.Kp.tolist(), "Kd": gain.Kd.tolist()}
    if isinstance(gain, ScheduledGain):
        return {"kind": "scheduled", "t": gain.t.tolist(), "k": gain.k.tolist(), "ratio": gain.ratio, "n": gain.n,
                "sample_period": gain.sample_period}
    raise TypeError(f"no plain-data form for a gain of type {type(gain).__name__}")


def gain_from_data(d: dict):
    """Inverse of :func:`gain_to_data`."""
    from ..control import ConstantGain, ScheduledGain

    if d["kind"] == "constant":
        return ConstantGain(np.asarray(d["Kp"], float), np.asarray(d["Kd"], float))
    if d["kind"] == "scheduled":
        return ScheduledGain(np.asarray(d["t"], float), np.asarray(d["k"], float), ratio=float(d["ratio"]),
                             n=int(d["n"]), sample_period=d.get("sample_period"))
    raise ValueError(f"unknown gain kind {d['kind']!r}")


def export_record(model, source, gain) -> dict:
    """What ``flexopt export`` needs of a run, stored in its point: the joint trajectory (PPoly data), the
    :class:`~flexopt.control.reference.ReferenceFit` of u_ff (Eq. 10) and the desired tip deflections,
    and the gain (:func:`gain_to_data`).  A failure is recorded as ``{"error": ...}``, never raised."""
    from ..control.reference import fit_reference

    try:
        fit = fit_reference(source, model.tip_deflection)
        return {"trajectory": trajectory_to_data(source.trajectory), "reference": fit.to_data(),
                "gain": gain_to_data(gain)}
    except Exception as exc:  # noqa: BLE001 - the run itself stands
        return {"error": f"{type(exc).__name__}: {exc}"}


def _f(v) -> float | None:
    """Finite float or None."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if np.isfinite(x) else None


def _error(exc: BaseException) -> dict:
    return {"status": "error", "message": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def _scalar(v) -> bool:
    return isinstance(v, (bool, int, float, str, np.integer, np.floating)) and not isinstance(v, np.ndarray)


def plan_record(result) -> dict:
    """Plain data of a planner result: the shared contract, ``B`` when the plan has one, and every other
    scalar field of its class (e.g. ``n_recursions``, ``J_quintic``, ``J_recursion``, ``nfe``)."""
    from dataclasses import fields

    out: dict[str, Any] = {"solver_status": result.status, "solver_message": result.message,
                           "converged": bool(result.success), "J": _f(result.J), "J_tilde": _f(result.J_tilde),
                           "iterations": result.iterations, "solver_seconds": float(result.seconds)}
    B = getattr(result, "B", None)
    if B is not None:
        out["B"] = np.asarray(B, float).tolist()
    for f in fields(result):
        v = getattr(result, f.name)
        if f.name not in out and f.name not in ("status", "message", "seconds") and _scalar(v):
            out[f.name] = v
    for k, v in result.record().items():
        if k not in out and (v is None or _scalar(v)):
            out[k] = v
    planned = getattr(result, "planned_gain", None)
    planned = planned() if callable(planned) else None
    if planned is not None:
        out["planned_gain"] = planned  # the gains a plan was shaped for (a robust plan with designed gains)
    return out


# ============================================================================= task: plan
def plan_task(task: dict) -> dict:
    """Plan one joint trajectory (planner x t_f) and build its desired source (Eq. 10-12 for a method).

    ``task``: ``arm`` (ArmSpec data), ``theta0``, ``thetaf``, ``tf``, ``planner``
    (planner data, with its ``kind``), ``planner_module`` (optional: the module
    that registers the kind), ``rtol``, ``atol``.  Returns ``status``,
    ``trajectory`` (PPoly data), ``kind``, ``role``, ``e2``, ``J`` (Eq. 14),
    :func:`plan_record`, ``warnings`` and timings.
    """
    start = time.perf_counter()
    try:
        spec = planner_from_data(task["planner"], task.get("planner_module"))
        model = model_of(task["arm"])
        rtol, atol = float(task["rtol"]), float(task["atol"])
        limits = None
        if spec.uses_limits and task.get("limits") is not None:
            from ..control.limits import JointLimits

            limits = JointLimits(**{k: tuple(v) if isinstance(v, list) else v for k, v in task["limits"].items()})
        problem = PlanProblem(model, np.asarray(task["theta0"], float), np.asarray(task["thetaf"], float),
                              float(task["tf"]), rtol, atol, limits)
        head = {"kind": spec.kind, "role": spec.role}
        try:
            result = spec.plan(problem)
        except PlanNotApplicable as exc:  # e.g. a shaper longer than the motion at this t_f
            return {"status": "skipped", "message": str(exc), **head, "warnings": [],
                    "seconds": time.perf_counter() - start}
        if not isinstance(result, PlannerResult):
            raise TypeError(f"{type(spec).__name__}.plan must return a PlannerResult, got {type(result).__name__}")
        out: dict[str, Any] = {**head, **plan_record(result), "trajectory": trajectory_to_data(result.trajectory)}
        if not result.usable:  # never a wrong success: the trajectory of a failed plan is not flown
            out["status"] = "solver_failed" if result.status == "solver_failed" else "failed"
            out["message"] = f"planner {result.status}: {result.message}"
            out["warnings"] = [w.as_dict() for w in result.warnings]
            out["seconds"] = time.perf_counter() - start
            return to_jsonable(out)
        source = spec.desired_source(model, result.trajectory, rtol, atol)
        out.update(recursion_status=source.status, e2=_f(source.e2),
                   peak_deflection_ratio=_f(source.peak_deflection_ratio))
        warnings = list(result.warnings)
        out["status"] = "success"
        if not source.ok:
            code = RECURSION_DIVERGED if source.status == "diverged" else RECURSION_FAILED
            warnings.insert(0, WarningRecord(code, text=f"backward recursion {source.status}: {source.message}"))
            out["status"] = "diverged" if source.status == "diverged" else "failed"
        out["message"] = "; ".join(w.text for w in warnings)
        out["warnings"] = [w.as_dict() for w in warnings]
        out["seconds"] = time.perf_counter() - start
        return to_jsonable(out)
    except Exception as exc:  # noqa: BLE001 - a task never raises
        return {**_error(exc), "seconds": time.perf_counter() - start}


# ============================================================================= task: run (closed loop)
def _series(res, gain) -> dict:
    """Time series the report figures need (decimated by the simulation's output period)."""
    g = gain.sample(res.t)
    return {"t": res.t, "theta": res.theta, "theta_d": res.theta_d, "tip": res.tip, "tip_d": res.tip_d,
            "u": res.u, "Kp": g.Kp, "Kd": g.Kd}


def run_task(task: dict) -> dict:
    """One closed-loop run (planner x t_f x scenario x controller): Eq. (13) on the (perturbed) plant.

    ``task``: ``arm``, ``planner`` (planner data), ``planner_module``,
    ``trajectory`` (PPoly data), ``controller``, ``simulation`` (SimulationSpec
    data with the controller's period), ``scenario`` (ScenarioSpec data),
    ``rtol``, ``atol``, ``series`` (store time series and the export record).
    Returns ``status``, ``sim_status``, ``blowup_time``, ``metrics`` (flat
    row), ``warnings``, ``series``, ``export`` (:func:`export_record`) and
    timings.
    """
    start = time.perf_counter()
    try:
        from ..simulation import simulate

        spec = planner_from_data(task["planner"], task.get("planner_module"))
        model = model_of(task["arm"])
        traj = trajectory_from_data(task["trajectory"])
        source = spec.desired_source(model, traj, float(task["rtol"]), float(task["atol"]))
        if not source.ok:
            st = "diverged" if source.status == "diverged" else "failed"
            return {"status": st, "message": f"backward recursion {source.status}: {source.message}",
                    "sim_status": "skipped", "metrics": {}, "warnings": [], "seconds": time.perf_counter() - start}
        sim = SimulationSpec.model_validate(task["simulation"])
        opts = sim.build()
        gain = controller_from_data(task["controller"]).build_for_plan(model, source, opts.sample_period,
                                                                        task.get("planned_gain"))
        pert = ScenarioSpec.model_validate(task["scenario"]).build(sim.seed)
        res = simulate(model, source, gain, opts, pert)
        status = RUN_STATUS[res.status]
        out = {"status": status, "message": "" if status == "success" else res.message, "sim_status": res.status,
               "sim_message": res.message, "blowup_time": res.blowup_time, "metrics": res.metrics.as_row(),
               "warnings": [w.as_dict() for w in res.metrics.warnings], "seconds": time.perf_counter() - start,
               "sim_seconds": res.stats.seconds}
        if task.get("series", True):
            out["series"] = _series(res, gain)
            out["export"] = export_record(model, source, gain)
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

            pt = tf_sweep_point(model_of(task["arm"]), np.asarray(task["theta0"], float),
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
                    "warnings": plan.get("warnings", []), "seconds": time.perf_counter() - start}
        run = run_task({**task, "trajectory": plan["trajectory"], "series": False})
        plan = {k: v for k, v in plan.items() if k != "trajectory"}
        return {"status": run["status"], "message": run.get("message", ""), "plan": plan,
                "metrics": run.get("metrics", {}), "sim_status": run.get("sim_status"),
                "warnings": plan.get("warnings", []) + run.get("warnings", []),
                "seconds": time.perf_counter() - start}
    except Exception as exc:  # noqa: BLE001
        return {**_error(exc), "seconds": time.perf_counter() - start}


# ============================================================================= task: adaptation
def adapt_task(task: dict) -> dict:
    """The ``[adapt]`` loop at one t_f (:func:`flexopt.planners.adaptive.adapt`): one row per iteration.

    ``task``: ``arm``, ``theta0``, ``thetaf``, ``tf``, ``adapt`` (AdaptSpec data),
    ``planner`` (the re-planning ``optimal`` entry's data, or None), ``controller``,
    ``simulation``, ``scenario``, ``rtol``, ``atol``, ``plants`` (optional: Perturbation
    data, e.g. the ``[robustness.monte_carlo]`` plants, each adapted plan (iteration >= 1)
    also runs on; returned per iteration in ``plants``, one plant row each).
    """
    start = time.perf_counter()
    try:
        from ..planners.adaptive import adapt, optimal_replanner
        from .schema import AdaptSpec

        spec = AdaptSpec.model_validate(task["adapt"])
        model = model_of(task["arm"])
        rtol, atol = float(task["rtol"]), float(task["atol"])
        kw: dict = {"m": 5, "method": "least-squares", "target_ratio": 1e-6}
        if task.get("planner"):
            p = planner_from_data(task["planner"], task.get("planner_module"))
            target = p.target_ratio if p.target_ratio else (None if p.torque_weight > 0 else 1e-6)
            kw = {"m": p.m, "method": p.optimizer, "target_ratio": target, "maxiter": p.maxiter, **p.cost_options()}
        replan = optimal_replanner(task["theta0"], task["thetaf"], float(task["tf"]), rtol=rtol, atol=atol, **kw)
        sim = SimulationSpec.model_validate(task["simulation"])
        opts = sim.build()
        ctrl = controller_from_data(task["controller"])
        pert = ScenarioSpec.model_validate(task["scenario"]).build(sim.seed)
        from ..simulation import Perturbation

        plants = [Perturbation.from_dict(d) for d in task.get("plants") or []]
        res = adapt(model, pert, lambda m, src: ctrl.build(m, src, opts.sample_period), opts, replan,
                    iterations=spec.iterations, kinds=tuple(spec.identify), per_link=spec.per_link,
                    tip_noise=spec.strain_gauge_noise, seed=sim.seed, plants=plants, plants_from=1)
        rows = [it.as_row() for it in res.iterations]
        ok = all(r["run_status"] == "success" for r in rows)
        return to_jsonable({"status": "success" if ok else "failed",
                            "message": "" if ok else "a run of the adaptation failed", "rows": rows,
                            "plants": [list(it.plant_rows) for it in res.iterations],
                            "seconds": time.perf_counter() - start})
    except Exception as exc:  # noqa: BLE001
        return {**_error(exc), "seconds": time.perf_counter() - start}


# ============================================================================= task: robustness chunk
@lru_cache(maxsize=16)
def _robust_loop(key: str):
    """(model, ClosedLoop, source status, message) of one plan: built once per process and plan."""
    from ..simulation import ClosedLoop

    d = json.loads(key)
    spec = planner_from_data(d["planner"], d.get("planner_module"))
    model = model_of(d["arm"])
    traj = trajectory_from_data(d["trajectory"])
    source = spec.desired_source(model, traj, float(d["rtol"]), float(d["atol"]))
    sim = SimulationSpec.model_validate(d["simulation"])
    opts = sim.build()
    gain = (controller_from_data(d["controller"]).build_for_plan(model, source, opts.sample_period,
                                                                 d.get("planned_gain")) if source.ok else None)
    return model, ClosedLoop(source, gain, opts), source.status, getattr(source, "message", "")


def robustness_task(task: dict) -> dict:
    """One chunk of plants for one plan: the plan's closed loop (Eq. 13) on each plant, residuals only.

    ``task``: ``arm``, ``planner``, ``planner_module``, ``trajectory``,
    ``controller``, ``simulation`` (with the controller's period), ``rtol``,
    ``atol``, ``plants`` (:meth:`~flexopt.simulation.Perturbation.as_dict`
    data, one per plant), ``stability`` (the sampled-loop check per plant).
    The plan is prepared once per process (:class:`~flexopt.simulation.ClosedLoop`).
    Returns ``status`` ("success"; "diverged"/"failed" when the plan's
    desired source failed: every plant "skipped"), ``rows``
    (:func:`~flexopt.simulation.robustness.plant_row` per plant) and timings.
    """
    start = time.perf_counter()
    try:
        from ..simulation import Perturbation
        from ..simulation.robustness import plant_row

        key = json.dumps({k: task.get(k) for k in ("arm", "planner", "planner_module", "trajectory", "controller",
                                                    "simulation", "rtol", "atol", "planned_gain")}, sort_keys=True)
        model, loop, src_status, src_message = _robust_loop(key)
        plants = [Perturbation.from_dict(d) for d in task["plants"]]
        stability = bool(task.get("stability", True))
        rows = [plant_row(loop.summary(model, p, stability)) for p in plants]
        status, message = "success", ""
        if not loop.ok:
            status = "diverged" if src_status == "diverged" else "failed"
            message = f"desired source {src_status}: {src_message}"
        return to_jsonable({"status": status, "message": message, "rows": rows,
                            "seconds": time.perf_counter() - start})
    except Exception as exc:  # noqa: BLE001
        return {**_error(exc), "seconds": time.perf_counter() - start}


_TASKS: dict[str, Callable[[dict], dict]] = {"plan": plan_task, "run": run_task, "sweep": sweep_task,
                                             "robustness": robustness_task, "adapt": adapt_task}


def execute_task(task: dict) -> dict:
    """Dispatch a task by ``task["task"]`` ("plan", "run", "sweep", "robustness", "adapt"); never raises."""
    try:
        fn = _TASKS[task["task"]]
    except KeyError:
        return {"status": "error", "message": f"unknown task {task.get('task')!r}"}
    return fn(task)
