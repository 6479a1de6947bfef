"""Report figures in the style of the paper, drawn from the saved result tables only.

Every function takes tidy tables (``timeseries.csv``, ``sweep.csv``,
``plans.csv`` as pandas DataFrames) and returns :class:`ReportFigure` objects
holding a matplotlib :class:`~matplotlib.figure.Figure` (no pyplot, no global
state; PNG/PDF output goes through the Agg canvas).

Figures: desired vs actual joint motion (Figs. 5-6, 11-12, 17, 19-20), tip
deflections (Figs. 7-8, 13-14, 21-22), closed-loop torques (Figs. 9-10, 15-16,
23-24), the feedback gain (Figs. 4, 25), |e|^2 against t_f with the critical
t_f (Fig. 3), optimal trajectories for several m (Fig. 18) and the planners
across the t_f sweep.
"""

from __future__ import annotations

import io
import math
import re
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..studies.results import StudyResults

__all__ = ["ReportFigure", "build_figures", "joint_motion_figure", "tip_deflection_figure", "torque_figure",
           "gain_figure", "e2_figure", "sweep_comparison_figure", "plans_figure", "figure_png",
           "summary_columns", "format_value", "warning_flag", "line_labels", "run_label", "cell_text"]

_STYLE = {"font.size": 9}
_PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
            "#17becf"]


@dataclass(frozen=True)
class ReportFigure:
    """One report figure: a key (anchor), a title, a caption and the matplotlib figure."""

    key: str
    title: str
    caption: str
    figure: Figure


