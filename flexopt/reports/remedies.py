"""The remedies table and figure of the report (issue 11), from ``remedies.csv`` only.

* :func:`remedies_display` -- the table (a :class:`~flexopt.reports.base.DisplayTable`, registered as the
  display table "remedies" by :func:`remedies_table`, shared by the HTML, the PDF and the CLI): per t_f and
  remedy (every planner x controller, the plans adapted after 1, 2, ... runs) the residual tip on the nominal
  plant, on the disturbed plant and the Monte Carlo p90, the peak torque and its ratio to the method's, and the
  reason codes of the values that are missing;
* :func:`remedies_figure` -- one bar figure (registered with
  :func:`~flexopt.reports.base.report_figure`, in the robustness section, just before the sensitivity
  curves): the three residuals of every remedy, one panel per t_f, log scale.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..numerics.values import as_float
from ..studies.results import StudyResults
from .base import (DisplayTable, ReportFigure, format_value, new_figure, outside_legend, register_display_table,
                   report_figure)
from .style import PLANT_COLORS, reason_text

__all__ = ["remedies_display", "remedies_table", "asked_for", "REMEDIES_TITLE", "remedies_figure", "remedy_labels",
           "REMEDIES_NOTE"]

REMEDIES_NOTE = (
    "Peak residual tip deflection over [t_f, t_f + t_after] (largest link, mm). Planner rows: the study's plan "
    "(planned on the nominal model) run on the nominal plant and on the disturbed plant (summary rows), and its "
    "p90 over the Monte Carlo plants of [robustness.monte_carlo] (the robustness part, with the [robustness] "
    "controller only). adapted-k: the method re-planned on the model identified on the disturbed plant after k "
    "runs, then run on the disturbed plant (run k + 1 of the adaptation), on the nominal plant and on the same "
    "Monte Carlo plants. peak |u|: the largest peak torque on the nominal plant; × method: the largest per-joint "
    "ratio of the peak torques to the method's (same t_f, controller). missing: why a value is '-' "
    "(the reason codes of remedies.csv's missing column, flexopt.studies.tables.REMEDY_REASONS).")

_BARS = (("nominal_residual_mm", "nominal plant", PLANT_COLORS["nominal"]),
         ("disturbed_residual_mm", "disturbed plant", PLANT_COLORS["disturbed"]),
         ("mc_p90_mm", "Monte Carlo p90", PLANT_COLORS["monte_carlo"]))



#: the remedies table's title
REMEDIES_TITLE = "Remedies: residual tip on the nominal plant, the disturbed plant and the Monte Carlo plants"


def remedy_labels(df: pd.DataFrame) -> pd.Series:
    """A row's name: the remedy, and its controller when the table holds several."""
    if "controller" in df.columns and df["controller"].nunique(dropna=True) > 1:
        return df["remedy"].astype(str) + " · " + df["controller"].astype(str)
    return df["remedy"].astype(str)


def _text(v) -> str:
    s = format_value(v)
    return "-" if s in ("nan", "NaN") else s


def remedies_display(df: pd.DataFrame | None) -> DisplayTable | None:
    """The remedies table (``remedies.csv``) for the HTML, the PDF and the CLI; None when there is none."""
    if df is None or df.empty or "remedy" not in df.columns:
        return None
    headers = ["remedy", "t_f [s]", "controller", "nominal [mm]", "disturbed [mm]", "MC p90 [mm]", "MC plants",
               "peak |u| [N m]", "× method", "status (nom./dist.)", "missing"]
    rows = []
    for r in df.to_dict("records"):
        plants = as_float(r.get("mc_plants"))
        failed = as_float(r.get("mc_failed"))
        mc_n = "-" if not math.isfinite(plants) else (
            f"{int(plants)}" + (f" ({int(failed)} failed)" if math.isfinite(failed) and failed > 0 else ""))
        rows.append([str(r["remedy"]), _text(r.get("tf_s")), _text(r.get("controller")),
                     _text(as_float(r.get("nominal_residual_mm"))), _text(as_float(r.get("disturbed_residual_mm"))),
                     _text(as_float(r.get("mc_p90_mm"))), mc_n, _text(as_float(r.get("peak_u_Nm"))),
                     _text(as_float(r.get("peak_u_ratio"))),
                     f"{_text(r.get('nominal_status'))}/{_text(r.get('disturbed_status'))}",
                     reason_text(r.get("missing"))])
    return DisplayTable("remedies", REMEDIES_TITLE, headers, rows, REMEDIES_NOTE, text_columns=(0, 2, 9, 10))


