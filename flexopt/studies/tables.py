"""The tidy result tables of a study, built from the stored points (presentation: not part of the cache key).

======================  ===========================================================
``summary.csv``         one row per closed-loop run (planner x t_f x scenario x
                        controller): labels (``kind``, ``role``), plan and run
                        statuses, J, the metrics, ``warning_codes`` and ``warnings``,
                        ``point_key`` (the run's stored point, read by the export)
``timeseries.parquet``  long format: run, planner, ..., t, variable, index, value (Parquet)
``plans.csv``           planned joint trajectories (long format), ``role`` included
``sweep.csv``           the Fig. 3 |e|^2 curve and the sweep's closed-loop points
``crosschecks.csv``     collocation against its ``cross_check`` partner: J, J~,
                        the B difference, the trajectory difference
``mintime.csv``         one row per minimum-time plan: t_f,min, status, the
                        binding constraint, the fine-grid check, the mesh
``adapt.csv``           one row per [adapt] t_f x iteration: residual, identified
                        values with their 95 % intervals, the truth; ``mc_*``: the
                        iteration's plan on the Monte Carlo plants
``remedies.csv``        one row per t_f x remedy (every planner x controller, the
                        plans adapted after 1, 2, ... runs): residual tip on the
                        nominal plant, the disturbed plant, the Monte Carlo p90,
                        peak torque and its ratio to the method's, reason codes
                        of the missing values (:func:`remedies_table`)
======================  ===========================================================

Each function takes the runner's jobs (:class:`~flexopt.studies.jobs.Job`: ``name``,
``labels`` and ``result``, the typed record of the stored point, :mod:`flexopt.studies.records`)
and returns a DataFrame.  t_f is ``tf`` in the records and the labels; the CSV columns call it
``tf_s`` (adapt.csv: ``tf``), the one rename at the CSV boundary; ``motion_tf_s`` is another quantity
(the plan's own duration: t_f,min for a minimum-time plan).  Warnings are the
points' :class:`~flexopt.diagnostics.WarningRecord` lists: the codes go to
``warning_codes``, the sentences to ``warnings``; their values are the metric
columns (``peak_deflection_ratio_*``, ``sampled_spectral_radius``,
``zoh_gain_ratio``, ``blowup_time_s``, ...).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pandas as pd

from ..diagnostics import join_codes, join_text, split_codes
from .records import AdaptRecord, PlanRecord, RunRecord, SweepRecord, as_float
from .results import ADAPT, CROSSCHECKS, MINTIME, PLANS, SUMMARY, SWEEP, TIMESERIES, TIMESERIES_CSV
from .tasks import trajectory_from_data

__all__ = ["summary_table", "timeseries_table", "plans_table", "sweep_table", "crosscheck_table", "min_time_table", "adapt_table",
           "remedies_table", "RemediesSetup", "REMEDY_COLUMNS", "REMEDY_REASONS", "TableInputs", "ResultTable",
           "RESULT_TABLES", "register_table",
           "PLAN_SAMPLES", "CROSSCHECK_SAMPLES"]

PLAN_SAMPLES = 201  # samples of each planned trajectory in plans.csv
CROSSCHECK_SAMPLES = 601  # grid of the trajectory difference in crosschecks.csv


_NO_RUN = RunRecord(status=None)
_NO_PLAN = PlanRecord(status=None)
_NO_SWEEP = SweepRecord(status=None)
_NO_ADAPT = AdaptRecord(status=None)


def summary_table(runs: list) -> pd.DataFrame:
    """One row per closed-loop run (see the module docstring)."""
    rows = []
    for j in runs:
        r, plan, lb = j.result or _NO_RUN, j.plan.result or _NO_PLAN, j.labels
        row = {
            "run": j.name, "planner": lb.planner, "kind": lb.kind, "role": lb.role,
            "scenario": lb.scenario, "controller": lb.controller, "controller_kind": lb.controller_kind,
            "sample_period_s": lb.sample_period, "loop": lb.loop, "tf_s": lb.tf, "status": r.status,
            "sim_status": r.sim_status or "", "blowup_time_s": r.blowup_time,
            "plan_status": plan.status, "solver_status": plan.solver_status or "",
            "J": plan.J, "J_tilde": plan.J_tilde, "J_recursion": plan.fact("J_recursion"),
            "J_quintic": plan.fact("J_quintic"), "plan_e2": plan.e2, "iterations": plan.iterations,
            "n_recursions": plan.fact("n_recursions"), "plan_seconds": plan.seconds, "run_seconds": r.seconds,
            "point_key": j.key or None,
        }
        metrics = dict(r.metrics)
        row["motion_tf_s"] = metrics.pop("tf_s", None)  # the plan's own duration (t_f,min for a min_time plan)
        for key in ("warnings", "warning_codes"):
            metrics.pop(key, None)
        row.update(metrics)
        records = list(r.warnings + plan.warnings)
        texts = [join_text(records)] + [m for m in (r.message if r.status != "success" else None,) if m]
        row["warning_codes"] = join_codes(records)
        row["warnings"] = "; ".join(dict.fromkeys(t for part in texts for t in part.split("; ") if t))
        rows.append(row)
    return pd.DataFrame(rows)


_SERIES = ("theta", "theta_d", "tip", "tip_d", "u", "Kp", "Kd")
_TS_COLUMNS = ["run", "planner", "kind", "role", "scenario", "controller", "tf_s", "t", "variable", "index", "value"]


def timeseries_table(runs: list) -> pd.DataFrame:
    """Long-format time series of every run that stored them."""
    parts = []
    for j in runs:
        s = None if j.result is None else j.result.series
        if not s:
            continue
        t = np.asarray(s["t"], float)
        for var in _SERIES:
            a = np.asarray(s[var] if var in s else [], float)
            if a.size == 0:
                continue
            a = a.reshape(t.size, -1)
            k, m = a.shape
            lb = j.labels
            parts.append(pd.DataFrame({
                "run": j.name, "planner": lb.planner, "kind": lb.kind, "role": lb.role,
                "scenario": lb.scenario, "controller": lb.controller, "tf_s": lb.tf, "t": np.repeat(t, m),
                "variable": var, "index": np.tile(np.arange(1, m + 1), k), "value": a.reshape(-1),
            }))
    if not parts:
        return pd.DataFrame(columns=_TS_COLUMNS)
    return pd.concat(parts, ignore_index=True)


_PLAN_COLUMNS = ["planner", "kind", "role", "m", "variant", "tf_s", "status", "J", "J_tilde", "e2", "t", "joint",
                 "theta", "dtheta", "ddtheta"]


def plans_table(plans: list) -> pd.DataFrame:
    """Every successfully planned joint trajectory, sampled at :data:`PLAN_SAMPLES` times (long format)."""
    parts = []
    for j in plans:
        r, lb = j.result or _NO_PLAN, j.labels
        if r.status != "success" or r.trajectory is None:
            continue
        traj = trajectory_from_data(r.trajectory)
        t = np.linspace(traj.t0, traj.tf, PLAN_SAMPLES)
        s = traj.evaluate(t)
        n = traj.n
        parts.append(pd.DataFrame({
            "planner": lb.planner, "kind": lb.kind, "role": lb.role, "m": lb.m,
            "variant": lb.variant, "tf_s": lb.tf, "status": r.solver_status, "J": r.J,
            "J_tilde": r.J_tilde, "e2": r.e2, "t": np.repeat(t, n), "joint": np.tile(np.arange(1, n + 1), t.size),
            "theta": s.theta.reshape(-1), "dtheta": s.dtheta.reshape(-1), "ddtheta": s.ddtheta.reshape(-1),
        }))
    if not parts:
        return pd.DataFrame(columns=_PLAN_COLUMNS)
    return pd.concat(parts, ignore_index=True)


_MT_COLUMNS = ["planner", "method", "tf_s", "status", "verified", "tf_min_s", "tf_min_lower_bound_s", "n_starts",
               "start_spread", "starts", "tf_infeasible_s", "binding_constraint",
               "binding_activity", "binding_multiplier", "constraints_satisfied", "worst_violation", "J", "mesh",
               "iterations", "warning_codes", "plan_seconds"]


def min_time_table(plans: list) -> pd.DataFrame:
    """One row per plan with a ``tf_min`` (the ``min_time`` planners): the t_f,min table of the report.

    ``tf_s`` is the entry's t_f (the warm start, or the top of the bisection bracket), ``tf_min_s`` the result;
    ``tf_min_lower_bound_s`` the free-trajectory bound (collocation: no rest-to-rest motion within the limits
    was found at that t_f, just below t_f,min; NaN when none was established); ``n_starts``, ``starts``,
    ``start_spread`` the multi-start (every start's t_f and status; the relative spread of the verified ones);
    ``tf_infeasible_s`` the largest t_f found infeasible (bisection); ``activity_<kind>_<i>`` (1 = on the
    limit) and ``peak_<kind>_<i>`` come from the fine-grid check.
    """
    rows = []
    for j in plans:
        r, lb = j.result or _NO_PLAN, j.labels
        f = r.fact
        if f("tf_min") is None and lb.kind != "min_time":
            continue
        row = {"planner": lb.planner, "method": f("method"), "tf_s": lb.tf,
               "status": r.solver_status or r.status, "verified": f("verified"), "tf_min_s": f("tf_min"),
               "tf_min_lower_bound_s": f("tf_min_lower_bound"), "n_starts": f("n_starts"),
               "start_spread": f("start_spread"), "starts": f("starts"), "tf_infeasible_s": f("tf_infeasible"), "binding_constraint": f("binding_constraint"),
               "binding_activity": f("binding_activity"), "binding_multiplier": f("binding_multiplier"),
               "constraints_satisfied": f("constraints_satisfied"), "worst_violation": f("worst_violation"),
               "J": r.J, "mesh": f("mesh"), "iterations": r.iterations,
               "warning_codes": join_codes(r.warnings), "plan_seconds": r.seconds}
        row.update({k: v for k, v in r.facts.items() if k.startswith(("activity_", "peak_"))})
        rows.append(row)
    if not rows:
        return pd.DataFrame(columns=_MT_COLUMNS)
    return pd.DataFrame(rows)


_XC_COLUMNS = ["planner", "partner", "kind", "partner_kind", "tf_s", "m", "status", "partner_status", "J", "partner_J",
               "J_tilde", "partner_J_tilde", "J_recursion", "J_tilde_recursion", "J_tilde_rel_diff", "B_max_abs_diff",
               "B_rel_diff", "beta_rel_diff", "theta_max_abs_diff_rad", "plan_seconds", "partner_plan_seconds"]


#: the robust pair's columns (kind = "robust_collocation" against kind = "robust"), present when a row has them
_XC_ROBUST = ["J_robust", "partner_J_robust", "J_robust_shooting", "J_robust_gap"]


def crosscheck_table(plans: list) -> pd.DataFrame:
    """One row per (planner with ``cross_check``, common t_f): the two plans of the same Eq. (15) problem side by side.

    ``B_rel_diff`` = max |B - B_partner| / max |B_partner|; ``beta_rel_diff`` is the
    same in the acceleration-orthonormal coordinates the optimisers search
    (:func:`~flexopt.planners.shooting.search_basis`, where the raw powers'
    near-collinearity does not inflate it); ``theta_max_abs_diff_rad`` is
    max over t and joints of |Theta(t) - Theta_partner(t)|.  For the robust pair
    (``kind = "robust_collocation"``) also ``J_robust`` (the collocation's ensemble
    objective), ``partner_J_robust`` (the shooting planner's), ``J_robust_shooting``
    (the collocation's B by the shooting objective, continuous control) and their
    relative gap.
    """
    from ..planners.shooting import search_basis
    from ..trajectories import PolynomialFamily

    main = {(j.labels.planner, j.labels.tf): j for j in plans if not j.labels.variant}
    rows = []
    for (name, tf), j in main.items():
        partner_name = j.labels.cross_check
        if partner_name is None or (partner_name, tf) not in main:
            continue
        partner = main[(partner_name, tf)]
        a, b = j.result or _NO_PLAN, partner.result or _NO_PLAN
        row = {"planner": name, "partner": partner_name, "kind": j.labels.kind,
               "partner_kind": partner.labels.kind, "tf_s": tf, "m": j.labels.m,
               "status": a.solver_status or a.status, "partner_status": b.solver_status or b.status,
               "J": a.J, "partner_J": b.J, "J_tilde": a.J_tilde, "partner_J_tilde": b.J_tilde,
               "J_recursion": a.fact("J_recursion"), "J_tilde_recursion": a.fact("J_tilde_recursion"),
               "plan_seconds": a.seconds, "partner_plan_seconds": b.seconds}
        if a.fact("J_robust") is not None:
            row.update(J_robust=a.fact("J_robust"), partner_J_robust=b.fact("J_robust"),
                       J_robust_shooting=a.fact("J_robust_shooting"), J_robust_gap=a.fact("gap"))
        if a.J_tilde is not None and b.J_tilde:
            row["J_tilde_rel_diff"] = abs(a.J_tilde - b.J_tilde) / abs(b.J_tilde)
        if a.B is not None and b.B is not None:
            Ba, Bb = np.asarray(a.B, float), np.asarray(b.B, float)
            row["B_max_abs_diff"] = float(np.max(np.abs(Ba - Bb)))
            row["B_rel_diff"] = row["B_max_abs_diff"] / max(float(np.max(np.abs(Bb))), 1e-300)
            ta = trajectory_from_data(a.trajectory)
            fam = PolynomialFamily(ta(ta.t0), ta(ta.tf), tf, Ba.shape[1])
            C = search_basis(fam)
            ba, bb = (np.linalg.solve(C.T, B.T).T for B in (Ba, Bb))
            row["beta_rel_diff"] = float(np.max(np.abs(ba - bb)) / max(float(np.max(np.abs(bb))), 1e-300))
        if a.trajectory is not None and b.trajectory is not None:
            ta, tb = trajectory_from_data(a.trajectory), trajectory_from_data(b.trajectory)
            t = np.linspace(ta.t0, ta.tf, CROSSCHECK_SAMPLES)
            row["theta_max_abs_diff_rad"] = float(np.max(np.abs(ta(t) - tb(t))))
        rows.append(row)
    extra = [c for c in _XC_ROBUST if any(c in r for r in rows)]
    return pd.DataFrame(rows, columns=_XC_COLUMNS + extra)


def sweep_table(jobs: list, envelope: list | None) -> pd.DataFrame:
    """One row per (t_f, series): the |e|^2 points with their upper ``envelope`` (the sweep criterion's),
    then the sweep planners' closed-loop points, in the study's order."""
    e2_jobs = sorted((j for j in jobs if j.labels.series == "e2"), key=lambda j: j.labels.tf)
    env = np.asarray(envelope or [np.nan] * len(e2_jobs), float)
    rows = []
    for j, v in zip(e2_jobs, env):
        r = j.result or _NO_SWEEP
        rows.append({"series": "e2", "kind": "recursion", "tf_s": j.labels.tf, "status": r.status,
                     "e2": r.e2, "e2_envelope": None if not np.isfinite(v) else float(v),
                     "peak_deflection_ratio_desired": r.peak_deflection_ratio, "seconds": r.seconds,
                     "message": r.message or ""})
    order = {name: i for i, name in enumerate(dict.fromkeys(j.labels.series for j in jobs))}  # the study's order
    planner_jobs = (j for j in jobs if j.labels.series != "e2")
    for j in sorted(planner_jobs, key=lambda j: (order[j.labels.series], j.labels.tf)):
        r, lb = j.result or _NO_SWEEP, j.labels
        plan = r.plan or _NO_PLAN
        m = dict(r.metrics)
        for key in ("tf_s", "warnings", "warning_codes"):
            m.pop(key, None)
        rows.append({"series": lb.series, "kind": lb.kind, "role": lb.role, "tf_s": lb.tf,
                     "status": r.status, "e2": plan.e2, "J": plan.J, "scenario": lb.scenario,
                     "controller": lb.controller, **m,
                     "warning_codes": join_codes(r.warnings), "warnings": join_text(r.warnings),
                     "seconds": r.seconds, "message": r.message or ""})
    return pd.DataFrame(rows)


def sweep_curve(jobs: list) -> tuple[np.ndarray, np.ndarray]:
    """(t_f, |e|^2) of the sweep's e2 points, sorted by t_f (NaN where the recursion failed)."""
    e2_jobs = sorted((j for j in jobs if j.labels.series == "e2"), key=lambda j: j.labels.tf)
    tf = np.array([j.labels.tf for j in e2_jobs], float)
    e2 = np.array([np.nan if j.result is None or j.result.e2 is None else j.result.e2 for j in e2_jobs], float)
    return tf, e2


def _mc_statistics(rows: list) -> dict:
    """``mc_*`` columns of one plan's runs on the Monte Carlo plants: the robustness part's own statistics
    (:meth:`~flexopt.simulation.robustness.MonteCarloResult.statistics`: failed plants at +inf, inverted CDF)."""
    from ..simulation.robustness import MonteCarloResult, PlantRuns

    if not rows:
        return {}
    res = MonteCarloResult(runs=PlantRuns.from_rows(rows), draws=pd.DataFrame({"plant": range(len(rows))}))
    st = res.statistics()
    return {"mc_plants": res.n_plants, "mc_failed": res.n_failed,
            **{f"mc_{q}_mm": 1e3 * st[q] for q in ("median", "p90", "p99", "max")}}


def adapt_table(jobs) -> pd.DataFrame:
    """adapt.csv: one row per (t_f, iteration): residuals, identified values, CI, truth; ``mc_*``: the
    iteration's plan (adapted on the ``[adapt]`` scenario) run on the ``[robustness.monte_carlo]`` plants."""
    rows = []
    for j in jobs:
        res = j.result or _NO_ADAPT
        base = {"tf": j.labels.tf, "scenario": j.labels.scenario, "controller": j.labels.controller,
                "status": res.status, "message": res.message}
        plants = res.plants
        for k, r in enumerate(res.rows or [{}]):
            rows.append({**base, **r, **_mc_statistics(plants[k] if k < len(plants) else [])})
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- the table registry
@dataclass(frozen=True)
class TableInputs:
    """What the result tables of the runs and the sweep are built from: the (finished) jobs of each group
    (``adapt``: None when the study has no ``[adapt]``) and the sweep criterion's envelope."""

    plans: list
    runs: list
    sweep: list
    adapt: list | None = None
    envelope: list | None = None


@dataclass(frozen=True)
class ResultTable:
    """A result file of a part: ``build(TableInputs)`` gives its DataFrame (None: not written this time),
    written as ``fmt`` (csv or parquet); ``replaces``: older files it supersedes (removed when it is written)."""

    file: str
    part: str
    build: Callable[[TableInputs], pd.DataFrame | None]
    fmt: str = "csv"
    replaces: tuple[str, ...] = ()


RESULT_TABLES: dict[str, ResultTable] = {}
"""The result tables of the runs and the sweep parts, in writing order (the runner iterates it)."""


def register_table(file: str, part: str, *, fmt: str = "csv", replaces: tuple[str, ...] = ()) -> Callable:
    """Decorator: register ``fn(TableInputs) -> DataFrame | None`` as the builder of result file ``file``."""
    if fmt not in ("csv", "parquet"):
        raise ValueError(f"fmt must be csv or parquet, got {fmt!r}")

    def deco(fn):
        RESULT_TABLES[file] = ResultTable(file, part, fn, fmt, tuple(replaces))
        return fn

    return deco


@register_table(SUMMARY, "runs")
def _summary(t: TableInputs) -> pd.DataFrame:
    return summary_table(t.runs)


@register_table(TIMESERIES, "runs", fmt="parquet", replaces=(TIMESERIES_CSV,))
def _timeseries(t: TableInputs) -> pd.DataFrame:
    return timeseries_table(t.runs)


@register_table(PLANS, "runs")
def _plans(t: TableInputs) -> pd.DataFrame:
    return plans_table(t.plans)


@register_table(CROSSCHECKS, "runs")
def _crosschecks(t: TableInputs) -> pd.DataFrame:
    return crosscheck_table(t.plans)


@register_table(MINTIME, "runs")
def _mintime(t: TableInputs) -> pd.DataFrame | None:
    df = min_time_table(t.plans)
    return None if df.empty else df


@register_table(ADAPT, "runs")
def _adapt(t: TableInputs) -> pd.DataFrame | None:
    return None if t.adapt is None else adapt_table(t.adapt)


@register_table(SWEEP, "sweep")
def _sweep(t: TableInputs) -> pd.DataFrame:
    return sweep_table(t.sweep, t.envelope)


# ----------------------------------------------------------------------------- remedies.csv
REMEDY_COLUMNS = ["tf_s", "remedy", "source", "planner", "kind", "role", "iteration", "controller", "loop",
                  "nominal_residual_mm", "disturbed_residual_mm", "mc_p90_mm", "mc_median_mm", "mc_max_mm",
                  "mc_plants", "mc_failed", "peak_u_Nm", "peak_u_ratio", "nominal_status", "disturbed_status",
                  "warning_codes", "missing"]
"""The columns of ``remedies.csv`` (:func:`remedies_table`)."""

REMEDY_REASONS = {
    "no_nominal_scenario": "the study has no nominal-plant scenario",
    "no_disturbed_scenario": "the study has no scenario that changes the plant's parameters",
    "no_nominal_run": "no run of this plan on the nominal plant with this controller",
    "no_disturbed_run": "no run of this plan on the disturbed plant with this controller",
    "nominal_not_success": "the nominal-plant run did not succeed (status in nominal_status)",
    "disturbed_not_success": "the disturbed-plant run did not succeed (status in disturbed_status)",
    "no_robustness": "no robustness results (no [robustness] section, or its part has not run)",
    "no_monte_carlo": "no [robustness.monte_carlo] results",
    "mc_not_selected": "this planner or t_f is not in the Monte Carlo's selection",
    "mc_other_controller": "the Monte Carlo ran with another controller ([robustness] controller)",
    "mc_plan_failed": "the plan failed in the robustness part",
    "mc_not_run": "the adapted plan was not run on the Monte Carlo plants (no Monte Carlo at this t_f)",
    "adapt_failed": "a run of the adaptation failed (status in disturbed_status)",
    "no_method_run": "no nominal-plant run of the method to compare the torque with",
}
"""The reason codes of ``remedies.csv``'s ``missing`` column (space separated, like ``warning_codes``): why a value is NaN or not usable."""


_num = as_float


@dataclass(frozen=True)
class RemediesSetup:
    """What :func:`remedies_table` needs of the study (:func:`flexopt.studies.phases.remedies_setup`).

    ``planners``: (name, kind, role) in the study's order; ``tfs``: name -> its t_f; ``controllers``:
    name -> the controllers that run it on the nominal or the disturbed plant; ``method``: the planner
    the torque ratio compares with; ``nominal``/``disturbed``: scenario names (None: the study has
    none); ``monte_carlo``: the study declares ``[robustness.monte_carlo]``; ``adapt_controller``.
    """

    planners: tuple
    tfs: dict
    controllers: dict
    method: str | None = None
    nominal: str | None = None
    disturbed: str | None = None
    monte_carlo: bool = False
    adapt_controller: str | None = None


#: the columns remedies_table reads of each table (a column a table lacks reads as None)
_SUMMARY_READ = ("status", "residual_peak_m", "warning_codes", "loop")
_ADAPT_READ = ("status", "run_status", "controller", "residual_mm", "nominal_residual_mm", "mc_plants", "mc_p90_mm",
               "mc_median_mm", "mc_max_mm", "mc_failed")
_ROBUSTNESS_READ = ("n_plants", "n_failed", "p90_mm", "median_mm", "max_mm")


def _reading(df: pd.DataFrame | None, columns) -> pd.DataFrame:
    """A copy of ``df`` (or an empty frame) with every column of ``columns`` (None where it has none)."""
    df = pd.DataFrame() if df is None else df.copy()
    for c in columns:
        if c not in df.columns:
            df[c] = None
    return df


def _peak_u(rec: dict, prefix: str, suffix: str = "") -> np.ndarray:
    out, k = [], 1
    while f"{prefix}{k}{suffix}" in rec:
        out.append(_num(rec[f"{prefix}{k}{suffix}"]))
        k += 1
    return np.asarray(out, float)


def _run_row(summary: pd.DataFrame, planner: str, tf: float, scenario: str | None, controller: str):
    if scenario is None or summary.empty:
        return None
    g = summary[(summary["planner"] == planner) & (summary["scenario"] == scenario)
                & (summary["controller"] == controller) & np.isclose(summary["tf_s"].astype(float), tf)]
    return None if g.empty else g.iloc[0].to_dict()


def _residual_mm(rec) -> float:
    if rec is None:
        return float("nan")
    v = _num(rec["residual_peak_m"])
    if not np.isfinite(v):
        tips = _peak_u(rec, "residual_peak_tip", "_m")
        v = float(np.max(tips)) if tips.size and np.all(np.isfinite(tips)) else float("nan")
    return 1e3 * v


def _mc_row(robustness: pd.DataFrame, planner: str, tf: float, controller: str) -> tuple[dict, list[str]]:
    if robustness.empty or "analysis" not in robustness.columns:
        return {}, ["no_robustness"]
    mc = robustness[robustness["analysis"] == "monte_carlo"]
    if mc.empty:
        return {}, ["no_monte_carlo"]
    g = mc[(mc["planner"] == planner) & np.isclose(mc["tf_s"].astype(float), tf)]
    if g.empty:
        return {}, ["mc_not_selected"]
    r = g.iloc[0].to_dict()
    if not np.isfinite(_num(r["n_plants"])):
        return {}, ["mc_plan_failed"]
    if "controller" in r and str(r["controller"]) != str(controller):
        return {}, ["mc_other_controller"]
    return {"mc_p90_mm": _num(r["p90_mm"]), "mc_median_mm": _num(r["median_mm"]),
            "mc_max_mm": _num(r["max_mm"]), "mc_plants": _num(r["n_plants"]), "mc_failed": _num(r["n_failed"])}, []


def remedies_table(summary: pd.DataFrame | None, adapt: pd.DataFrame | None, robustness: pd.DataFrame | None,
                   setup: RemediesSetup) -> pd.DataFrame:
    """``remedies.csv``: the residual tip of every remedy on the nominal plant, the disturbed plant and the
    Monte Carlo plants (p90), per t_f (the issue-11 table).

    Rows, per t_f: every planner of the study x every controller of its runs (``source = "planner"``: the
    method, the robust plan, the baselines; nominal and disturbed residuals from ``summary.csv``, the
    Monte Carlo from ``robustness.csv``), then the plans adapted after 1, 2, ... runs (``source = "adapt"``,
    ``remedy = "adapted-<k>"``: re-planned on the model identified on the disturbed plant, then run on the
    disturbed plant, on the nominal plant and on the Monte Carlo plants; from ``adapt.csv``).

    ``peak_u_Nm``: the largest peak |u_i| on the nominal plant; ``peak_u_ratio``: the largest per-joint ratio
    of the peak |u_i| to the method's (``setup["method"]``, same t_f and controller, nominal plant).
    A value that cannot be given is NaN and ``missing`` names why (:data:`REMEDY_REASONS`); no row is dropped.

    ``setup``: :class:`RemediesSetup`.  A missing table (None) reads as an empty one.
    """
    summary = _reading(summary, _SUMMARY_READ)
    adapt = _reading(adapt, _ADAPT_READ)
    robustness = _reading(robustness, _ROBUSTNESS_READ)
    nominal_sc, disturbed_sc, method = setup.nominal, setup.disturbed, setup.method
    rows: list[dict] = []
    all_tfs = sorted({float(t) for ts in setup.tfs.values() for t in ts}
                     | ({float(t) for t in adapt["tf"]} if "tf" in adapt.columns else set()), reverse=True)
    for tf in all_tfs:
        for name, kind, role in setup.planners:
            if not any(abs(tf - float(t)) <= 1e-9 for t in setup.tfs[name]):
                continue
            for ctrl in setup.controllers[name]:
                missing: list[str] = []
                nom = _run_row(summary, name, tf, nominal_sc, ctrl)
                dist = _run_row(summary, name, tf, disturbed_sc, ctrl)
                for what, sc, rec in (("nominal", nominal_sc, nom), ("disturbed", disturbed_sc, dist)):
                    if sc is None:
                        missing.append(f"no_{what}_scenario")
                    elif rec is None:
                        missing.append(f"no_{what}_run")
                    elif rec["status"] != "success":
                        missing.append(f"{what}_not_success")
                mc, why = _mc_row(robustness, name, tf, ctrl)
                records = [r for r in (nom, dist) if r is not None]
                codes = " ".join(dict.fromkeys(c for r in records for c in split_codes(r["warning_codes"])))
                rows.append({"tf_s": tf, "remedy": name, "source": "planner", "planner": name, "kind": kind,
                             "role": role, "iteration": float("nan"), "controller": ctrl,
                             "loop": records[0]["loop"] if records else None,
                             "nominal_residual_mm": _residual_mm(nom), "disturbed_residual_mm": _residual_mm(dist),
                             **mc, "_peak_u": _peak_u(nom, "peak_u", "_Nm") if nom else np.zeros(0),
                             "nominal_status": nom["status"] if nom else None,
                             "disturbed_status": dist["status"] if dist else None,
                             "warning_codes": codes, "missing": missing + why})
        if "tf" in adapt.columns and "iteration" in adapt.columns:
            g = adapt[np.isclose(adapt["tf"].astype(float), tf) & (adapt["iteration"].astype(float) >= 1)]
            for rec in g.sort_values("iteration").to_dict("records"):
                k = int(rec["iteration"])
                missing = []
                ok = rec["status"] == "success" and rec["run_status"] == "success"
                if not ok:
                    missing.append("adapt_failed")
                if not np.isfinite(_num(rec["mc_plants"])):
                    missing.append("mc_not_run" if setup.monte_carlo else "no_monte_carlo")
                rows.append({"tf_s": tf, "remedy": f"adapted-{k}", "source": "adapt", "planner": method,
                             "kind": "adapted", "role": "method", "iteration": k,
                             "controller": rec["controller"], "loop": None,
                             "nominal_residual_mm": _num(rec["nominal_residual_mm"]),
                             "disturbed_residual_mm": _num(rec["residual_mm"]),
                             "mc_p90_mm": _num(rec["mc_p90_mm"]), "mc_median_mm": _num(rec["mc_median_mm"]),
                             "mc_max_mm": _num(rec["mc_max_mm"]), "mc_plants": _num(rec["mc_plants"]),
                             "mc_failed": _num(rec["mc_failed"]),
                             "_peak_u": _peak_u(rec, "nominal_peak_u"),
                             "nominal_status": "success" if np.isfinite(_num(rec["nominal_residual_mm"]))
                             else None, "disturbed_status": rec["run_status"] or rec["status"],
                             "warning_codes": "", "missing": missing})
    # the method's nominal peak torques per (t_f, controller): the reference of peak_u_ratio
    ref = {(r["tf_s"], r["controller"]): r["_peak_u"] for r in rows
           if r["source"] == "planner" and r["remedy"] == method and r["_peak_u"].size}
    for r in rows:
        u = r.pop("_peak_u")
        r["peak_u_Nm"] = float(np.max(u)) if u.size and np.all(np.isfinite(u)) else float("nan")
        m = ref[(r["tf_s"], r["controller"])] if (r["tf_s"], r["controller"]) in ref else None
        if m is not None and u.size == m.size and np.all(m > 0):
            r["peak_u_ratio"] = float(np.max(u / m))
        else:
            r["peak_u_ratio"] = float("nan")
            if m is None:  # (no torque of the row's own: its no_nominal_run says so)
                r["missing"].append("no_method_run")
        r["missing"] = " ".join(dict.fromkeys(r["missing"]))
    return pd.DataFrame(rows, columns=REMEDY_COLUMNS)
