"""Report figures in the style of the paper, drawn from the saved result tables only.

Every function takes tidy tables (``timeseries.parquet``, ``sweep.csv``,
``plans.csv`` as pandas DataFrames) and returns :class:`ReportFigure` objects
holding a matplotlib :class:`~matplotlib.figure.Figure` (no pyplot, no global
state; PNG/PDF output goes through the Agg canvas).

Figures: desired vs actual joint motion (Figs. 5-6, 11-12, 17, 19-20), tip
deflections (Figs. 7-8, 13-14, 21-22), closed-loop torques (Figs. 9-10, 15-16,
23-24), the feedback gain (Figs. 4, 25), |e|^2 against t_f with the critical
t_f (Fig. 3), optimal trajectories for several m (Fig. 18), the collocation
cross-checks and the planners across the t_f sweep.

A figure is a function of the loaded results registered once with
:func:`~flexopt.reports.base.report_figure` (the registry and the drawing
helpers are in :mod:`flexopt.reports.base`); :func:`build_figures` calls every
registered function in order, after importing the other figure modules
(:mod:`~flexopt.reports.robustness`, :mod:`~flexopt.reports.remedies`).  Figures read data only: planner roles
from the ``role`` column,
warnings from the ``warning_codes`` column and the value columns.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd

from ..diagnostics import DEFLECTION_DESIRED, DEFLECTION_SIMULATED, WARNING_CODES, split_codes
from ..studies.results import StudyResults
from . import remedies, robustness  # noqa: F401  (importing them registers the remedies figure and the robustness figures)
from .base import (FIGURES, PALETTE, SECTIONS, STYLE, ReportFigure, figure_png, format_value, line_colors,
                   new_figure, outside_legend, report_figure)
from .style import MM, StudyStyle, study_style

__all__ = ["ReportFigure", "build_figures", "report_figure", "FIGURES", "joint_motion_figure", "tip_deflection_figure",
           "torque_figure", "gain_figure", "e2_figure", "sweep_comparison_figure", "plans_figure", "crosscheck_figure",
           "figure_png", "summary_columns", "crosscheck_columns", "min_time_columns", "format_value", "warning_flag",
           "line_labels",
           "run_label", "cell_text"]

def _series(g: pd.DataFrame, variable: str, index: int) -> pd.DataFrame:
    s = g[(g["variable"] == variable) & (g["index"] == index)]
    return s.sort_values("t")


def _n_joints(g: pd.DataFrame) -> int:
    s = g[g["variable"] == "theta"]
    return int(s["index"].max()) if not s.empty else 0


def line_labels(ts: pd.DataFrame) -> pd.Series:
    """Legend label of each row's run: the planner, and its controller when the results hold several."""
    if "controller" in ts.columns and ts["controller"].nunique(dropna=True) > 1:
        return ts["planner"].astype(str) + " · " + ts["controller"].astype(str)
    return ts["planner"].astype(str)


def _lined(g: pd.DataFrame) -> pd.DataFrame:
    return g if "line" in g.columns else g.assign(line=line_labels(g))


def _tf_line(ax, tf: float) -> None:
    ax.axvline(tf, color="0.5", lw=0.8, ls=":")


def _case(tf: float, scenario: str) -> str:
    return f"t_f = {tf:g} s, {scenario} plant"


def _line_style(style: StudyStyle, gl: pd.DataFrame) -> dict:
    """A run's colour (its planner's) and line style (its controller's)."""
    ctrl = gl["controller"].iloc[0] if "controller" in gl.columns else None
    return style.line(gl["planner"].iloc[0], ctrl)


