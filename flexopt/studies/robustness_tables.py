"""The robustness part's result objects and tables, from the stored points (presentation: not in the cache key).

=======================  =======================================================
``sensitivity.csv``      one row per planner x t_f x parameter x value: the
                         residual (peak, RMS; m), the reference's, the
                         percentage, the run's status and checks
``sensitivity_map.csv``  one row per planner x t_f x grid point (``x``, ``y``)
``monte_carlo.parquet``  one row per planner x t_f x plant: the drawn values,
                         the residuals, the reference's, the percentage
``robustness.csv``       one row per planner x t_f x analysis (x parameter):
                         the insensitivity bands and widths, the map's
                         fractions within tolerance, the Monte Carlo median,
                         p90, p99, max and fractions above tolerance, the
                         counts of failed plants (:meth:`RobustnessResult.summary`)
=======================  =======================================================

The figures and the numbers are the result objects' own
(:mod:`flexopt.simulation.robustness`); this module only gathers the chunks.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from ..simulation.robustness import MonteCarloResult, PlantRuns, SensitivityCurve, SensitivityMap

__all__ = ["build_results", "sensitivity_table", "map_table", "monte_carlo_table", "summary_table", "Missing"]


@dataclass(frozen=True)
class Missing:
    """An analysis x planner x t_f whose plan did not succeed: a ``robustness.csv`` row with its plan's status."""

    analysis: str
    parameter: str | None
    planner: str
    tf: float
    plan_status: str | None
    message: str


def _runs(chunks: list, analysis: str, label: str, tf: float, n: int) -> PlantRuns | None:
    """The plan's runs on the analysis's plants, in plant order; a chunk that failed gives "failed" rows."""
    mine = sorted((j for j in chunks if j.labels.analysis == analysis and j.labels.planner == label
                   and j.labels.tf == tf), key=lambda j: j.labels.start)
    if not mine:
        return None
    rows: list[dict] = []
    for j in mine:
        r = j.result
        if r is not None and r.status in ("success", "diverged", "failed") and len(r.rows) == j.labels.count:
            rows += r.rows
        else:
            why = "missing" if r is None else r.message
            rows += [{"status": "failed", "message": str(why)[:200]}] * j.labels.count
    if len(rows) != n:
        return None
    return PlantRuns.from_rows(rows)


def build_results(analyses: list, ref, plans: dict, chunks: list, controller) -> tuple[list, list]:
    """The result objects of every analysis x planner x t_f (the reference included), and the pairs whose plan
    did not succeed (``missing``: analysis, planner, t_f, plan status, message); ``controller(planner)`` names
    the controller of a planner's runs."""
    results, missing = [], []
    for a in analyses:
        spec = a.spec
        tol_m = None if spec.tolerance_mm is None else 1e-3 * spec.tolerance_mm
        n = len(a.plants)
        pairs = list(dict.fromkeys([(p.label, tf) for p, tf in a.pairs] + [(ref.label, tf) for _, tf in a.pairs]))
        for label, tf in pairs:
            pj = plans[(label, tf)]
            pr = pj.result
            if pr is None or pr.status != "success":
                missing.append(Missing(a.kind, a.extra["parameter"] if "parameter" in a.extra else None, label, tf,
                                       None if pr is None else pr.status, "" if pr is None else pr.message))
                continue
            runs = _runs(chunks, a.name, label, tf, n)
            if runs is None:
                continue
            reference = _runs(chunks, a.name, ref.label, tf, n)
            labels = {"planner": label, "kind": pj.labels.kind, "role": pj.labels.role, "tf_s": tf,
                      "controller": controller(label), "reference": ref.label, "is_reference": label == ref.label}
            common = dict(runs=runs, reference=reference, tolerance_pct=spec.tolerance_pct, tolerance_m=tol_m,
                          labels=labels)
            if a.kind == "sensitivity":
                results.append(SensitivityCurve(**common, parameter=a.extra["parameter"], values=a.extra["values"],
                                                nominal=a.extra["nominal"]))
            elif a.kind == "map":
                results.append(SensitivityMap(**common, x_parameter=a.extra["x_parameter"],
                                              y_parameter=a.extra["y_parameter"], x=a.extra["x"], y=a.extra["y"],
                                              nominal=a.extra["nominal"]))
            else:
                results.append(MonteCarloResult(**common, draws=a.extra["draws"]))
    return results, missing


def _frames(results: list, cls) -> pd.DataFrame:
    parts = [r.to_frame() for r in results if isinstance(r, cls)]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def sensitivity_table(results: list) -> pd.DataFrame:
    """``sensitivity.csv``: every curve's rows."""
    return _frames(results, SensitivityCurve)


def map_table(results: list) -> pd.DataFrame:
    """``sensitivity_map.csv``: every map's rows."""
    return _frames(results, SensitivityMap)


def monte_carlo_table(results: list) -> pd.DataFrame:
    """``monte_carlo.parquet``: every Monte Carlo's rows (warning codes and statuses as text)."""
    df = _frames(results, MonteCarloResult)
    for c in ("status", "reference_status", "warning_codes", "planner", "kind", "role", "controller", "reference"):
        if c in df.columns:
            df[c] = df[c].astype("string")
    return df


def summary_table(results: list, missing: list) -> pd.DataFrame:
    """``robustness.csv``: one :meth:`summary` row per result, then a row per pair whose plan did not succeed."""
    rows = [r.summary() for r in results]
    for m in missing:
        rows.append({"planner": m.planner, "tf_s": m.tf, "analysis": m.analysis, "parameter": m.parameter,
                     "plan_status": m.plan_status, "message": m.message})
    return pd.DataFrame(rows)
