"""What each column of the result files means, and its unit (the results-files reference prints it).

A column's unit is in its name (``tf_s``, ``residual_peak_m``, ``peak_u1_Nm``, ``final_error_rad``): the
suffix rule of :func:`column_unit`.  :data:`COLUMN_DOCS` says what each column is; a name with a joint or
link number (``residual_peak_tip2_m``) is documented once by its pattern (``residual_peak_tip{i}_m``).
The docs test fails on a column of the quick study's files that has no entry here.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["ColumnDoc", "COLUMN_DOCS", "SUFFIX_UNITS", "column_doc", "column_unit"]

SUFFIX_UNITS = {"_seconds": "s", "_s": "s", "_m": "m", "_rad": "rad", "_Nm": "N m", "_hz": "Hz", "_mm": "mm"}
"""Unit of a column by the suffix of its name (a name without one of these suffixes is dimensionless,
a label, a count or a flag, unless :data:`COLUMN_DOCS` gives its unit)."""


@dataclass(frozen=True)
class ColumnDoc:
    """One column: what it is, and its unit when the name's suffix does not tell it."""

    description: str
    unit: str = ""


_D = ColumnDoc
COLUMN_DOCS: dict[str, ColumnDoc] = {
    # labels
    "run": _D("Run label: planner-tf<t_f>-scenario-controller."),
    "planner": _D("Planner name (the study's `[[planners]]` name)."),
    "kind": _D("Planner kind (`quintic`, `optimal`, ...), or the sweep series' kind (`recursion`)."),
    "role": _D("`method` (backward recursion) or `baseline`."),
    "scenario": _D("Perturbation scenario name (`[[scenarios]]`)."),
    "controller": _D("Controller name (`[[controllers]]`)."),
    "controller_kind": _D("Controller kind (`constant`, `scheduled`, `designed`, `strain_rate`, `lqg`, ...)."),
    "loop": _D("The loop the run's controller acts on: `ideal` (the paper's) or `testbed` (delay, gauges, friction)."),
    "series": _D("Sweep series: `e2` (the |e|^2 curve of Fig. 3) or a planner name (closed loops)."),
    "variant": _D("Whether the plan is a variant (e.g. Fig. 18's other m), not simulated."),
    "partner": _D("The partner planner of a cross-check."),
    "partner_kind": _D("The partner's kind."),
    "point_key": _D("Cache key of the point (hash of its configuration and code)."),
    "message": _D("A failed point's message."),
    # statuses
    "status": _D("Outcome of the row: `success`, or a failure status from a closed set."),
    "sim_status": _D("Status of the closed-loop simulation."),
    "plan_status": _D("Status of the plan the run follows."),
    "solver_status": _D("Planner's own status (`planned`, `converged`, `max_iterations`, `solver_failed`, ...)."),
    "partner_status": _D("The partner planner's status."),
    "valid": _D("Whether the run stays inside the small-deflection model (peak |w_i(L_i)|/L_i <= threshold)."),
    "warning_codes": _D("Warning codes of the row, space separated (`flexopt.diagnostics.WARNING_CODES`)."),
    "warnings": _D("The same warnings as sentences (for reading; tables use the codes)."),
    # times
    "tf_s": _D("Travelling time t_f of the plan."),
    "motion_tf_s": _D("The plan's own duration (differs from tf_s for a min-time plan)."),
    "t_after_s": _D("Residual window after t_f."),
    "sample_period_s": _D("Controller sample period (empty: continuous)."),
    "blowup_time_s": _D("Time the closed loop blew up (empty: it did not)."),
    "plan_seconds": _D("CPU time of the plan."),
    "partner_plan_seconds": _D("CPU time of the partner's plan."),
    "run_seconds": _D("CPU time of the closed-loop run."),
    "seconds": _D("CPU time of the row's computation."),
    "t": _D("Time."),
    # costs
    "J": _D("Eq. (14) cost: the initial elastic state |e(t0)|^2 weighted by K1, K2."),
    "partner_J": _D("The partner's J."),
    "J_tilde": _D("J~ = J + the torque term of Eq. (16) (equal to J without a torque weight)."),
    "partner_J_tilde": _D("The partner's J~."),
    "J_recursion": _D("J of the plan re-run through the backward recursion."),
    "J_tilde_recursion": _D("J~ of the plan re-run through the backward recursion."),
    "J_tilde_rel_diff": _D("Relative J~ difference between the two planners."),
    "J_quintic": _D("J of the quintic at the same t_f (the optimiser's start)."),
    "e2": _D("|e|^2: initial elastic error of the desired motion (Fig. 3)."),
    "plan_e2": _D("|e|^2 of the plan."),
    "e2_envelope": _D("Upper envelope of |e|^2 over the longer t_f (names the critical t_f)."),
    "B_max_abs_diff": _D("Largest absolute difference of the Eq. (15) coefficients B between two plans."),
    "B_rel_diff": _D("Relative difference of the coefficients B."),
    "beta_rel_diff": _D("Relative difference of the search coordinates."),
    "theta_max_abs_diff_rad": _D("Largest joint-trajectory difference between two plans."),
    "m": _D("Free coefficients per joint of the Eq. (15) polynomial."),
    "iterations": _D("Optimiser iterations."),
    "n_recursions": _D("Backward recursions the planner ran."),
    # plan samples
    "joint": _D("Joint number (1 = shoulder)."),
    "theta": _D("Desired joint angle.", "rad"),
    "dtheta": _D("Desired joint velocity.", "rad/s"),
    "ddtheta": _D("Desired joint acceleration.", "rad/s^2"),
    # metrics
    "final_error_rad": _D("|Theta(t_f + t_after) - Theta_f|, largest over the joints."),
    "final_error_joint{i}_rad": _D("The same for joint i."),
    "end_error_rad": _D("|Theta(t_f) - Theta_f| at t_f, largest over the joints."),
    "residual_peak_tip{i}_m": _D("Peak tip deflection of link i over the window after t_f."),
    "residual_rms_tip{i}_m": _D("RMS tip deflection of link i over the window after t_f."),
    "residual_peak_m": _D("Residual vibration: the largest residual_peak_tip{i}_m."),
    "peak_u{i}_Nm": _D("Peak joint torque |u_i| of the run."),
    "peak_deflection_ratio_desired": _D("Peak |w_i(L_i)| / L_i along the desired motion."),
    "peak_deflection_ratio_sim": _D("Peak |w_i(L_i)| / L_i along the simulated motion."),
    "zoh_gain_ratio": _D("Largest Kd / (2 J / Ts): the sampled velocity-gain bound (< 1 inside it)."),
    "sampled_spectral_radius": _D("Spectral radius of the linearised sampled closed loop (< 1: stable)."),
    "n_steps": _D("Integrator steps."),
    "n_rhs": _D("Right-hand-side evaluations."),
    # time series (timeseries.parquet, long format)
    "variable": _D("Time-series variable (`theta`, `u`, `tip`, ...), in SI units."),
    "index": _D("Joint or link number of the variable."),
    "value": _D("The variable's value (SI units: rad, N m, m)."),
}
"""Every documented column, by name or by pattern (``{i}`` is a joint or link number)."""

_PATTERNS = [(re.compile("^" + re.escape(k).replace(r"\{i\}", r"\d+") + "$"), k) for k in COLUMN_DOCS if "{i}" in k]


def column_doc(name: str) -> ColumnDoc | None:
    """The entry of column ``name`` (directly or by its numbered pattern), None when undocumented."""
    if name in COLUMN_DOCS:
        return COLUMN_DOCS[name]
    for rx, key in _PATTERNS:
        if rx.match(name):
            return COLUMN_DOCS[key]
    return None


def column_unit(name: str) -> str:
    """The unit of column ``name``: its entry's, else its name's suffix (:data:`SUFFIX_UNITS`), else ""."""
    doc = column_doc(name)
    if doc is not None and doc.unit:
        return doc.unit
    for suffix, unit in SUFFIX_UNITS.items():
        if name.endswith(suffix):
            return unit
    return ""