def _fig(nrows: int = 1, ncols: int = 1, height: float = 2.3, width: float = 7.5, sharex: bool = True):
    fig = Figure(figsize=(width, 0.6 + height * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    return fig, axes


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """PNG bytes of a figure."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _colors(names) -> dict:
    return {name: _PALETTE[i % len(_PALETTE)] for i, name in enumerate(dict.fromkeys(names))}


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


def joint_motion_figure(g: pd.DataFrame, tf: float, scenario: str) -> ReportFigure:
    """Desired (continuous) and actual (dashed) joint motion of every planner (Figs. 5-6, 19-20)."""
    n = _n_joints(g)
    fig, axes = _fig(n)
    g = _lined(g)
    colors = _colors(g["line"])
    for i in range(n):
        ax = axes[i, 0]
        for planner, gp in g.groupby("line", sort=False):
            d = _series(gp, "theta_d", i + 1)
            a = _series(gp, "theta", i + 1)
            ax.plot(d["t"], d["value"], color=colors[planner], lw=1.2, label=f"{planner} desired")
            ax.plot(a["t"], a["value"], color=colors[planner], lw=1.2, ls="--", label=f"{planner} actual")
        _tf_line(ax, tf)
        ax.set_ylabel(f"θ{i + 1} [rad]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=2, loc="best")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"Joint motion, {_case(tf, scenario)}")
    return ReportFigure(f"joints-tf{tf:g}-{scenario}", f"Joint motion ({_case(tf, scenario)})",
                        "Desired (continuous) and actual (dashed) joint angles; the dotted line marks t_f.", fig)


def tip_deflection_figure(g: pd.DataFrame, tf: float, scenario: str) -> ReportFigure:
    """Simulated (continuous) and desired (dotted) tip deflection w_i(L_i) of every link (Figs. 7-8, 21-22)."""
    n = _n_joints(g)
    fig, axes = _fig(n)
    g = _lined(g)
    colors = _colors(g["line"])
    for i in range(n):
        ax = axes[i, 0]
        for planner, gp in g.groupby("line", sort=False):
            a = _series(gp, "tip", i + 1)
            ax.plot(a["t"], 1e3 * a["value"], color=colors[planner], lw=1.1, label=planner)
            d = _series(gp, "tip_d", i + 1)
            if not d.empty and np.any(np.abs(d["value"].to_numpy()) > 0):
                ax.plot(d["t"], 1e3 * d["value"], color=colors[planner], lw=0.9, ls=":")
        _tf_line(ax, tf)
        ax.set_ylabel(f"w{i + 1}(L{i + 1}) [mm]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=3, loc="best")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"Tip deflection, {_case(tf, scenario)}")
    return ReportFigure(f"tips-tf{tf:g}-{scenario}", f"Tip deflection ({_case(tf, scenario)})",
                        "Simulated tip deflection of each link (continuous) and the desired one from the backward "
                        "recursion (dotted); after t_f the residual vibration.", fig)


def torque_figure(g: pd.DataFrame, tf: float, scenario: str) -> ReportFigure:
    """Applied closed-loop joint torques (Figs. 9-10, 23-24)."""
    n = _n_joints(g)
    fig, axes = _fig(n)
    g = _lined(g)
    colors = _colors(g["line"])
    for i in range(n):
        ax = axes[i, 0]
        for planner, gp in g.groupby("line", sort=False):
            a = _series(gp, "u", i + 1)
            ax.plot(a["t"], a["value"], color=colors[planner], lw=1.1, label=planner)
        _tf_line(ax, tf)
        ax.set_ylabel(f"u{i + 1} [N m]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=3, loc="best")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"Closed-loop torques, {_case(tf, scenario)}")
    return ReportFigure(f"torques-tf{tf:g}-{scenario}", f"Closed-loop torques ({_case(tf, scenario)})",
                        "u = u_ff + K(t) e (Eq. 13), sampled with zero-order hold.", fig)


def _scheduled_runs(ts: pd.DataFrame, summary: pd.DataFrame | None) -> set:
    """Runs whose gain is time-scheduled: from the summary's controller kind, else from a varying K_θ."""
    if summary is not None and {"run", "controller_kind"} <= set(summary.columns):
        return set(summary.loc[summary["controller_kind"] == "scheduled", "run"])
    kp = ts[ts["variable"] == "Kp"]
    spread = kp.groupby("run")["value"].agg(lambda v: float(np.ptp(v)) if len(v) else 0.0)
    return set(spread[spread > 1e-12].index)


def gain_figure(ts: pd.DataFrame, summary: pd.DataFrame | None = None) -> ReportFigure | None:
    """Eq. (13) feedback gains: the scheduled k(t) of each run that uses it (Figs. 4, 25), constant gains as levels.

    Top: position gain K_θ(t) (for K = k(t)[I, ratio I] every joint has k(t)); bottom: velocity gain K_θ'(t).
    """
    g = ts[ts["variable"].isin(["Kp", "Kd"])]
    if g.empty:
        return None
    if "run" not in g.columns:
        g = g.assign(run=g["planner"].astype(str) + "-" + g["tf_s"].astype(str) + "-" + g["scenario"].astype(str))
    sched = _scheduled_runs(g, summary)
    fig, axes = _fig(2, height=2.4)
    varying = g[g["run"].isin(sched) & (g["index"] == 1)]
    labels = [f"{p}, t_f = {tf:g} s ({sc})" for p, tf, sc in zip(varying["planner"], varying["tf_s"],
                                                                  varying["scenario"])]
    colors = _colors(labels)
    for (run, planner, tf, sc), gr in varying.groupby(["run", "planner", "tf_s", "scenario"], sort=False):
        lab = f"{planner}, t_f = {tf:g} s ({sc})"
        for ax, var in ((axes[0, 0], "Kp"), (axes[1, 0], "Kd")):
            d = gr[gr["variable"] == var].sort_values("t")
            ax.plot(d["t"], d["value"], color=colors[lab], lw=1.3, label=f"k(t): {lab}" if var == "Kp" else None)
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
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, ncol=2, loc="best")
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
    fig, axes = _fig(1, height=3.2)
    ax = axes[0, 0]
    ok = s["e2"].notna()
    ax.semilogy(s["tf_s"][ok], s["e2"][ok], "o-", ms=2.5, lw=1.0, color=_PALETTE[0], label="|e|² (quintic)")
    if "e2_envelope" in s and s["e2_envelope"].notna().any():
        ax.semilogy(s["tf_s"], s["e2_envelope"], "--", lw=1.0, color="0.4", label="upper envelope")
    bad = s[s["status"] != "success"]
    if not bad.empty:
        ymax = float(np.nanmax(s["e2"])) if ok.any() else 1.0
        ax.semilogy(bad["tf_s"], np.full(len(bad), ymax), "x", color="r", label="recursion diverged/failed")
    info = meta.get("sweep", {}) or {}
    crit = info.get("critical_tf")
    if crit is not None:
        ax.axvline(crit, color=_PALETTE[1], lw=1.2, label=f"critical t_f = {crit:g} s")
    thr = info.get("threshold")
    if thr is not None:
        ax.axhline(thr, color=_PALETTE[1], lw=0.8, ls=":", label=f"threshold {thr:.3g}")
    ax.set_xlabel("t_f [s]")
    ax.set_ylabel("|e|²")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.suptitle("Initial elastic error of the backward recursion against t_f")
    crit_txt = f" The criterion puts the critical t_f at {crit:g} s." if crit is not None else ""
    return ReportFigure("e2", "|e|² against t_f (Fig. 3)",
                        "Squared norm of the desired initial elastic state (Q_d(t0), Q_d'(t0)) of the quintic, from "
                        "the backward recursion (Eq. 11-12)." + crit_txt, fig)


def sweep_comparison_figure(sweep: pd.DataFrame) -> ReportFigure | None:
    """Residual vibration and final joint error of the sweep planners across t_f."""
    s = sweep[sweep["series"] != "e2"] if "series" in sweep else pd.DataFrame()
    if s.empty or "residual_peak_m" not in s:
        return None
    fig, axes = _fig(2, height=2.6)
    colors = _colors(s["series"])
    for series, g in s.groupby("series", sort=False):
        g = g.sort_values("tf_s")
        good = g["status"] == "success"
        for ax, col, scale in ((axes[0, 0], "residual_peak_m", 1e3), (axes[1, 0], "final_error_rad", 1.0)):
            y = pd.to_numeric(g[col], errors="coerce") * scale
            ax.semilogy(g["tf_s"][good], y[good], "o-", ms=3, lw=1.0, color=colors[series], label=series)
            bad = ~good & y.notna()
            if bad.any():
                ax.semilogy(g["tf_s"][bad], y[bad], "x", ms=5, color=colors[series])
    axes[0, 0].set_ylabel("residual peak tip [mm]")
    axes[1, 0].set_ylabel("|Θ(t_f) − Θ_f| [rad]")
    axes[1, 0].set_xlabel("t_f [s]")
    for ax in axes[:, 0]:
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7, ncol=3)
    where = []
    for col, what in (("scenario", "plant"), ("controller", "controller")):
        if col in s.columns and s[col].notna().any():
            where.append(f"{', '.join(map(str, dict.fromkeys(s[col].dropna())))} {what}")
    fig.suptitle("Planners across the t_f sweep" + (f" ({'; '.join(where)})" if where else ""))
    return ReportFigure("sweep-planners", "Planners across the t_f sweep",
                        "Closed-loop peak residual tip deflection in [t_f, t_f + t_after] and final joint error for "
                        "each planner of the sweep, each planned afresh at every t_f (crosses: runs that blew up or "
                        "failed)" + (f"; {'; '.join(where)}" if where else "") + ".", fig)


