"""Issue 11, part 3: remedies.csv -- every remedy's residual tip on the nominal plant, the disturbed plant and
the Monte Carlo p90, per t_f -- and its place in the report next to the sensitivity curves.

One small real study (t_f = 3 s, a 0.5 s residual window, 5 Monte Carlo plants, 2 adaptation re-plans) run
in two steps on one directory: the runs part alone (no robustness results yet: the planners' Monte Carlo
values are NaN with a reason, the adapted plans' are there), then the robustness part (the table is
rewritten with the Monte Carlo p90).  Every number of the table is cross-checked against the table it
comes from (summary.csv, adapt.csv, robustness.csv, monte_carlo.parquet), never against hard-coded values.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest

from flexopt.studies import parse_study, run_study
from flexopt.studies.results import ADAPT, MONTE_CARLO, REMEDIES, ROBUSTNESS, SUMMARY, load_results
from flexopt.studies.tables import REMEDY_COLUMNS, REMEDY_REASONS
from conftest import OPTIMAL_M5, PAPER_MOTION_3S, study_toml

STUDY = study_toml(
    name="remedies-test", arm={"preset": "table1"}, motion=PAPER_MOTION_3S,
    planners=[{"kind": "quintic"}, OPTIMAL_M5, {"name": "rigid", "kind": "rigid"}],
    controller={"Kp": [13.0, 10.0], "Kd": [0.4, 0.4]}, simulation={"t_after": 0.5},
    scenarios=[{"name": "nominal"}, {"name": "disturbed", "preset": "paper"}],
    adapt={"iterations": 2, "planner": "opt"},
    robustness={"planners": ["quintic", "opt"], "reference": "rigid",
                "sensitivity": {"parameters": ["EI_scale"], "range": [0.8, 1.2], "points": 3},
                "monte_carlo": {"n": 5, "seed": 3, "distributions": {
                    "EI_scale": {"dist": "uniform", "low": 0.8, "high": 1.2},
                    "m_tip_scale": {"dist": "uniform", "low": 0.9, "high": 1.2},
                    "dtheta0": 0.01, "dq0_first_mode": 0.001, "noise": 1.6e-5}}})

N_PLANTS = 5


@pytest.fixture(scope="module")
def two_steps(tmp_path_factory):
    """(remedies after the runs part, remedies after the robustness part, results directory)."""
    out = tmp_path_factory.mktemp("remedies") / "out"
    ld = parse_study(STUDY, "remedies-test.toml")
    first = run_study(ld, out, parts=("runs",))
    assert first.ok, first.failures
    runs_only = pd.read_csv(out / REMEDIES)
    html_runs_only = _html(out, figures=[])
    second = run_study(ld, out, parts=("robustness",))
    assert second.ok, second.failures
    assert REMEDIES in second.files
    return runs_only, pd.read_csv(out / REMEDIES), out, html_runs_only


def _html(out, figures=None):
    from flexopt.reports.html import html_text

    return html_text(load_results(out), figures=figures)


def _row(df, remedy):
    g = df[df["remedy"] == remedy]
    assert len(g) == 1, (remedy, df["remedy"].tolist())
    return g.iloc[0]


def _codes(v) -> list[str]:
    return v.split() if isinstance(v, str) else []


def test_rows_and_columns(two_steps):
    runs_only, full, _, _ = two_steps
    for df in (runs_only, full):
        assert list(df.columns) == REMEDY_COLUMNS
        # every planner (the method, the baselines) then the plans adapted after 1 and 2 runs; one t_f
        assert df["remedy"].tolist() == ["quintic", "opt", "rigid", "adapted-1", "adapted-2"]
        assert (df["tf_s"] == 3.0).all()
        assert df["source"].tolist() == ["planner"] * 3 + ["adapt"] * 2
        assert df.loc[df["source"] == "adapt", "iteration"].tolist() == [1, 2]
        assert (df["controller"] == "constant").all()
        for v in df["missing"].dropna():
            assert set(_codes(v)) <= set(REMEDY_REASONS), v


def test_residuals_come_from_the_runs_and_the_adaptation(two_steps):
    _, df, out, _ = two_steps
    summary = pd.read_csv(out / SUMMARY)
    for planner in ("quintic", "opt", "rigid"):
        r = _row(df, planner)
        for col, sc in (("nominal_residual_mm", "nominal"), ("disturbed_residual_mm", "disturbed")):
            s = summary[(summary["planner"] == planner) & (summary["scenario"] == sc)].iloc[0]
            assert r[col] == pytest.approx(1e3 * s["residual_peak_m"], rel=1e-9)
        assert r["nominal_status"] == "success" and r["disturbed_status"] == "success"
    adapt = pd.read_csv(out / ADAPT)
    for k in (1, 2):
        r, a = _row(df, f"adapted-{k}"), adapt[adapt["iteration"] == k].iloc[0]
        assert r["disturbed_residual_mm"] == pytest.approx(a["residual_mm"], rel=1e-9)
        assert r["nominal_residual_mm"] == pytest.approx(a["nominal_residual_mm"], rel=1e-9)
        assert r["mc_p90_mm"] == pytest.approx(a["mc_p90_mm"], rel=1e-9)
        assert r["mc_plants"] == N_PLANTS
    # iteration 0 of the adaptation is the method's plan on the same disturbed plant: the same run
    a0 = adapt[adapt["iteration"] == 0].iloc[0]
    assert _row(df, "opt")["disturbed_residual_mm"] == pytest.approx(a0["residual_mm"], rel=1e-6)
    # the adaptation lowers the disturbed residual (what the remedy is for)
    assert _row(df, "adapted-1")["disturbed_residual_mm"] < 0.5 * _row(df, "opt")["disturbed_residual_mm"]


def test_monte_carlo_p90_from_the_robustness_part(two_steps):
    runs_only, df, out, _ = two_steps
    rob = pd.read_csv(out / ROBUSTNESS)
    mc = pd.read_parquet(out / MONTE_CARLO)
    for planner in ("quintic", "opt", "rigid"):  # rigid: the reference, run on the same plants
        r = _row(df, planner)
        s = rob[(rob["analysis"] == "monte_carlo") & (rob["planner"] == planner)].iloc[0]
        assert r["mc_p90_mm"] == pytest.approx(s["p90_mm"], rel=1e-12)
        v = mc.loc[mc["planner"] == planner, "residual_peak_m"].to_numpy(float)
        assert len(v) == N_PLANTS == r["mc_plants"]
        assert r["mc_p90_mm"] == pytest.approx(1e3 * np.quantile(v, 0.9, method="inverted_cdf"), rel=1e-12)
        assert r["mc_median_mm"] <= r["mc_p90_mm"] <= r["mc_max_mm"]
        # before the robustness part ran: NaN and the reason, the row still there
        before = _row(runs_only, planner)
        assert np.isnan(before["mc_p90_mm"]) and "no_robustness" in _codes(before["missing"])
        assert before["nominal_residual_mm"] == pytest.approx(r["nominal_residual_mm"])
    for k in (1, 2):  # the adapted plans ran on the Monte Carlo plants in the adapt task: there all along
        assert _row(runs_only, f"adapted-{k}")["mc_p90_mm"] == pytest.approx(_row(df, f"adapted-{k}")["mc_p90_mm"])


def test_peak_torque_ratio_to_the_method(two_steps):
    _, df, out, _ = two_steps
    summary = pd.read_csv(out / SUMMARY)
    nom = summary[summary["scenario"] == "nominal"].set_index("planner")
    m = nom.loc["opt", ["peak_u1_Nm", "peak_u2_Nm"]].to_numpy(float)
    assert _row(df, "opt")["peak_u_ratio"] == pytest.approx(1.0)
    q = nom.loc["quintic", ["peak_u1_Nm", "peak_u2_Nm"]].to_numpy(float)
    assert _row(df, "quintic")["peak_u_ratio"] == pytest.approx(np.max(q / m))
    assert _row(df, "quintic")["peak_u_Nm"] == pytest.approx(np.max(q))
    adapt = pd.read_csv(out / ADAPT)
    a = adapt[adapt["iteration"] == 1].iloc[0]
    u = np.array([a["nominal_peak_u1"], a["nominal_peak_u2"]])
    assert _row(df, "adapted-1")["peak_u_ratio"] == pytest.approx(np.max(u / m))


def test_html_table_next_to_the_sensitivity_curves(two_steps):
    _, df, out, html_runs_only = two_steps
    html = _html(out)
    i_table, i_sens = html.index('id="remedies"'), html.index('id="sensitivity-EI_scale"')
    assert html.index('id="robustness"') < i_table < i_sens
    between = html[i_table:i_sens]
    assert "<h2" not in between and "<h3" not in between  # no other section in between
    assert re.findall(r'<figure id="([^"]+)"', between) == ["remedies-bars"]
    assert "adapted-2" in between and "MC p90 [mm]" in between
    # without robustness results (and figures): the table sits after the adaptation table
    assert 'id="robustness"' not in html_runs_only
    a, r = html_runs_only.index('id="adapt"'), html_runs_only.index('id="remedies"')
    assert a < r < html_runs_only.index('id="run-info"')
    assert "no robustness part" in html_runs_only[r:] and "no_robustness" not in html_runs_only[r:]  # no raw code
