"""The task functions of a study: a frozen task record in, a frozen result record out, runnable in any process.

:func:`plan_task`, :func:`run_task`, :func:`sweep_task`, :func:`adapt_task` and
:func:`robustness_task` (dispatched by :func:`execute_task` on the task record's
type; the records and their plain-data form are in :mod:`flexopt.studies.records`)
re-validate the specs they carry (:mod:`flexopt.studies.specs`, the planner
registry) and call their ``build()`` / ``plan()``; the physics is in the layers
below.  A task never raises: an exception becomes a result with ``status = "error"``.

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

Each result carries ``warnings``: a tuple of :class:`~flexopt.diagnostics.WarningRecord`.

This module and every flexopt module it imports (its import closure: the specs,
the planner kinds, the records, the physics) determine the results;
:func:`flexopt.studies.jobs.code_hash` hashes that closure, not the tables,
reports or orchestration.
"""

from __future__ import annotations

import json
import time
from functools import lru_cache
from typing import Any, Callable, Mapping

import numpy as np

from ..diagnostics import RECURSION_DIVERGED, RECURSION_FAILED, WarningRecord
from ..planners.result import PlannerResult
from .planners import PlanNotApplicable, PlanProblem, planner_from_data
from .records import (AdaptRecord, AdaptTask, ChunkRecord, ChunkTask, ExportRecord, PlanRecord, PlanTask, Record, RunRecord,
                      RunTask, SweepRecord, SweepTask, error_data, finite_or_none, task_from_data, to_jsonable)
from .controllers import controller_from_data, gain_to_data
from .specs import AdaptSpec, ArmSpec, ScenarioSpec, SimulationSpec

