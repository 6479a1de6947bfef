"""Report figures and tables of the robustness analysis, from the saved tables only.

Figures (registered with :func:`~flexopt.reports.base.report_figure`):

* one sensitivity figure per plant parameter (``sensitivity.csv``): the
  residual against the parameter, every planner overlaid, one column per t_f;
  top: the peak residual (mm) with the absolute tolerance band shaded; bottom:
  the percentage of the reference run on the same plant, with the relative
  tolerance band shaded;
* the 2-D map (``sensitivity_map.csv``): the peak residual over the grid, one
  panel per planner, the tolerance contour drawn;
* the Monte Carlo (``monte_carlo.parquet``): the ECDF and the histogram of the
  peak residual per planner, one figure per t_f, the tolerance drawn.

Tables (:func:`robustness_tables`, registered as the display table "robustness"
by :func:`robustness_display`, drawn by the HTML and the PDF):
the insensitivity widths per planner x t_f (one column pair per parameter) and
the Monte Carlo percentiles per planner x t_f, from ``robustness.csv``.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..numerics.values import finite_or_none
from ..studies.results import StudyResults
from .base import (DisplayTable, ReportFigure, format_value, new_figure, outside_legend, register_display_table,
                   report_figure)
from .style import MM, StudyStyle, study_style

__all__ = ["sensitivity_figure", "map_figure", "monte_carlo_figure", "robustness_tables", "robustness_display",
           "DisplayTable"]


_TOL_COLOR = "0.35"


def _mm(v) -> np.ndarray:
    return MM * np.asarray(v, float)


def _tol(df: pd.DataFrame, column: str) -> float | None:
    if column not in df.columns:
        return None
    v = pd.to_numeric(df[column], errors="coerce").dropna()
    return float(v.iloc[0]) if len(v) else None


def _ref_name(df: pd.DataFrame) -> str:
    return str(df["reference"].dropna().iloc[0]) if "reference" in df.columns and df["reference"].notna().any() \
        else "reference"


def _positive(y: np.ndarray) -> np.ndarray:
    """Values for a log axis: non-positive and non-finite values are not drawn."""
    y = np.asarray(y, float).copy()
    y[~np.isfinite(y) | (y <= 0)] = np.nan
    return y


def _tolerance_band(ax, tol: float | None, curves: list) -> None:
    """Shade [bottom of the axis, tol] on a log axis (limits from the curves, not from the span)."""
    vals = np.concatenate([np.asarray(c, float) for c in curves]) if curves else np.zeros(0)
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if tol is None:
        return
    lo = min(float(vals.min()) if vals.size else tol, tol) / 3.0
    hi = max(float(vals.max()) if vals.size else tol, tol) * 3.0
    ax.axhspan(lo, tol, color=_TOL_COLOR, alpha=0.15, lw=0)
    ax.axhline(tol, color=_TOL_COLOR, lw=0.9)
    ax.set_ylim(lo, hi)


def sensitivity_figure(df: pd.DataFrame, parameter: str, style: StudyStyle | None = None) -> ReportFigure | None:
    """The residual against one parameter: every planner, one column per t_f, absolute and relative tolerances."""
    g = df[df["parameter"] == parameter]
    if g.empty:
        return None
    tfs = sorted(g["tf_s"].unique(), reverse=True)
    fig, axes = new_figure(2, len(tfs), height=2.4, width=max(7.5, 3.9 * len(tfs) + 1.5), sharex=False)
    style = style or StudyStyle()
    tol_pct, tol_mm = _tol(g, "tolerance_pct"), _tol(g, "tolerance_mm")
    for k, tf in enumerate(tfs):
        top, bottom = axes[0, k], axes[1, k]
        gt = g[g["tf_s"] == tf]
        seen: dict = {top: [], bottom: []}
        for planner, gp in gt.groupby("planner", sort=False):
            gp = gp.sort_values("value")
            x = gp["value"].to_numpy(float)
            kw = {"color": style.color(planner), "lw": 1.3, "ls": "--" if bool(gp["is_reference"].iloc[0]) else "-"}
            for ax, y in ((top, _positive(_mm(gp["residual_peak_m"]))), (bottom, _positive(gp["pct_peak"]))):
                ax.plot(x, y, label=planner, **kw)
                seen[ax].append(y)
        nominal = float(gt["nominal"].iloc[0])
        for ax, tol in ((top, tol_mm), (bottom, tol_pct)):
            ax.axvline(nominal, color="0.5", lw=0.8, ls=":")
            ax.set_yscale("log")
            ax.grid(alpha=0.3, which="both")
            _tolerance_band(ax, tol, seen[ax])
        top.set_title(f"t_f = {tf:g} s", fontsize=9)
        top.set_ylabel("residual tip [mm]")
        bottom.set_ylabel(f"% of {_ref_name(gt)}")
        bottom.set_xlabel(f"{parameter} [–]")
    outside_legend(fig, axes)
    fig.suptitle(f"Sensitivity to {parameter}")
    tols = ([f"{format_value(tol_mm)} mm absolute"] if tol_mm is not None else []) + (
        [f"{format_value(tol_pct)} % of the reference"] if tol_pct is not None else [])
    tol_txt = f"the shaded bands are the tolerances ({', '.join(tols)})" if tols else "no tolerance declared"
    return ReportFigure(f"sensitivity-{parameter}", f"Sensitivity to {parameter}",
                        f"Peak residual tip deflection over [t_f, t_f + t_after] (top, mm) and as a percentage of the "
                        f"{_ref_name(g)} run on the same plant (bottom), against {parameter}, other parameters at "
                        f"the base plant; dotted: the nominal value; dashed: the reference itself; gaps: failed runs; "
                        f"{tol_txt}. "
                        "The insensitivity width is the band around the nominal where a curve stays in the shaded "
                        "region (table 'Insensitivity widths').", fig)


def map_figure(df: pd.DataFrame, tf: float) -> ReportFigure | None:
    """The peak residual over the 2-D grid, one panel per planner, with the tolerance contour."""
    g = df[df["tf_s"] == tf]
    if g.empty:
        return None
    planners = list(dict.fromkeys(g["planner"]))
    ncols = min(3, len(planners))
    nrows = int(math.ceil(len(planners) / ncols))
    fig, axes = new_figure(nrows, ncols, height=2.6, width=3.2 * ncols + 1.0, sharex=False)
    tol_mm, tol_pct = _tol(g, "tolerance_mm"), _tol(g, "tolerance_pct")
    res = _mm(g["residual_peak_m"])
    finite = res[np.isfinite(res) & (res > 0)]
    vmin, vmax = (float(np.min(finite)), float(np.max(finite))) if finite.size else (1e-3, 1.0)
    from matplotlib.colors import LogNorm

    norm = LogNorm(vmin=vmin, vmax=max(vmax, vmin * 1.0001))
    mesh = None
    xp, yp = str(g["x_parameter"].iloc[0]), str(g["y_parameter"].iloc[0])
    for i, planner in enumerate(planners):
        ax = axes[i // ncols, i % ncols]
        gp = g[g["planner"] == planner].sort_values(["x", "y"])
        xs, ys = np.unique(gp["x"].to_numpy(float)), np.unique(gp["y"].to_numpy(float))
        Z = _mm(gp["residual_peak_m"]).reshape(xs.size, ys.size).T
        Z = np.where(np.isfinite(Z) & (Z > 0), Z, np.nan)
        mesh = ax.pcolormesh(xs, ys, Z, norm=norm, cmap="viridis", shading="nearest")
        level, what = (tol_mm, Z) if tol_mm is not None else (tol_pct, gp["pct_peak"].to_numpy(float)
                                                              .reshape(xs.size, ys.size).T)
        if level is not None and np.nanmin(what) < level < np.nanmax(what):
            ax.contour(xs, ys, what, levels=[level], colors="w", linewidths=1.2)
        if "x_nominal" in gp.columns:
            ax.plot([float(gp["x_nominal"].iloc[0])], [float(gp["y_nominal"].iloc[0])], marker="+", color="r", ms=9)
        ax.set_title(planner, fontsize=9)
        ax.set_xlabel(xp)
        ax.set_ylabel(yp)
    for j in range(len(planners), nrows * ncols):
        axes[j // ncols, j % ncols].axis("off")
    if mesh is not None:
        fig.colorbar(mesh, ax=axes.ravel().tolist(), label="residual tip [mm]")
    fig.suptitle(f"Residual over {xp} × {yp}, t_f = {tf:g} s")
    tol = f"{format_value(tol_mm)} mm" if tol_mm is not None else f"{format_value(tol_pct)} % of the reference"
    return ReportFigure(f"map-tf{tf:g}", f"Sensitivity map {xp} × {yp} (t_f = {tf:g} s)",
                        f"Peak residual tip deflection (log colour scale, mm) over the grid; white: the tolerance "
                        f"contour ({tol}); red cross: the nominal plant; blank cells: failed runs.", fig)


def _ecdf(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = v.size
    fin = np.sort(v[np.isfinite(v)])
    return fin, np.arange(1, fin.size + 1) / max(n, 1)


def monte_carlo_figure(df: pd.DataFrame, tf: float, style: StudyStyle | None = None) -> ReportFigure | None:
    """ECDF and histogram of the peak residual of every planner over the Monte Carlo plants at one t_f."""
    g = df[df["tf_s"] == tf]
    if g.empty:
        return None
    fig, axes = new_figure(1, 2, height=3.0, width=11.0, sharex=False)
    ecdf, hist = axes[0, 0], axes[0, 1]
    style = style or StudyStyle()
    colors = {p: style.color(p) for p in dict.fromkeys(g["planner"])}
    tol_mm = _tol(g, "tolerance_mm")
    allv = _mm(g["residual_peak_m"])
    allv = allv[np.isfinite(allv) & (allv > 0)]
    bins = np.geomspace(allv.min(), allv.max() * 1.0001, 40) if allv.size > 1 else 20
    n_plants = 0
    for planner, gp in g.groupby("planner", sort=False):
        v = _mm(gp["residual_peak_m"])
        v[gp["status"].astype(str).to_numpy() != "success"] = np.inf
        n_plants = len(v)
        failed = int(np.sum(~np.isfinite(v)))
        x, y = _ecdf(v)
        lab = planner + (f" ({failed} failed)" if failed else "")
        ls = "--" if bool(gp["is_reference"].iloc[0]) else "-"
        ecdf.step(x, y, where="post", color=colors[planner], lw=1.3, ls=ls, label=lab)
        hist.hist(v[np.isfinite(v) & (v > 0)], bins=bins, histtype="step", color=colors[planner], lw=1.2, ls=ls,
                  label="_" + lab)
    for ax in (ecdf, hist):
        ax.set_xscale("log")
        ax.set_xlabel("peak residual tip [mm]")
        ax.grid(alpha=0.3, which="both")
        if tol_mm is not None:
            ax.axvline(tol_mm, color=_TOL_COLOR, lw=1.0)
    for q in (0.5, 0.9, 0.99):
        ecdf.axhline(q, color="0.6", lw=0.6, ls=":")
    ecdf.set_ylabel("fraction of plants ≤ x")
    ecdf.set_ylim(0, 1.02)
    hist.set_ylabel("plants")
    outside_legend(fig, axes)
    fig.suptitle(f"Monte Carlo over {n_plants} plants, t_f = {tf:g} s")
    tol = f"; grey line: the tolerance {format_value(tol_mm)} mm" if tol_mm is not None else ""
    return ReportFigure(f"monte-carlo-tf{tf:g}", f"Monte Carlo (t_f = {tf:g} s)",
                        "Empirical CDF (left; dotted: the median, p90 and p99 levels) and histogram (right) of the "
                        f"peak residual tip deflection over the same {n_plants} seeded plants for every planner{tol}. "
                        "Failed plants (blow-up, integrator failure) are counted at +inf: the ECDF then stays "
                        "below 1.",
                        fig)


@report_figure(60, "sensitivity", section="robustness")
def _sensitivity(res: StudyResults) -> list[ReportFigure]:
    df = res.sensitivity
    if df.empty:
        return []
    style = study_style(res.metadata)
    return [f for f in (sensitivity_figure(df, p, style) for p in dict.fromkeys(df["parameter"])) if f is not None]


@report_figure(62, "sensitivity_map", section="robustness")
def _map(res: StudyResults) -> list[ReportFigure]:
    df = res.sensitivity_map
    if df.empty:
        return []
    return [f for f in (map_figure(df, tf) for tf in sorted(df["tf_s"].unique(), reverse=True)) if f is not None]


@report_figure(64, "monte_carlo", section="robustness")
def _monte_carlo(res: StudyResults) -> list[ReportFigure]:
    df = res.monte_carlo
    if df.empty:
        return []
    style = study_style(res.metadata)
    return [f for f in (monte_carlo_figure(df, tf, style) for tf in sorted(df["tf_s"].unique(), reverse=True))
            if f is not None]


# ----------------------------------------------------------------------------- tables
def _width(rec: dict, tag: str) -> str:
    w = rec.get(f"width_{tag}")
    if w is None or (isinstance(w, float) and not math.isfinite(w)):
        return "-"
    if float(w) == 0.0:
        return "0 (out at nominal)"
    txt = f"{float(w):.3g}"
    return ("≥ " + txt) if bool(rec.get(f"clipped_{tag}")) else txt



def robustness_tables(df: pd.DataFrame) -> list[DisplayTable]:
    """The insensitivity widths and the Monte Carlo percentiles per planner x t_f (from ``robustness.csv``)."""
    if df is None or df.empty or "analysis" not in df.columns:
        return []
    out = []
    recs = [r for r in df.to_dict("records")]
    sens = [r for r in recs if r.get("analysis") == "sensitivity" and finite_or_none(r.get("n_plants"))]
    if sens:
        params = list(dict.fromkeys(r["parameter"] for r in sens))
        tol_pct = finite_or_none(sens[0].get("tolerance_pct"))
        tol_mm = finite_or_none(sens[0].get("tolerance_mm"))
        headers = ["planner", "t_f [s]", "residual at nominal [mm]", "of reference [%]"]
        for p in params:
            headers.append(f"{p}: width (≤ {format_value(tol_pct)} %) [–]")
            if tol_mm is not None:
                headers.append(f"{p}: width (≤ {format_value(tol_mm)} mm) [–]")
        rows = []
        for (planner, tf), grp in _groups(sens):
            first = grp[0]
            row = [str(planner), format_value(tf), format_value(finite_or_none(first.get("residual_nominal_mm"))),
                   format_value(finite_or_none(first.get("pct_nominal")))]
            by = {r["parameter"]: r for r in grp}
            for p in params:
                row.append(_width(by[p], "pct") if p in by else "-")
                if tol_mm is not None:
                    row.append(_width(by[p], "abs") if p in by else "-")
            rows.append(row)
        ranges = "; ".join(f"{r['parameter']} {format_value(finite_or_none(r.get('range_low')))}–"
                           f"{format_value(finite_or_none(r.get('range_high')))}"
                           for r in {r["parameter"]: r for r in sens}.values())
        out.append(DisplayTable(
            "robustness-widths", "Insensitivity widths",
            headers, rows,
            "Width of the continuous band of the parameter around its nominal value where the peak residual tip "
            "deflection stays within the tolerance: relative (% of the reference run, the rigid computed torque at "
            "the same t_f on the same plant) or absolute (mm); in the parameter's own units (a scale factor's "
            f"width 0.2 is ±10 %); 0: the nominal plant is already out of tolerance; ≥: the band reaches the end of "
            f"the range ({ranges})."))
    mc = [r for r in recs if r.get("analysis") == "monte_carlo" and finite_or_none(r.get("n_plants"))]
    if mc:
        tol_mm = finite_or_none(mc[0].get("tolerance_mm"))
        tol_pct = finite_or_none(mc[0].get("tolerance_pct"))
        headers = ["planner", "t_f [s]", "plants", "failed", "median [mm]", "p90 [mm]", "p99 [mm]", "max [mm]"]
        if tol_mm is not None:
            headers.append(f"plants > {format_value(tol_mm)} mm [–]")
        headers += ["median [%]", "p90 [%]", f"plants > {format_value(tol_pct)} % [–]"]
        rows = []
        for r in mc:
            row = [str(r["planner"]), format_value(r["tf_s"]), format_value(int(r["n_plants"])),
                   format_value(int(r["n_failed"]))]
            row += [format_value(finite_or_none(r.get(f"{q}_mm"))) for q in ("median", "p90", "p99", "max")]
            if tol_mm is not None:
                row.append(format_value(finite_or_none(r.get("fraction_above_abs"))))
            row += [format_value(finite_or_none(r.get("median_pct"))), format_value(finite_or_none(r.get("p90_pct"))),
                    format_value(finite_or_none(r.get("fraction_above_pct")))]
            rows.append(row)
        out.append(DisplayTable(
            "robustness-monte-carlo", "Monte Carlo over uncertain plants", headers, rows,
            "Peak residual tip deflection over the same seeded plants for every planner: empirical quantiles "
            "(inverted CDF), failed plants counted at +inf; '> tol': the fraction of plants above the tolerance; "
            "%: of the reference run on the same plant."))
    missing = [r for r in recs if not finite_or_none(r.get("n_plants"))]
    if missing:
        out.append(DisplayTable("robustness-missing", "Robustness: plans not analysed",
                                ["planner", "t_f [s]", "analysis", "plan status", "message"],
                                [[str(r.get("planner")), format_value(r.get("tf_s")), str(r.get("analysis")),
                                  format_value(r.get("plan_status")), format_value(r.get("message"))]
                                 for r in missing]))
    return out


@register_display_table("robustness", "Robustness tables", section="robustness", order=50)
def robustness_display(res: StudyResults) -> list[DisplayTable]:
    """The robustness tables of the saved results (:func:`robustness_tables` of ``robustness.csv``)."""
    return robustness_tables(res.robustness)


def _groups(recs: list[dict]):
    keys = list(dict.fromkeys((r["planner"], r["tf_s"]) for r in recs))
    return [(k, [r for r in recs if (r["planner"], r["tf_s"]) == k]) for k in keys]