def _joint_panels(g: pd.DataFrame, tf: float, scenario: str, name: str, ylabel: str, draw, limit=None,
                  style: StudyStyle | None = None, residual=None):
    """One panel per joint, every run's line in it: ``draw(ax, rows, joint, line, style)`` for each line
    (``style``: the run's ``color`` and ``ls``), then ``limit(ax, joint_index)`` (declared limits), the t_f
    marker, ``ylabel.format(i=joint)``, the grid; one legend outside the panels, "t [s]" on the last row and
    the title "``name``, case".  ``residual(ax, rows, joint, line, style)``: a second column drawing each line
    over the residual window on its own scale."""
    n = _n_joints(g)
    style = style or StudyStyle()
    ncols = 2 if residual is not None else 1
    fig, axes = new_figure(n, ncols, width=10.5 if ncols == 2 else 9.0, sharex=False)
    g = _lined(g)
    for i in range(n):
        ax = axes[i, 0]
        for line, gl in g.groupby("line", sort=False):
            kw = _line_style(style, gl)
            draw(ax, gl, i + 1, line, kw)
            if residual is not None:
                residual(axes[i, 1], gl, i + 1, line, kw)
        if limit is not None:
            limit(ax, i)
        _tf_line(ax, tf)
        ax.set_ylabel(ylabel.format(i=i + 1))
        ax.grid(alpha=0.3)
        if residual is not None:
            axes[i, 1].grid(alpha=0.3, which="both")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    outside_legend(fig, axes)
    fig.suptitle(f"{name}, {_case(tf, scenario)}")
    return fig


def joint_motion_figure(g: pd.DataFrame, tf: float, scenario: str, style: StudyStyle | None = None) -> ReportFigure:
    """Desired (continuous) and actual (dashed) joint motion of every planner (Figs. 5-6, 19-20)."""
    def draw(ax, gp, i, planner, kw):
        d = _series(gp, "theta_d", i)
        a = _series(gp, "theta", i)
        ax.plot(d["t"], d["value"], color=kw["color"], lw=0.8, ls=":", label=f"{planner} desired")
        ax.plot(a["t"], a["value"], lw=1.2, label=f"{planner} actual", **kw)

    fig = _joint_panels(g, tf, scenario, "Joint motion", "θ{i} [rad]", draw, style=style)
    return ReportFigure(f"joints-tf{tf:g}-{scenario}", f"Joint motion ({_case(tf, scenario)})",
                        "Actual joint angles (the planner's colour, the controller's line style) and the desired "
                        "ones (dotted); the grey dotted line marks t_f.", fig)


def _limit_lines(ax, bound, scale: float = 1.0, label: str = "limit") -> None:
    """+-bound as red dash-dotted lines (a declared limit), nothing when the bound is None or not finite."""
    if bound is None or not math.isfinite(float(bound)):
        return
    for sgn in (1.0, -1.0):
        ax.axhline(sgn * scale * float(bound), color="#b22222", lw=0.9, ls="-.", label=label if sgn > 0 else None)


def _limit(limits: dict | None, key: str, i: int):
    v = (limits or {}).get(key)
    return None if v is None or i >= len(v) else v[i]


def residual_envelope(t: np.ndarray, w: np.ndarray, tf: float) -> tuple[np.ndarray, np.ndarray]:
    """The residual's envelope after t_f: max |w| over [t, end] for t >= t_f (at t_f: the peak residual)."""
    t, w = np.asarray(t, float), np.abs(np.asarray(w, float))
    keep = t >= tf - 1e-12
    env = np.maximum.accumulate(w[keep][::-1])[::-1] if keep.any() else w[keep]
    return t[keep], env


