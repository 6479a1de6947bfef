"""The whole pipeline for three links (issue 13): recursion, optimal planning, collocation, closed loop, report.

A cheap version of studies/three_link.toml: one mode per link, two travelling
times, a three-point sweep.  Checked by trends, not by stored numbers: the
optimal plan lowers J below the quintic's, the collocation cross-check
agrees with the shooting of the same problem, the method leaves less
residual vibration than the rigid baseline on the slow motion, and the
report is written from the tables.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from flexopt.reports import render_report
from flexopt.studies import SerialBackend, load_results, parse_study, run_study

STUDY = """
name = "three-quick"
[arm]
preset = "three_link"
modes = 1
[motion]
theta0 = [0.0, 0.0, 0.0]
thetaf = [1.5707963267948966, 0.7853981633974483, 0.7853981633974483]
tf = [4.0, 2.5]
[[planners]]
name = "quintic"
kind = "quintic"
[[planners]]
name = "optimal"
kind = "optimal"
tf = 2.5
m = 1
optimizer = "nelder-mead"
maxiter = 80
[[planners]]
name = "shooting"
kind = "optimal"
tf = 2.5
m = 1
optimizer = "least-squares"
torque_weight = 1.0
u_max = [10.0, 3.0, 1.0]
[[planners]]
name = "collocation"
kind = "collocation"
tf = 2.5
m = 1
nfe = 20
torque_weight = 1.0
u_max = [10.0, 3.0, 1.0]
cross_check = "shooting"
[[planners]]
name = "rigid"
kind = "rigid"
[[controllers]]
name = "pd"
kind = "constant"
Kp = [8.0, 4.0, 1.0]
Kd = [0.4, 0.15, 0.04]
[simulation]
sample_period = 0.002
t_after = 1.0
[[scenarios]]
name = "nominal"
[sweep]
tf = [2.0, 3.0, 4.0]
planners = ["quintic", "rigid"]
controller = "pd"
[report]
formats = ["html"]
title = "three links"
"""


@pytest.fixture(scope="module")
def three_results(tmp_path_factory):
    loaded = parse_study(STUDY, "three-quick.toml")
    out = tmp_path_factory.mktemp("three") / "results"
    run = run_study(loaded, out, backend=SerialBackend())
    assert run.ok, run.failures
    return out


def test_three_link_study_runs_every_planner_and_closed_loop(three_results):
    res = load_results(three_results)
    s = res.summary
    assert set(s["planner"]) == {"quintic", "optimal", "shooting", "collocation", "rigid"}
    assert (s["status"] == "success").all(), s[["planner", "tf_s", "status"]]
    joints = {c for c in s.columns if c.startswith("final_error_joint")}
    assert joints == {"final_error_joint1_rad", "final_error_joint2_rad", "final_error_joint3_rad"}
    plans = res.plans.drop_duplicates(["planner", "tf_s"]).set_index(["planner", "tf_s"])
    J_q, J_opt = plans.loc[("quintic", 2.5), "J"], plans.loc[("optimal", 2.5), "J"]
    assert J_opt < 0.1 * J_q, (J_opt, J_q)
    slow = s[(s["tf_s"] == 4.0)].set_index("planner")
    assert slow.loc["quintic", "residual_peak_m"] < slow.loc["rigid", "residual_peak_m"]


def test_three_link_collocation_cross_checks_the_shooting(three_results):
    cc = pd.read_csv(three_results / "crosschecks.csv")
    row = cc.iloc[0]
    assert row["status"] == "optimal" and row["partner_status"] == "converged"
    # the same isolated optimum of J~ (m = 1): the collocation's B, re-evaluated by recursion, matches the shooting's
    assert abs(row["J_tilde_recursion"] - row["partner_J_tilde"]) <= 1e-3 * row["partner_J_tilde"], row
    assert row["theta_max_abs_diff_rad"] < 1e-2, row


def test_three_link_report_from_the_tables(three_results):
    files = render_report(three_results, formats=("html",))
    html = files.html.read_text()
    assert "three links" in html and "Cross-checks" in html
    assert "residual tip 3 [mm]" in html and "peak |u3| [N m]" in html  # a column per link and joint
    assert np.isfinite(load_results(three_results).summary["residual_peak_m"]).all()