__all__ = ["execute_task", "plan_task", "run_task", "sweep_task", "adapt_task", "robustness_task", "model_of",
           "trajectory_to_data", "trajectory_from_data", "export_record", "plan_record", "TASK_STATUSES",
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


def export_record(model, source, gain) -> ExportRecord:
    """What ``flexopt export`` needs of a run, stored in its point: the joint trajectory (PPoly data), the
    :class:`~flexopt.control.reference.ReferenceFit` of u_ff (Eq. 10) and the desired tip deflections,
    and the gain (:func:`gain_to_data`).  A failure is recorded in its ``error``, never raised."""
    from ..control.reference import fit_reference

    try:
        fit = fit_reference(source, model.tip_deflection)
        return ExportRecord(trajectory=trajectory_to_data(source.trajectory), reference=fit.to_data(),
                            gain=gain_to_data(gain))
    except Exception as exc:  # noqa: BLE001 - the run itself stands
        return ExportRecord(error=f"{type(exc).__name__}: {exc}")





def _scalar(v) -> bool:
    return isinstance(v, (bool, int, float, str, np.integer, np.floating)) and not isinstance(v, np.ndarray)


def plan_data(result) -> dict:
    """Plain data of a planner result: the shared contract, ``B`` when the plan has one, and every other
    scalar field of its class (e.g. ``n_recursions``, ``J_quintic``, ``J_recursion``, ``nfe``)."""
    from dataclasses import fields

    out: dict[str, Any] = {"solver_status": result.status, "solver_message": result.message,
                           "converged": bool(result.success), "J": finite_or_none(result.J), "J_tilde": finite_or_none(result.J_tilde),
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



def plan_record(result, **more) -> PlanRecord:
    """The :class:`~flexopt.studies.records.PlanRecord` of a planner result (:func:`plan_data`; ``more``:
    status, kind, role, ...; the status defaults to "success")."""
    return PlanRecord.from_data(to_jsonable({"status": "success", **plan_data(result), **more}))


def _planner(task):
    return planner_from_data(task.planner.data, task.planner.module)


# ============================================================================= task: plan
def plan_task(task: PlanTask) -> PlanRecord:
    """Plan one joint trajectory (planner x t_f) and build its desired source (Eq. 10-12 for a method).

    Returns the :class:`~flexopt.studies.records.PlanRecord`: ``status``, ``trajectory`` (PPoly data),
    ``kind``, ``role``, ``e2``, ``J`` (Eq. 14), the contract of :func:`plan_data`, ``warnings``, timings.
    """
    start = time.perf_counter()
    try:
        spec = _planner(task)
        setup = task.setup
        model = model_of(setup.arm)
        rtol, atol = float(setup.rtol), float(setup.atol)
        limits = None
        if spec.uses_limits and setup.limits is not None:
            from ..control.limits import JointLimits

            limits = JointLimits(**{k: tuple(v) if isinstance(v, list) else v for k, v in setup.limits.items()})
        problem = PlanProblem(model, np.asarray(setup.theta0, float), np.asarray(setup.thetaf, float),
                              float(task.tf), rtol, atol, limits)
        head = {"kind": spec.kind, "role": spec.role}
        try:
            result = spec.plan(problem)
        except PlanNotApplicable as exc:  # e.g. a shaper longer than the motion at this t_f
            return PlanRecord(status="skipped", message=str(exc), **head, seconds=time.perf_counter() - start)
        if not isinstance(result, PlannerResult):
            raise TypeError(f"{type(spec).__name__}.plan must return a PlannerResult, got {type(result).__name__}")
        out: dict[str, Any] = {**head, **plan_data(result), "trajectory": trajectory_to_data(result.trajectory)}
        if not result.usable:  # never a wrong success: the trajectory of a failed plan is not flown
            out["status"] = "solver_failed" if result.status == "solver_failed" else "failed"
            out["message"] = f"planner {result.status}: {result.message}"
            out["warnings"] = [w.as_dict() for w in result.warnings]
            out["seconds"] = time.perf_counter() - start
            return PlanRecord.from_data(to_jsonable(out))
        source = spec.desired_source(model, result.trajectory, rtol, atol)
        out.update(recursion_status=source.status, e2=finite_or_none(source.e2),
                   peak_deflection_ratio=finite_or_none(source.peak_deflection_ratio))
        warnings = list(result.warnings)
        out["status"] = "success"
        if not source.ok:
            code = RECURSION_DIVERGED if source.status == "diverged" else RECURSION_FAILED
            warnings.insert(0, WarningRecord(code, text=f"backward recursion {source.status}: {source.message}"))
            out["status"] = "diverged" if source.status == "diverged" else "failed"
        out["message"] = "; ".join(w.text for w in warnings)
        out["warnings"] = [w.as_dict() for w in warnings]
        out["seconds"] = time.perf_counter() - start
        return PlanRecord.from_data(to_jsonable(out))
    except Exception as exc:  # noqa: BLE001 - a task never raises
        return PlanRecord.from_data(error_data(exc, time.perf_counter() - start))


# ============================================================================= task: run (closed loop)
def _series(res, gain) -> dict:
    """Time series the report figures need (decimated by the simulation's output period)."""
    g = gain.sample(res.t)
    return {"t": res.t, "theta": res.theta, "theta_d": res.theta_d, "tip": res.tip, "tip_d": res.tip_d,
            "u": res.u, "Kp": g.Kp, "Kd": g.Kd}


def run_task(task: RunTask) -> RunRecord:
    """One closed-loop run (planner x t_f x scenario x controller): Eq. (13) on the (perturbed) plant.

    Returns the :class:`~flexopt.studies.records.RunRecord`: ``status``, ``sim_status``, ``blowup_time``,
    ``metrics`` (flat row), ``warnings``, ``series`` and ``export`` (:func:`export_record`, when
    ``task.series``) and timings.
    """
    start = time.perf_counter()
    try:
        from ..simulation import simulate

        spec = _planner(task)
        model = model_of(task.setup.arm)
        traj = trajectory_from_data(task.trajectory)
        source = spec.desired_source(model, traj, float(task.setup.rtol), float(task.setup.atol))
        if not source.ok:
            st = "diverged" if source.status == "diverged" else "failed"
            return RunRecord(status=st, message=f"backward recursion {source.status}: {source.message}",
                             sim_status="skipped", seconds=time.perf_counter() - start)
        sim = SimulationSpec.model_validate(task.simulation)
        opts = sim.build()
        ctrl = controller_from_data(task.controller.data, task.controller.module)
        gain = ctrl.build_law(model, source, opts, task.planned_gain)
        pert = ScenarioSpec.model_validate(task.scenario).build(sim.seed)
        res = simulate(model, source, gain, opts, pert)
        status = RUN_STATUS[res.status]
        out = {"status": status, "message": "" if status == "success" else res.message, "sim_status": res.status,
               "sim_message": res.message, "blowup_time": res.blowup_time, "metrics": res.metrics.as_row(),
               "warnings": [w.as_dict() for w in res.metrics.warnings], "seconds": time.perf_counter() - start,
               "sim_seconds": res.stats.seconds}
        if task.series:
            out["series"] = _series(res, gain)
            out["export"] = export_record(model, source, gain).to_data()
        return RunRecord.from_data(to_jsonable(out))
    except Exception as exc:  # noqa: BLE001
        return RunRecord.from_data(error_data(exc, time.perf_counter() - start))


# ============================================================================= task: sweep point
def sweep_task(task: SweepTask) -> SweepRecord:
    """One point of the t_f sweep.

    ``task.what == "e2"``: |e|^2 = |Q_d(t0)|^2 + |Q_d'(t0)|^2 of the quintic at
    this t_f (Fig. 3).  ``"closed_loop"``: plan with ``task.planner`` and run the
    closed loop (no stored time series); returns the plan and the metrics.
    """
    start = time.perf_counter()
    try:
        setup = task.setup
        if task.what == "e2":
            from ..simulation.sweep import tf_sweep_point

            pt = tf_sweep_point(model_of(setup.arm), np.asarray(setup.theta0, float),
                                np.asarray(setup.thetaf, float), float(task.tf),
                                rtol=float(setup.rtol), atol=float(setup.atol))
            ok = pt.status == "success"
            return SweepRecord.from_data(to_jsonable({
                "status": "success" if ok else pt.status, "message": "" if ok else f"backward recursion {pt.status}",
                "e2": finite_or_none(pt.e2), "recursion_status": pt.status,
                "peak_deflection_ratio": finite_or_none(pt.peak_deflection_ratio),
                "seconds": time.perf_counter() - start}))
        plan = plan_task(task.plan_task())
        if plan.status != "success":
            return SweepRecord(status=plan.status, message=plan.message, plan=plan, warnings=plan.warnings,
                               seconds=time.perf_counter() - start)
        run = run_task(RunTask(setup=setup, planner=task.planner, trajectory=plan.trajectory,
                               controller=task.controller, simulation=task.simulation, scenario=task.scenario,
                               series=False))
        return SweepRecord(status=run.status, message=run.message, plan=plan.without_trajectory(),
                           metrics=run.metrics, sim_status=run.sim_status, warnings=plan.warnings + run.warnings,
                           seconds=time.perf_counter() - start)
    except Exception as exc:  # noqa: BLE001
        return SweepRecord.from_data(error_data(exc, time.perf_counter() - start))


# ============================================================================= task: adaptation
def adapt_task(task: AdaptTask) -> AdaptRecord:
    """The ``[adapt]`` loop at one t_f (:func:`flexopt.planners.adaptive.adapt`): one row per iteration.

    ``task.planner``: the re-planning ``optimal`` entry (or None: m = 5 by least squares); ``task.plants``
    (optional: Perturbation data, e.g. the ``[robustness.monte_carlo]`` plants, each adapted plan
    (iteration >= 1) also runs on; returned per iteration in ``plants``, one plant row each).
    """
    start = time.perf_counter()
    try:
        from ..planners.adaptive import adapt, optimal_replanner
        from ..simulation import Perturbation

        setup = task.setup
        spec = AdaptSpec.model_validate(task.adapt)
        model = model_of(setup.arm)
        rtol, atol = float(setup.rtol), float(setup.atol)
        kw: dict = {"m": 5, "method": "least-squares", "target_ratio": 1e-6}
        if task.planner is not None:
            p = _planner(task)
            target = p.target_ratio if p.target_ratio else (None if p.torque_weight > 0 else 1e-6)
            kw = {"m": p.m, "method": p.optimizer, "target_ratio": target, "maxiter": p.maxiter, **p.cost_options()}
        replan = optimal_replanner(setup.theta0, setup.thetaf, float(task.tf), rtol=rtol, atol=atol, **kw)
        sim = SimulationSpec.model_validate(task.simulation)
        opts = sim.build()
        ctrl = controller_from_data(task.controller.data, task.controller.module)
        pert = ScenarioSpec.model_validate(task.scenario).build(sim.seed)
        plants = [Perturbation.from_dict(d) for d in task.plants or []]
        res = adapt(model, pert, lambda m, src: ctrl.build_law(m, src, opts), opts, replan,
                    iterations=spec.iterations, kinds=tuple(spec.identify), per_link=spec.per_link,
                    tip_noise=spec.strain_gauge_noise, seed=sim.seed, plants=plants, plants_from=1)
        rows = [it.as_row() for it in res.iterations]
        ok = all(r["run_status"] == "success" for r in rows)
        return AdaptRecord.from_data(to_jsonable({
            "status": "success" if ok else "failed", "message": "" if ok else "a run of the adaptation failed",
            "rows": rows, "plants": [list(it.plant_rows) for it in res.iterations],
            "seconds": time.perf_counter() - start}))
    except Exception as exc:  # noqa: BLE001
        return AdaptRecord.from_data(error_data(exc, time.perf_counter() - start))


# ============================================================================= task: robustness chunk
@lru_cache(maxsize=16)
def _robust_loop(key: str):
    """(model, ClosedLoop, source status, message) of one plan: built once per process and plan."""
    from ..simulation import ClosedLoop

    d = json.loads(key)
    spec = planner_from_data(d["planner"], d["planner_module"])
    model = model_of(d["arm"])
    traj = trajectory_from_data(d["trajectory"])
    source = spec.desired_source(model, traj, float(d["rtol"]), float(d["atol"]))
    sim = SimulationSpec.model_validate(d["simulation"])
    opts = sim.build()
    gain = (controller_from_data(d["controller"], d["controller_module"]).build_law(model, source, opts,
                                                                                    d["planned_gain"])
            if source.ok else None)
    return model, ClosedLoop(source, gain, opts), source.status, getattr(source, "message", "")


def robustness_task(task: ChunkTask) -> ChunkRecord:
    """One chunk of plants for one plan: the plan's closed loop (Eq. 13) on each plant, residuals only.

    ``task.plants``: :meth:`~flexopt.simulation.Perturbation.as_dict` data, one per plant;
    ``task.stability``: the sampled-loop check per plant.  The plan is prepared once per process
    (:class:`~flexopt.simulation.ClosedLoop`).  Returns ``status`` ("success"; "diverged"/"failed" when
    the plan's desired source failed: every plant "skipped"), ``rows``
    (:func:`~flexopt.simulation.robustness.plant_row` per plant) and timings.
    """
    start = time.perf_counter()
    try:
        from ..simulation import Perturbation
        from ..simulation.robustness import plant_row

        s = task.setup
        key = json.dumps({"arm": s.arm, "planner": task.planner.data, "planner_module": task.planner.module,
                          "trajectory": task.trajectory, "controller": task.controller.data,
                          "controller_module": task.controller.module,
                          "simulation": task.simulation, "rtol": s.rtol, "atol": s.atol,
                          "planned_gain": task.planned_gain}, sort_keys=True)
        model, loop, src_status, src_message = _robust_loop(key)
        plants = [Perturbation.from_dict(d) for d in task.plants]
        rows = [plant_row(loop.summary(model, p, bool(task.stability))) for p in plants]
        status, message = "success", ""
        if not loop.ok:
            status = "diverged" if src_status == "diverged" else "failed"
            message = f"desired source {src_status}: {src_message}"
        return ChunkRecord.from_data(to_jsonable({"status": status, "message": message, "rows": rows,
                                                  "seconds": time.perf_counter() - start}))
    except Exception as exc:  # noqa: BLE001
        return ChunkRecord.from_data(error_data(exc, time.perf_counter() - start))


_TASKS: dict[type, Callable[[Any], Record]] = {PlanTask: plan_task, RunTask: run_task, SweepTask: sweep_task,
                                               ChunkTask: robustness_task, AdaptTask: adapt_task}


def execute_task(task) -> Record:
    """Run a task record (or its plain data, ``{"task": "plan", ...}``) by its type; never raises."""
    try:
        if isinstance(task, Mapping):
            task = task_from_data(task)
        fn = _TASKS[type(task)]
    except (KeyError, TypeError) as exc:
        return Record(status="error", message=f"unknown task {task!r:.200}: {type(exc).__name__}: {exc}")
    return fn(task)