def tip_deflection_figure(g: pd.DataFrame, tf: float, scenario: str, limits: dict | None = None,
                          style: StudyStyle | None = None) -> ReportFigure:
    """Simulated (continuous) and desired (dotted) tip deflection w_i(L_i) of every link (Figs. 7-8, 21-22); on
    the right the residual after t_f on its own (log) scale: max |w_i| over [t, t_f + t_after].

    ``limits`` (the results' ``metadata["limits"]``): ``tip_deflection_m`` per link drawn as +-lines.
    """
    def draw(ax, gp, i, planner, kw):
        a = _series(gp, "tip", i)
        ax.plot(a["t"], MM * a["value"], lw=1.1, label=planner, **kw)
        d = _series(gp, "tip_d", i)
        if not d.empty and np.any(np.abs(d["value"].to_numpy()) > 0):
            ax.plot(d["t"], MM * d["value"], color=kw["color"], lw=0.8, ls=":", label="_desired")

    def residual(ax, gp, i, planner, kw):
        a = _series(gp, "tip", i)
        t, env = residual_envelope(a["t"].to_numpy(), MM * a["value"].to_numpy(), tf)
        env = np.where(env > 0, env, np.nan)
        ax.semilogy(t, env, lw=1.3, label=planner, **kw)
        ax.set_ylabel(f"residual max |w{i}| [mm]")

    def limit(ax, i):
        delta = (limits or {}).get("deflection_ratio")
        _limit_lines(ax, _limit(limits, "tip_deflection_m", i), 1e3,
                     f"±{100 * delta:g} % L (validity limit)" if delta else "limit")

    fig = _joint_panels(g, tf, scenario, "Tip deflection", "w{i}(L{i}) [mm]", draw, limit, style=style,
                        residual=residual)
    return ReportFigure(f"tips-tf{tf:g}-{scenario}", f"Tip deflection ({_case(tf, scenario)})",
                        "Left: simulated tip deflection of each link (the planner's colour, the controller's line "
                        "style) and the desired one from the backward recursion (dotted), in mm. Right: the residual "
                        "vibration after t_f on its own log scale, max |w_i| over [t, t_f + t_after] (at t_f: the "
                        "residual tip of the tables)."
                        + (" Dash-dotted: the declared deflection limit ±δ L_i."
                           if _limit(limits, "tip_deflection_m", 0)
                           is not None else ""), fig)


def torque_figure(g: pd.DataFrame, tf: float, scenario: str, limits: dict | None = None,
                  style: StudyStyle | None = None) -> ReportFigure:
    """Applied closed-loop joint torques (Figs. 9-10, 23-24); ``limits["torque_Nm"]`` drawn as +-lines."""
    def draw(ax, gp, i, planner, kw):
        a = _series(gp, "u", i)
        ax.plot(a["t"], a["value"], lw=1.1, label=planner, **kw)

    def limit(ax, i):
        _limit_lines(ax, _limit(limits, "torque_Nm", i), 1.0, "[limits] torque")

    fig = _joint_panels(g, tf, scenario, "Closed-loop torques", "u{i} [N m]", draw, limit, style=style)
    return ReportFigure(f"torques-tf{tf:g}-{scenario}", f"Closed-loop torques ({_case(tf, scenario)})",
                        "u = u_ff + K(t) e (Eq. 13), sampled with zero-order hold."
                        + (" Dash-dotted: the declared torque limit ([limits] torque, the planners' bound on u_ff)."
                           if _limit(limits, "torque_Nm", 0) is not None else ""), fig)


def _scheduled_runs(ts: pd.DataFrame, summary: pd.DataFrame | None) -> set:
    """Runs whose gain is time-scheduled: from the summary's controller kind, else from a varying K_θ."""
    if summary is not None and {"run", "controller_kind"} <= set(summary.columns):
        return set(summary.loc[summary["controller_kind"] == "scheduled", "run"])
    kp = ts[ts["variable"] == "Kp"]
    spread = kp.groupby("run")["value"].agg(lambda v: float(np.ptp(v)) if len(v) else 0.0)
    return set(spread[spread > 1e-12].index)


