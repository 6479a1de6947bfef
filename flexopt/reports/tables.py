"""The report's display tables beyond the summary: each a function of the loaded results, registered once.

A table is a function ``fn(results) -> DisplayTable | list[DisplayTable] | None`` registered with
:func:`~flexopt.reports.base.register_display_table` (the registry is in :mod:`flexopt.reports.base`);
:func:`build_tables` calls every registered function in order, after importing the other table
modules (:mod:`~flexopt.reports.robustness`, :mod:`~flexopt.reports.remedies`).  The HTML, the PDF
and the CLI draw what :func:`build_tables` returns, each placing a table by its section.

This module registers the cross-checks (crosschecks.csv), the minimum-time table (mintime.csv) and the
run-to-run adaptation table (adapt.csv).
"""

from __future__ import annotations

from collections.abc import Iterable

import pandas as pd

from ..studies.results import StudyResults
from . import headline, remedies, robustness  # noqa: F401  (importing them registers the headline, the remedies and the robustness tables)
from .base import DISPLAY_TABLES, DisplayTable, register_display_table
from .figures import cell_text, crosscheck_columns, min_time_columns

__all__ = ["build_tables", "crosschecks_table", "min_time_table", "adapt_table", "TEXT_COLUMNS"]

#: columns drawn as left-aligned text in the cross-check and minimum-time tables
TEXT_COLUMNS = frozenset({"planner", "kind", "role", "scenario", "controller", "status", "solver_status", "partner",
                          "partner_status", "method", "binding_constraint", "mesh", "warning_codes"})


def build_tables(res: StudyResults, sections: Iterable[str] | None = None) -> list[DisplayTable]:
    """Every registered display table the saved results allow, in order, each with its section set.

    ``sections``: only the tables registered in these sections (default: all).  A table's label (the
    name the HTML's contents list shows) is the registered title when its function returns one table.
    """
    wanted = None if sections is None else set(sections)
    out: list[DisplayTable] = []
    for entry in list(DISPLAY_TABLES):
        if wanted is not None and entry.section not in wanted:
            continue
        got = entry.fn(res)
        tables = got if isinstance(got, list) else [got]
        for t in tables:
            if t is None:
                continue
            t.section = entry.section
            if not isinstance(got, list):
                t.label = entry.title
            out.append(t)
    return out


def _columns_table(df: pd.DataFrame, columns, key: str, title: str, note: str, pdf_note: str) -> DisplayTable | None:
    """A saved table: the ``columns(df)`` (column, header) pairs, one row per record; None when empty."""
    if df.empty:
        return None
    cols = columns(df)
    rows = [[cell_text(r, c) for c, _ in cols] for r in df.to_dict("records")]
    text = [i for i, (c, _) in enumerate(cols) if c in TEXT_COLUMNS]
    return DisplayTable(key, title, [h for _, h in cols], rows, note, text_columns=text, pdf_note=pdf_note)


@register_display_table("crosschecks", "Cross-checks", section="checks", order=10)
def crosschecks_table(res: StudyResults) -> DisplayTable | None:
    """The cross-check table (crosschecks.csv): each collocation planner against the planner it names."""
    return _columns_table(
        res.crosschecks, crosscheck_columns, "crosschecks",
        "Cross-checks: the same problem by shooting and by collocation",
        "Each collocation planner with cross_check against the planner it names, on the same Eq. (15)-(16) problem. "
        "J, J~: each planner's own values (the collocation's on its discretisation); \"J~ of its B by recursion\": "
        "the collocation's B re-evaluated by one backward recursion. B rel. diff.: max |ΔB| / max |B|, raw and in the "
        "acceleration-orthonormal search coordinates; max |Δθ|: largest joint-trajectory difference.",
        "J, J~: each planner's own values; \"J~ of its B by recursion\": the collocation's B re-evaluated by one "
        "backward recursion; B rel. diff.: max |ΔB| / max |B| (raw, and in the acceleration-orthonormal search "
        "coordinates); max |Δθ|: largest joint-trajectory difference.")


def _limits_text(limits: dict | None) -> str:
    if not limits:
        return ""
    out = ""
    if limits.get("torque_Nm"):
        out += f" (torque {', '.join(str(v) for v in limits['torque_Nm'])} N m)"
    if limits.get("deflection_ratio"):
        out += f", tip deflection ≤ {100 * limits['deflection_ratio']:g} % of the link length"
    return out


@register_display_table("mintime", "Minimum time", section="limits", order=20)
def min_time_table(res: StudyResults) -> DisplayTable | None:
    """The t_f,min table (mintime.csv): the shortest rest-to-rest motion within the declared limits."""
    return _columns_table(
        res.mintime, min_time_columns, "mintime", "Minimum time: t_f,min within the limits",
        f"The shortest rest-to-rest motion within the declared limits{_limits_text(res.metadata.get('limits'))}. "
        "collocation: free t_f over scaled time, free joint motion (Ipopt), mesh refined until the re-run is "
        "rest-to-rest; polynomial: bisection over t_f with the Eq. (15) planner. \"verified\": optimal, J of the "
        "re-run (backward recursion) within tolerance and every limit met on a 4001-point grid. binding: the "
        "constraint with the largest Ipopt multiplier (for the polynomial: the largest activity, 1 = on the limit); "
        "an activity below 1 means that no limit is active at that t_f: the smoothness term ε R of the objective "
        "ended the search there, a local optimum of the non-convex problem (another warm start may go further). "
        "The closed-loop runs of these plans are the summary rows of the same planners.",
        "verified: optimal, the re-run (backward recursion) rest-to-rest and every limit met on the fine grid; "
        "binding: largest Ipopt multiplier (polynomial: largest activity).")


@register_display_table("adapt", "Run-to-run adaptation", section="adapt", order=30)
def adapt_table(res: StudyResults) -> DisplayTable | None:
    """The [adapt] table (adapt.csv): per t_f and iteration, the residual and the identified scales against the
    truth."""
    df = res.adapt
    if df.empty or "iteration" not in df:
        return None
    params = [c[:-len("_truth")] for c in df.columns if c.endswith("_truth")]
    headers = ["t_f (s)", "iteration", "scenario", "residual tip (mm)", "peak |u| (N m)"]
    for p in params:
        headers += [f"{p} identified", "± 95 %", "truth"]
    rows = []
    for rec in df.to_dict("records"):
        pu = [rec.get(c) for c in df.columns if c.startswith("peak_u")]
        row = [f"{rec['tf']:g}", str(int(rec["iteration"])), str(rec.get("scenario", "")),
               f"{rec['residual_mm']:.3g}" if pd.notna(rec.get("residual_mm")) else "-",
               ", ".join(f"{v:.3g}" for v in pu if pd.notna(v))]
        for p in params:
            v, ci, tr = rec.get(p), rec.get(f"{p}_ci95"), rec.get(f"{p}_truth")
            row += [f"{v:.6g}" if pd.notna(v) else "-", f"{ci:.2g}" if pd.notna(ci) else "-",
                    f"{tr:.6g}" if pd.notna(tr) else "-"]
        rows.append(row)
    return DisplayTable("adapt", "Run-to-run adaptation", headers, rows,
                        "Iteration 0 runs the nominal plan on the true plant; each further iteration re-plans "
                        "(Eq. 15-16 and the recursion) on the model identified from the previous run's sensors "
                        "(angles, torques, strain gauges). The identified values are those from this iteration's run, "
                        "with their 95 % intervals from the Jacobian.", text_columns=())