def asked_for(df: pd.DataFrame | None) -> bool:
    """Whether the study asked for a remedy: the table holds an adapted plan (``[adapt]``); without one it
    would repeat the headline and the Monte Carlo table, and the report leaves it out."""
    return df is not None and not df.empty and "source" in df.columns and bool((df["source"] == "adapt").any())


@register_display_table("remedies", REMEDIES_TITLE, section="remedies", order=40)
def remedies_table(res: StudyResults) -> DisplayTable | None:
    """The remedies table of the saved results (:func:`remedies_display` of ``remedies.csv``), when the study
    asked for a remedy (:func:`asked_for`)."""
    return remedies_display(res.remedies) if asked_for(res.remedies) else None


def remedies_figure(df: pd.DataFrame) -> ReportFigure | None:
    """Bars of the nominal, disturbed and Monte Carlo p90 residual of every remedy, one panel per t_f."""
    if df is None or df.empty or "remedy" not in df.columns:
        return None
    df = df.assign(label=remedy_labels(df))
    tfs = sorted(pd.to_numeric(df["tf_s"]).unique(), reverse=True)
    n_max = max(int((df["tf_s"] == tf).sum()) for tf in tfs)
    fig, axes = new_figure(len(tfs), 1, height=2.6, width=max(7.5, 0.75 * n_max + 2.0), sharex=False)
    width = 0.27
    for k, tf in enumerate(tfs):
        ax = axes[k, 0]
        g = df[df["tf_s"] == tf].reset_index(drop=True)
        x = np.arange(len(g))
        for j, (col, lab, color) in enumerate(_BARS):
            y = pd.to_numeric(g[col], errors="coerce").to_numpy(float) if col in g.columns else np.full(len(g), np.nan)
            ok = np.isfinite(y) & (y > 0)
            ax.bar(x[ok] + (j - 1) * width, y[ok], width, color=color, label=lab if k == 0 else None)
            if (~ok).any():  # a missing value is marked, not silently left out
                ax.plot(x[~ok] + (j - 1) * width, np.full((~ok).sum(), 0.03), ls="none", marker="x", ms=4,
                        color=color, transform=ax.get_xaxis_transform(), label="_missing")
        ax.set_yscale("log")
        vals = pd.to_numeric(pd.concat([g[c] for c, _, _ in _BARS if c in g.columns]), errors="coerce").to_numpy(float)
        vals = vals[np.isfinite(vals) & (vals > 0)]
        if vals.size:  # headroom for the legend
            ax.set_ylim(float(vals.min()) / 2.0, float(vals.max()) * 10.0)
        ax.set_xticks(x)
        ax.set_xticklabels(g["label"], rotation=20, ha="right", fontsize=7)
        ax.set_ylabel("residual tip [mm]")
        ax.set_title(f"t_f = {tf:g} s", fontsize=9)
        ax.grid(alpha=0.3, axis="y", which="both")
    outside_legend(fig, axes)
    fig.suptitle("Remedies: residual tip per plan")
    return ReportFigure("remedies-bars", "Remedies: residual tip per plan",
                        "Peak residual tip deflection (log scale, mm) of every remedy on the nominal plant, the "
                        "disturbed plant and the p90 over the Monte Carlo plants (table 'Remedies'); a cross at "
                        "the bottom: a value that is missing (the table's 'missing' column says why).", fig)


@report_figure(58, "remedies", section="robustness")
def _remedies(res: StudyResults) -> ReportFigure | None:
    return remedies_figure(res.remedies) if asked_for(res.remedies) else None