def gain_figure(ts: pd.DataFrame, summary: pd.DataFrame | None = None,
                style: StudyStyle | None = None) -> ReportFigure | None:
    """Eq. (13) feedback gains: the scheduled k(t) of each run that uses it (Figs. 4, 25), constant gains as levels.

    Top: position gain K_θ(t) (for K = k(t)[I, ratio I] every joint has k(t)); bottom: velocity gain K_θ'(t).
    """
    g = ts[ts["variable"].isin(["Kp", "Kd"])]
    if g.empty:
        return None
    if "run" not in g.columns:
        g = g.assign(run=g["planner"].astype(str) + "-" + g["tf_s"].astype(str) + "-" + g["scenario"].astype(str))
    sched = _scheduled_runs(g, summary)
    fig, axes = new_figure(2, height=2.4)
    varying = g[g["run"].isin(sched) & (g["index"] == 1)]
    style = style or StudyStyle()
    for (run, planner, tf, sc), gr in varying.groupby(["run", "planner", "tf_s", "scenario"], sort=False):
        lab = f"{planner}, t_f = {tf:g} s ({sc})"
        for ax, var in ((axes[0, 0], "Kp"), (axes[1, 0], "Kd")):
            d = gr[gr["variable"] == var].sort_values("t")
            ax.plot(d["t"], d["value"], color=style.color(planner), lw=1.3,
                    label=f"k(t): {lab}" if var == "Kp" else None)
            _tf_line(ax, float(tf))
    const = g[~g["run"].isin(sched)]
    by = "controller" if "controller" in const.columns else "variable"
    for name, gc in const.groupby(by, sort=False):
        name = name if by == "controller" else "constant"
        first = gc[gc["run"] == gc["run"].iloc[0]]
        for ax, var in ((axes[0, 0], "Kp"), (axes[1, 0], "Kd")):
            levels: dict[float, list[int]] = {}
            for idx, gi in first[first["variable"] == var].groupby("index"):
                levels.setdefault(float(gi["value"].iloc[0]), []).append(int(idx))
            for k, (level, joints) in enumerate(levels.items()):
                ax.axhline(level, color="0.45", lw=0.9, ls="-." if k == 0 else ":",
                           label=f"{name}: joint{'s' if len(joints) > 1 else ''} "
                                 f"{', '.join(map(str, joints))} = {level:g}")
    axes[0, 0].set_ylabel("K_θ [N m/rad]")
    axes[1, 0].set_ylabel("K_θ' [N m s/rad]")
    axes[1, 0].set_xlabel("t [s]")
    for ax in axes[:, 0]:
        ax.grid(alpha=0.3)
    outside_legend(fig, axes)
    fig.suptitle("Feedback gains of Eq. (13)" + (": K = k(t)[I, ratio·I]" if sched else ""))
    caption = ("Time-scheduled gain k(t) (Figs. 4, 25) of every run that uses it, computed along that run's desired "
               "motion so that the frozen sampled loop is stable at each time (dotted: its t_f); "
               if not varying.empty else "No run of these results uses a scheduled gain; ")
    caption += "constant gains are drawn as grey horizontal levels."
    return ReportFigure("gains", "Feedback gains", caption, fig)


def e2_figure(sweep: pd.DataFrame, meta: dict) -> ReportFigure | None:
    """|e|^2 = |Q_d(t0)|^2 + |Q_d'(t0)|^2 against t_f, envelope and critical t_f (Fig. 3)."""
    s = sweep[sweep["series"] == "e2"].sort_values("tf_s") if "series" in sweep else pd.DataFrame()
    if s.empty:
        return None
    fig, axes = new_figure(1, height=3.2)
    ax = axes[0, 0]
    ok = s["e2"].notna()
    ax.semilogy(s["tf_s"][ok], s["e2"][ok], "o-", ms=2.5, lw=1.0, color=PALETTE[0], label="|e|² (quintic)")
    if "e2_envelope" in s and s["e2_envelope"].notna().any():
        ax.semilogy(s["tf_s"], s["e2_envelope"], "--", lw=1.0, color="0.4", label="upper envelope")
    bad = s[s["status"] != "success"]
    if not bad.empty:
        ymax = float(np.nanmax(s["e2"])) if ok.any() else 1.0
        ax.semilogy(bad["tf_s"], np.full(len(bad), ymax), "x", color="r", label="recursion diverged/failed")
    info = meta.get("sweep", {}) or {}
    crit = info.get("critical_tf")
    if crit is not None:
        ax.axvline(crit, color=PALETTE[1], lw=1.2, label=f"critical t_f = {crit:g} s")
    thr = info.get("threshold")
    if thr is not None:
        ax.axhline(thr, color=PALETTE[1], lw=0.8, ls=":", label=f"threshold {thr:.3g}")
    ax.set_xlabel("t_f [s]")
    ax.set_ylabel("|e|²")
    ax.grid(alpha=0.3, which="both")
    outside_legend(fig, axes)
    fig.suptitle("Initial elastic error of the backward recursion against t_f")
    crit_txt = f" The criterion puts the critical t_f at {crit:g} s." if crit is not None else ""
    return ReportFigure("e2", "|e|² against t_f (Fig. 3)",
                        "Squared norm of the desired initial elastic state (Q_d(t0), Q_d'(t0)) of the quintic, from "
                        "the backward recursion (Eq. 11-12)." + crit_txt, fig)