def plans_figure(plans: pd.DataFrame) -> ReportFigure | None:
    """Optimal joint trajectories for several m, with the quintic (Fig. 18)."""
    if plans.empty:
        return None
    opt = plans[plans["kind"].isin(["optimal", "collocation"])]
    if opt.empty:
        return None
    tf = float(opt["tf_s"].iloc[0])
    g = plans[(plans["tf_s"] == tf) & plans["kind"].isin(["optimal", "collocation", "quintic"])]
    n = int(g["joint"].max())
    fig, axes = _fig(n)
    curves = []
    for (planner, kind, m), gp in g.groupby(["planner", "kind", "m"], sort=False, dropna=False):
        J = gp["J"].iloc[0]
        if kind == "quintic":
            lab = planner if planner == "quintic" else f"{planner} (quintic)"
        else:
            lab = f"{planner}, m = {int(m)}" if m == m else planner
        if J == J and J is not None:
            lab += f", J = {J:.2e}"
        curves.append((lab, gp))
    colors = _colors([c[0] for c in curves])
    for i in range(n):
        ax = axes[i, 0]
        for lab, gp in curves:
            d = gp[gp["joint"] == i + 1].sort_values("t")
            ax.plot(d["t"], d["theta"], lw=1.1, color=colors[lab], label=lab,
                    ls="--" if "quintic" in lab else "-")
        ax.set_ylabel(f"θ{i + 1} [rad]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"Optimal joint trajectories (Eq. 15-16), t_f = {tf:g} s")
    return ReportFigure("plans", f"Optimal trajectories for several m (t_f = {tf:g} s)",
                        "Joint trajectories minimising J (Eq. 14) for several numbers m of free coefficients per "
                        "joint, against the quintic (dashed) (Fig. 18).", fig)


def build_figures(res: StudyResults) -> list[ReportFigure]:
    """All figures the saved results allow, in report order."""
    import matplotlib

    out: list[ReportFigure] = []
    with matplotlib.rc_context(_STYLE):
        ts = res.timeseries
        if not ts.empty:
            ts = ts.assign(line=line_labels(ts))
            for (tf, scenario), g in ts.groupby(["tf_s", "scenario"], sort=False):
                out += [joint_motion_figure(g, float(tf), str(scenario)),
                        tip_deflection_figure(g, float(tf), str(scenario)),
                        torque_figure(g, float(tf), str(scenario))]
            gf = gain_figure(ts, res.summary)
            if gf is not None:
                out.append(gf)
        for fn in (lambda: plans_figure(res.plans), lambda: e2_figure(res.sweep, res.metadata),
                   lambda: sweep_comparison_figure(res.sweep)):
            f = fn()
            if f is not None:
                out.append(f)
    return out


def summary_columns(df: pd.DataFrame) -> list[tuple[str, str]]:
    """(column, header) pairs of the report's summary table, those present in ``df``."""
    cols = [("planner", "planner"), ("kind", "kind"), ("scenario", "scenario"), ("controller", "controller, T_s"),
            ("tf_s", "t_f [s]"), ("status", "status")]
    n = 1
    while f"residual_peak_tip{n}_m" in df.columns:
        cols.append((f"residual_peak_tip{n}_m", f"residual tip {n} [m]"))
        n += 1
    cols += [("final_error_rad", "|Θ(t_f)−Θ_f| [rad]")]
    k = 1
    while f"peak_u{k}_Nm" in df.columns:
        cols.append((f"peak_u{k}_Nm", f"peak |u{k}| [N m]"))
        k += 1
    cols += [("e2", "|e|²"), ("J", "J (Eq. 14)"), ("solver_status", "solver"), ("plan_seconds", "plan [s]"),
             ("run_seconds", "run [s]"), ("valid", "valid"), ("warnings", "warnings")]
    return [(c, h) for c, h in cols if c in df.columns]


_DEFLECTION = re.compile(r"tip deflection reaches ([0-9.eE+\-]+) of the link length")
_TAGS = (("stopped before", "stopped"), ("saturated", "u sat."), ("sampled closed loop", "ρ ≥ 1"),
         ("zero-order-hold stability", "T_s bound"), ("did not converge", "no conv."), ("diverged", "diverged"),
         ("blow-up", "blow-up"))


def warning_flag(v) -> str:
    """Short flag for a warnings cell, e.g. "⚠ 15.7 % L" (peak tip deflection / link length), "⚠ ρ ≥ 1".

    Empty string when there is no warning; the full text belongs in a tooltip and a list.
    """
    text = format_value(v)
    if text == "-":
        return ""
    tags: list[str] = []
    ratios = [float(m.group(1)) for m in _DEFLECTION.finditer(text)]
    if ratios:
        tags.append(f"{100 * max(ratios):.3g} % L")
    tags += [tag for key, tag in _TAGS if key in text]
    return "⚠ " + (", ".join(tags) if tags else "warning")


def run_label(rec: dict) -> str:
    """Readable name of a summary row: planner, scenario, controller (when present) and t_f."""
    bits = [str(rec.get("planner")), f"{rec.get('scenario')} plant"]
    if format_value(rec.get("controller")) != "-":
        bits.append(f"{rec.get('controller')} controller")
    tf = rec.get("tf_s")
    return ", ".join(bits) + (f", t_f = {tf:g} s" if isinstance(tf, (int, float)) else "")


def cell_text(rec: dict, column: str) -> str:
    """Summary-table cell of ``column`` for a row; the controller is shown with its period ("paper, 2 ms")."""
    if column == "controller":
        name = format_value(rec.get("controller"))
        ts = rec.get("sample_period_s")
        if isinstance(ts, (int, float)) and math.isfinite(ts):
            return f"{name}, {1e3 * ts:g} ms"
        return name if "sample_period_s" not in rec or name == "-" else f"{name}, continuous"
    return format_value(rec.get(column))


def format_value(v) -> str:
    """Table cell text: 3 significant digits for floats, '-' for missing."""
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(float(v)):
            return "-"
        return f"{float(v):.3g}"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    s = str(v)
    return "-" if s in ("nan", "None", "") else s
