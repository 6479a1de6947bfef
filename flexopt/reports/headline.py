"""The report's headline: per t_f, every planner x controller's residual tip, its ratio to the baseline, valid
or not and the peak torque -- the answer before the details (from ``summary.csv`` only).

Registered as the display table "headline" (section "headline": the HTML draws it first, the PDF on its
first page, both followed by the t_f-sweep figure).  The study's method and baseline are the study's own
(``study_role`` of a ``[[planners]]`` entry, else the first planner of each role:
:func:`~flexopt.reports.style.study_roles`), never guessed from a planner's name.
"""

from __future__ import annotations

import math

import pandas as pd

from ..numerics.values import as_float
from ..studies.results import StudyResults
from .base import DisplayTable, format_value, register_display_table
from .figures import warning_flag
from .style import MM, study_roles

__all__ = ["headline_table", "HEADLINE_TITLE", "loops_line"]

HEADLINE_TITLE = "Headline: residual vibration after t_f"


def _scenarios(df: pd.DataFrame) -> list[str]:
    order = list(dict.fromkeys(df["scenario"].astype(str)))
    return sorted(order, key=lambda s: (s != "nominal", order.index(s)))


def _peak_u(rec: dict) -> str:
    vals = []
    k = 1
    while f"peak_u{k}_Nm" in rec:
        vals.append(as_float(rec.get(f"peak_u{k}_Nm")))
        k += 1
    return ", ".join(format_value(v) for v in vals) if any(math.isfinite(v) for v in vals) else "-"


def _residual_mm(rec: dict | None) -> float:
    return MM * as_float(rec.get("residual_peak_m")) if rec is not None else math.nan


def loops_line(df: pd.DataFrame) -> str:
    """The one line that says which loop the runs were simulated on (the ``loop`` column of summary.csv): one
    loop for every run, or the loop of each controller's runs."""
    if "loop" not in df.columns or df.empty:
        return ""
    per = {str(c): str(v) for c, v in df[["controller", "loop"]].drop_duplicates().itertuples(index=False)}
    loops = sorted(set(per.values()))
    if len(loops) == 1:
        return f"Simulated on the {loops[0]} loop."
    return "Simulated on: " + "; ".join(f"{c}, the {v} loop" for c, v in per.items()) + "."


def headline_rows(res: StudyResults) -> tuple[list[str], list[list[str]], list[str], dict]:
    """Headers, rows, row classes and the method / baseline names of the headline table."""
    df = res.summary
    roles = study_roles(res.metadata)
    method, baseline = roles.get("method"), roles.get("baseline")
    scenarios = _scenarios(df)
    headers = ["t_f [s]", "planner", "controller"]
    for sc in scenarios:
        headers += [f"residual tip, {sc} plant [mm]"]
        if baseline is not None:
            headers += [f"ratio to {baseline} [–]"]
    headers += ["valid", f"peak |u_i|, {scenarios[0]} plant [N m]"]
    recs = df.to_dict("records")
    by = {(float(r["tf_s"]), str(r["planner"]), str(r["controller"]), str(r["scenario"])): r for r in recs}
    planners = [p for p in dict.fromkeys(str(r["planner"]) for r in recs)]
    order = {p.get("name"): i for i, p in enumerate(res.metadata.get("planners") or [])}
    planners.sort(key=lambda p: order.get(p, len(order)))
    controllers = list(dict.fromkeys(str(r["controller"]) for r in recs))
    rows, css = [], []
    for tf in sorted({float(r["tf_s"]) for r in recs}, reverse=True):
        first = True
        for planner in planners:
            for ctrl in controllers:
                runs = [by.get((tf, planner, ctrl, sc)) for sc in scenarios]
                if not any(runs):
                    continue
                name = planner + (" (method)" if planner == method else " (baseline)" if planner == baseline else "")
                row = [f"{tf:g}" if first else "", name, ctrl]
                for sc, run in zip(scenarios, runs):
                    r_mm = _residual_mm(run)
                    row.append(format_value(r_mm) if run is not None and run.get("status") == "success" else (
                        "-" if run is None else str(run.get("status"))))
                    if baseline is not None:
                        ref = by.get((tf, baseline, ctrl, sc)) or next(
                            (by.get((tf, baseline, c, sc)) for c in controllers if by.get((tf, baseline, c, sc))), None)
                        ratio = r_mm / _residual_mm(ref) if ref is not None and _residual_mm(ref) > 0 else math.nan
                        row.append(format_value(ratio))
                present = [r for r in runs if r is not None]
                valid = all(r.get("valid") is True for r in present)
                flags = "; ".join(dict.fromkeys(f for f in (warning_flag(r) for r in present) if f))
                row.append("yes" if valid else ("no" + (f": {flags}" if flags else "")))
                lead = next(r for r in runs if r is not None)
                row.append(_peak_u(lead))
                rows.append(row)
                css.append(" ".join(c for c in (("first" if first else ""),
                                                ("method" if planner == method else
                                                 "baseline" if planner == baseline else ""),
                                                ("" if valid else "invalid")) if c))
                first = False
    return headers, rows, css, {"method": method, "baseline": baseline}


@register_display_table("headline", HEADLINE_TITLE, section="headline", order=0)
def headline_table(res: StudyResults) -> DisplayTable | None:
    """The headline table of the saved results (None without closed-loop runs)."""
    df = res.summary
    if df.empty or not {"planner", "controller", "scenario", "tf_s", "residual_peak_m"} <= set(df.columns):
        return None
    headers, rows, css, roles = headline_rows(res)
    t_after = pd.to_numeric(df.get("t_after_s"), errors="coerce").dropna() if "t_after_s" in df else pd.Series()
    window = f"[t_f, t_f + {float(t_after.iloc[0]):g} s]" if len(t_after) else "[t_f, t_f + t_after]"
    note = (f"Residual tip: the peak tip deflection |w_i(L_i)| of the largest link over {window}, in mm. "
            + (f"Ratio: to the baseline {roles['baseline']} at the same t_f on the same plant (same controller "
               "when it runs one). " if roles["baseline"] else "")
            + (f"The study's method: {roles['method']}. " if roles["method"] else "")
            + "valid: every run within the model's validity (⚠ flags: see the summary's warnings). "
            + loops_line(df))
    return DisplayTable("headline", HEADLINE_TITLE, headers, rows, note,
                        text_columns=(1, 2, len(headers) - 2), row_css=css)