def sweep_comparison_figure(sweep: pd.DataFrame, style: StudyStyle | None = None) -> ReportFigure | None:
    """Residual vibration and final joint error of the sweep planners across t_f."""
    s = sweep[sweep["series"] != "e2"] if "series" in sweep else pd.DataFrame()
    if s.empty or "residual_peak_m" not in s:
        return None
    style = style or StudyStyle()
    fig, axes = new_figure(2, height=2.6, width=9.0)
    for series, g in s.groupby("series", sort=False):
        g = g.sort_values("tf_s")
        good = g["status"] == "success"
        color = style.color(series)
        for ax, col, scale in ((axes[0, 0], "residual_peak_m", MM), (axes[1, 0], "final_error_rad", 1.0)):
            y = pd.to_numeric(g[col], errors="coerce") * scale
            ax.semilogy(g["tf_s"][good], y[good], "o-", ms=3, lw=1.0, color=color, label=series)
            bad = ~good & y.notna()
            if bad.any():
                ax.semilogy(g["tf_s"][bad], y[bad], "x", ms=5, color=color, label="_failed")
    axes[0, 0].set_ylabel("residual tip [mm]")
    axes[1, 0].set_ylabel("|Θ(t_f) − Θ_f| [rad]")
    axes[1, 0].set_xlabel("t_f [s]")
    for ax in axes[:, 0]:
        ax.grid(alpha=0.3, which="both")
    outside_legend(fig, axes)
    where = []
    for col, what in (("scenario", "plant"), ("controller", "controller")):
        if col in s.columns and s[col].notna().any():
            where.append(f"{', '.join(map(str, dict.fromkeys(s[col].dropna())))} {what}")
    fig.suptitle("Planners across the t_f sweep" + (f" ({'; '.join(where)})" if where else ""))
    return ReportFigure("sweep-planners", "Planners across the t_f sweep",
                        "Closed-loop peak residual tip deflection in [t_f, t_f + t_after] and final joint error for "
                        "each planner of the sweep, each planned afresh at every t_f (crosses: runs that blew up or "
                        "failed)" + (f"; {'; '.join(where)}" if where else "") + ".", fig)


def _method_plans(plans: pd.DataFrame) -> pd.DataFrame:
    if plans.empty or "role" not in plans.columns:
        return pd.DataFrame()
    return plans[plans["role"] == "method"]


def _plan_label(planner, m, J) -> str:
    lab = f"{planner}, m = {int(m)}" if m == m and m is not None else str(planner)
    return lab + (f", J = {J:.2e}" if J == J and J is not None else "")


def plans_figure(plans: pd.DataFrame, style: StudyStyle | None = None) -> ReportFigure | None:
    """The method planners' joint trajectories at the t_f with the most of them: Eq. (15) plans for several m
    against the quintic (Fig. 18).  Closed-form plans (no m) are dashed."""
    meth = _method_plans(plans)
    if meth.empty:
        return None
    curves_per_tf = meth[["tf_s", "planner", "m"]].drop_duplicates().groupby("tf_s", sort=False).size()
    tf = float(curves_per_tf.idxmax())
    if curves_per_tf.max() < 2:
        return None
    g = meth[meth["tf_s"] == tf]
    n = int(g["joint"].max())
    fig, axes = new_figure(n)
    curves = [(_plan_label(planner, m, gp["J"].iloc[0]), planner, m, gp)
              for (planner, m), gp in g.groupby(["planner", "m"], sort=False, dropna=False)]
    style = style or StudyStyle()
    # a planner's own plan in its colour; the variants of other m (Fig. 18) in colours of their own
    variant = {lab: bool(gp["variant"].iloc[0]) if "variant" in gp.columns else False for lab, _, _, gp in curves}
    extra = line_colors([lab for lab, *_ in curves if variant[lab]])
    for i in range(n):
        ax = axes[i, 0]
        for lab, planner, m, gp in curves:
            d = gp[gp["joint"] == i + 1].sort_values("t")
            ax.plot(d["t"], d["theta"], lw=1.1, color=extra.get(lab, style.color(planner)), label=lab,
                    ls="-" if m == m else "--")
        ax.set_ylabel(f"θ{i + 1} [rad]")
        ax.grid(alpha=0.3)
    outside_legend(fig, axes)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"Planned joint trajectories (Eq. 15-16), t_f = {tf:g} s")
    return ReportFigure("plans", f"Planned trajectories for several m (t_f = {tf:g} s)",
                        "Joint trajectories of the method planners (backward recursion + Eq. 10), among them those "
                        "minimising J (Eq. 14) for several numbers m of free coefficients per joint (Fig. 18); "
                        "closed-form plans such as the quintic are dashed.", fig)


def crosscheck_figure(plans: pd.DataFrame, row: dict, style: StudyStyle | None = None) -> ReportFigure | None:
    """Both plans of a cross-check (``crosschecks.csv`` row) on one figure, and their difference."""
    tf = float(row["tf_s"])
    sel = plans[(plans["tf_s"] == tf) & (plans["variant"] == False)] if not plans.empty else plans  # noqa: E712
    a, b = (sel[sel["planner"] == row[k]] for k in ("planner", "partner"))
    if a.empty or b.empty:
        return None
    n = int(a["joint"].max())
    fig, axes = new_figure(n + 1, height=2.0)
    style = style or StudyStyle()
    colors = {name: style.color(name) for name in (row["partner"], row["planner"])}
    for i in range(n):
        ax = axes[i, 0]
        for name, g, ls in ((row["partner"], b, "-"), (row["planner"], a, "--")):
            d = g[g["joint"] == i + 1].sort_values("t")
            ax.plot(d["t"], d["theta"], lw=1.2, ls=ls, color=colors[name], label=f"{name} ({g['kind'].iloc[0]})")
        ax.set_ylabel(f"θ{i + 1} [rad]")
        ax.grid(alpha=0.3)
    ax = axes[n, 0]
    for i in range(n):
        da = a[a["joint"] == i + 1].sort_values("t")
        db = b[b["joint"] == i + 1].sort_values("t")
        ax.plot(da["t"], da["theta"].to_numpy() - db["theta"].to_numpy(), lw=1.0, color=("0.2", "0.55")[i % 2],
                ls=("-", "--")[i % 2], label=f"Δθ joint {i + 1}")
    ax.set_ylabel("Δθ [rad]")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    outside_legend(fig, axes)
    fig.suptitle(f"Cross-check at t_f = {tf:g} s: {row['planner']} against {row['partner']}")
    txt = (f"J~ = {format_value(row.get('J_tilde'))} ({row['planner']}) against "
           f"{format_value(row.get('partner_J_tilde'))} ({row['partner']}), relative difference "
           f"{format_value(row.get('J_tilde_rel_diff'))}; "
           f"B differs by {format_value(row.get('beta_rel_diff'))} (relative, search coordinates), "
           f"the joint trajectories by at most {format_value(row.get('theta_max_abs_diff_rad'))} rad.")
    key = f"crosscheck-{row['planner']}-tf{tf:g}"
    return ReportFigure(key, f"Cross-check: {row['planner']} against {row['partner']} (t_f = {tf:g} s)",
                        "The same Eq. (15)-(16) problem solved twice, by shooting (continuous) and by direct "
                        "collocation (dashed); bottom: the difference of the joint trajectories. " + txt, fig)


@report_figure(10, "runs")
def _run_figures(res: StudyResults) -> list[ReportFigure]:
    ts = res.timeseries
    if ts.empty:
        return []
    ts = ts.assign(line=line_labels(ts))
    out = []
    limits = res.metadata.get("limits")
    style = study_style(res.metadata)
    for (tf, scenario), g in ts.groupby(["tf_s", "scenario"], sort=False):
        out += [tip_deflection_figure(g, float(tf), str(scenario), limits, style),
                joint_motion_figure(g, float(tf), str(scenario), style),
                torque_figure(g, float(tf), str(scenario), limits, style)]
    return out


@report_figure(20, "gains")
def _gains(res: StudyResults) -> ReportFigure | None:
    return None if res.timeseries.empty else gain_figure(res.timeseries, res.summary, study_style(res.metadata))


@report_figure(30, "plans")
def _plans(res: StudyResults) -> ReportFigure | None:
    return plans_figure(res.plans, study_style(res.metadata))


@report_figure(35, "crosschecks")
def _crosschecks(res: StudyResults) -> list[ReportFigure]:
    xc = res.crosschecks
    if xc.empty:
        return []
    style = study_style(res.metadata)
    return [f for f in (crosscheck_figure(res.plans, row, style) for row in xc.to_dict("records")) if f is not None]


@report_figure(40, "e2")
def _e2(res: StudyResults) -> ReportFigure | None:
    return e2_figure(res.sweep, res.metadata)


@report_figure(50, "sweep")
def _sweep(res: StudyResults) -> ReportFigure | None:
    return sweep_comparison_figure(res.sweep, study_style(res.metadata))


def _light_log_ticks(fig) -> None:
    """Minor ticks of the log axes at 2 and 5 of each decade only (readable, and 4x fewer ticks to lay out)."""
    from matplotlib.ticker import LogLocator

    for ax in fig.axes:
        for axis, scale in ((ax.xaxis, ax.get_xscale()), (ax.yaxis, ax.get_yscale())):
            if scale == "log":
                axis.set_minor_locator(LogLocator(base=10.0, subs=(2.0, 5.0)))


def build_figures(res: StudyResults, progress=None) -> list[ReportFigure]:
    """All figures the saved results allow: every :func:`report_figure` in order (``progress(done, total)``
    after each registered function)."""
    import matplotlib

    out: list[ReportFigure] = []
    with matplotlib.rc_context(STYLE):
        for k, (_, name, fn) in enumerate(list(FIGURES)):
            if progress is not None:
                progress(k, len(FIGURES))
            f = fn(res)
            out += [replace(x, group=x.group or name, section=x.section or SECTIONS.get(name, ""))
                    for x in (f if isinstance(f, list) else [f]) if x is not None]
    for x in out:
        _light_log_ticks(x.figure)
    return out


def summary_columns(df: pd.DataFrame) -> list[tuple[str, str]]:
    """(column, header) pairs of the report's summary table, those present in ``df``."""
    cols = [("planner", "planner"), ("kind", "kind"), ("scenario", "scenario"), ("controller", "controller, T_s"),
            ("tf_s", "t_f [s]"), ("status", "status")]
    n = 1
    while f"residual_peak_tip{n}_m" in df.columns:
        cols.append((f"residual_peak_tip{n}_m", f"residual tip {n} [mm]"))
        n += 1
    cols += [("final_error_rad", "|Θ(t_f)−Θ_f| [rad]")]
    k = 1
    while f"peak_u{k}_Nm" in df.columns:
        cols.append((f"peak_u{k}_Nm", f"peak |u{k}| [N m]"))
        k += 1
    cols += [("e2", "|e|²"), ("J", "J (Eq. 14)"), ("solver_status", "solver"), ("plan_seconds", "plan [s]"),
             ("run_seconds", "run [s]"), ("valid", "valid"), ("warnings", "warnings")]
    return [(c, h) for c, h in cols if c in df.columns]


_VALUE_COLUMNS = {DEFLECTION_DESIRED: "peak_deflection_ratio_desired",
                  DEFLECTION_SIMULATED: "peak_deflection_ratio_sim"}


def warning_flag(rec: dict) -> str:
    """Short flag for a summary row's warnings, e.g. "⚠ 15.7 % L" (peak tip deflection / link length), "⚠ ρ ≥ 1".

    Read from the row's ``warning_codes`` (tags of :data:`flexopt.diagnostics.WARNING_CODES`, in their order)
    and, for the deflection codes, the ratio columns; empty when the row has no warning.  The full text
    (``warnings``) belongs in a tooltip and a list.
    """
    codes = split_codes(rec.get("warning_codes"))
    if not codes:
        return ""
    ratios = [float(rec[_VALUE_COLUMNS[c]]) for c in codes if c in _VALUE_COLUMNS
              and isinstance(rec.get(_VALUE_COLUMNS[c]), (int, float)) and math.isfinite(rec[_VALUE_COLUMNS[c]])]
    tags: list[str] = []
    for code in [c for c in WARNING_CODES if c in codes] + [c for c in codes if c not in WARNING_CODES]:
        tag = WARNING_CODES[code].tag if code in WARNING_CODES else code
        if code in _VALUE_COLUMNS and ratios:
            tag = f"{100 * max(ratios):.3g} % L"
        if tag not in tags:
            tags.append(tag)
    return "⚠ " + ", ".join(tags)


def min_time_columns(df: pd.DataFrame) -> list[tuple[str, str]]:
    """(column, header) pairs of the report's t_f,min table (``mintime.csv``), those present in ``df``."""
    cols = [("planner", "planner"), ("method", "method"), ("status", "status"), ("verified", "verified"),
            ("tf_min_s", "t_f,min [s]"), ("tf_infeasible_s", "infeasible at [s]"),
            ("binding_constraint", "binding"), ("binding_activity", "activity"),
            ("binding_multiplier", "multiplier [s/unit]"), ("worst_violation", "worst rel. violation"),
            ("J", "J (re-run)"), ("mesh", "mesh"), ("warning_codes", "warnings"), ("plan_seconds", "plan [s]")]
    return [(c, h) for c, h in cols if c in df.columns]


def crosscheck_columns(df: pd.DataFrame) -> list[tuple[str, str]]:
    """(column, header) pairs of the report's cross-check table, those present in ``df``."""
    cols = [("planner", "planner"), ("partner", "against"), ("tf_s", "t_f [s]"), ("m", "m"), ("status", "status"),
            ("partner_status", "status (against)"), ("J", "J"), ("partner_J", "J (against)"), ("J_tilde", "J~"),
            ("partner_J_tilde", "J~ (against)"), ("J_tilde_recursion", "J~ of its B by recursion"),
            ("J_tilde_rel_diff", "J~ rel. diff."), ("B_rel_diff", "B rel. diff."),
            ("beta_rel_diff", "B rel. diff. (search coord.)"), ("theta_max_abs_diff_rad", "max |Δθ| [rad]"),
            ("J_robust", "J_R [mm²]"), ("partner_J_robust", "J_R (against)"),
            ("J_robust_shooting", "J_R of its B by shooting"), ("J_robust_gap", "J_R gap"),
            ("plan_seconds", "plan [s]"), ("partner_plan_seconds", "plan [s] (against)")]
    return [(c, h) for c, h in cols if c in df.columns]


#: summary columns stored in m and shown in mm (with the per-link ``residual_*_tip{i}_m`` columns)
MM_COLUMNS = frozenset({"residual_peak_m"})


def run_label(rec: dict) -> str:
    """Readable name of a summary row: planner, scenario, controller (when present) and t_f."""
    bits = [str(rec.get("planner")), f"{rec.get('scenario')} plant"]
    if format_value(rec.get("controller")) != "-":
        bits.append(f"{rec.get('controller')} controller")
    tf = rec.get("tf_s")
    return ", ".join(bits) + (f", t_f = {tf:g} s" if isinstance(tf, (int, float)) else "")


def cell_text(rec: dict, column: str) -> str:
    """Summary-table cell of ``column`` for a row; the controller is shown with its period ("paper, 2 ms")."""
    if column in MM_COLUMNS or column.startswith(("residual_peak_tip", "residual_rms_tip")):
        v = rec.get(column)
        return format_value(MM * float(v)) if isinstance(v, (int, float)) else format_value(v)
    if column == "controller":
        name = format_value(rec.get("controller"))
        ts = rec.get("sample_period_s")
        if isinstance(ts, (int, float)) and math.isfinite(ts):
            return f"{name}, {1e3 * ts:g} ms"
        return name if "sample_period_s" not in rec or name == "-" else f"{name}, continuous"
    return format_value(rec.get(column))
