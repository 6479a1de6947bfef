"""Constrained and minimum-time planning (issue 12): real recursions, real Ipopt, no mocks.

Cheap on purpose: the Table-1 arm with ONE clamped mode per link (locked
frequencies 3.5 and 9.0 rad/s), small meshes, m = 1 or 2.  The physics of the
2-mode arm is in bench/min_time_bench.py and studies/min_time.toml.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexopt.control.recursion import backward_recursion
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import table1
from flexopt.planners import (
    CONSTRAINT_KINDS,
    CollocationPlanProblem,
    FreeTrajectoryProblem,
    MinTimeProblem,
    OptimalPlanProblem,
    PathConstraints,
    check_constraints,
    polynomial_min_time,
    refine_mesh,
)
from flexopt.trajectories import quintic
from conftest import study_toml

pytestmark = pytest.mark.numerics

TH0 = np.zeros(2)
THF = np.full(2, np.pi / 2)


@pytest.fixture(scope="module")
def arm1():
    """Table-1 arm, one mode per link."""
    return ArmModel(table1(modes=1))


@pytest.fixture(scope="module")
def quintic3(arm1):
    return backward_recursion(arm1, quintic(TH0, THF, 3.0))


# ----------------------------------------------------------------------------- declaration
def test_path_constraints_declare_and_reject(arm1):
    pc = PathConstraints(u_max=(20.0, 2.0), theta_min=-0.1, dtheta_max=1.5, du_max=50.0)
    assert pc.kinds == ("torque", "deflection", "theta", "dtheta", "torque_rate")
    assert set(pc.kinds) <= set(CONSTRAINT_KINDS) and pc.needs_torque
    b = pc.bounds(arm1)
    np.testing.assert_allclose(b["deflection"][1], 0.10 * np.array([1.005, 0.52]))  # the 10 % validity default
    np.testing.assert_allclose(b["torque"][0], [-20.0, -2.0])
    assert np.all(np.isinf(b["theta"][1])) and np.all(b["theta"][0] == -0.1)
    tight = pc.with_margin(0.1).nlp_bounds(arm1)
    np.testing.assert_allclose(tight["torque"][1], [18.0, 1.8])
    assert PathConstraints.none().kinds == ()
    for bad in (dict(u_max=-1.0), dict(deflection_ratio=0.0), dict(margin=0.6), dict(du_max=[1.0, np.nan])):
        with pytest.raises(ValueError, match="PathConstraints"):
            PathConstraints(**bad)
    with pytest.raises(ValueError, match="one per joint"):
        PathConstraints(u_max=(1.0, 2.0, 3.0)).bounds(arm1)
    with pytest.raises(ValueError, match="below"):
        PathConstraints(theta_min=1.0, theta_max=0.5).bounds(arm1)


# ----------------------------------------------------------------------------- fine-grid check
def test_fine_grid_check_is_the_numeric_path(arm1, quintic3):
    rec = quintic3
    pc = PathConstraints(u_max=(15.0, 2.0), du_max=(60.0, 5.0))
    chk = check_constraints(arm1, rec, pc)
    t = chk.t
    des = rec.desired(t)
    # torque: the Eq. (10) feedforward of the recursion, peak and violation exactly
    u1 = chk.row("torque", 0)
    assert abs(u1.peak) == pytest.approx(np.abs(des.u_ff[:, 0]).max(), rel=1e-12)
    assert u1.violation == pytest.approx(np.abs(des.u_ff[:, 0]).max() - 15.0, rel=1e-12)
    assert u1.activity > 1 and not chk.satisfied and chk.max_violation["torque"] == u1.relative_violation
    # deflection: the recursion's own peak (its dense samples) agrees with the fine grid
    d = max(chk.row("deflection", i).activity for i in range(2)) * 0.10
    assert d == pytest.approx(rec.peak_deflection_ratio, rel=2e-3)
    # torque rate: the finite difference converges (second order) as the grid is refined
    r1 = check_constraints(arm1, rec, pc, n_points=2001).row("torque_rate", 0).peak
    r2 = check_constraints(arm1, rec, pc, n_points=8001).row("torque_rate", 0).peak
    assert abs(r1 - r2) < 1e-3 * abs(r2)
    # a limit above every peak: satisfied, activities below 1
    loose = check_constraints(arm1, rec, PathConstraints(u_max=100.0, deflection_ratio=0.5))
    assert loose.satisfied and loose.worst_violation == 0.0
    assert all(r.activity < 1 for r in loose.rows)
    assert loose.binding.kind == "deflection"  # 15.7 % of 50 % beats 21 of 100 N m


# ----------------------------------------------------------------------------- fixed t_f, constrained
def test_collocation_torque_limit_binds_and_holds_on_the_fine_grid(arm1):
    kw = dict(nfe=12, torque_weight=1.0, u_max=(20.0, 2.0))
    free = CollocationPlanProblem(arm1, TH0, THF, 3.0, 2, **kw).solve()
    assert free.success, free.message
    peak = np.abs(free.recursion.desired(np.linspace(0, 3, 2001)).u_ff[:, 0]).max()
    pc = PathConstraints(u_max=(0.85 * peak, 5.0), deflection_ratio=None)
    compl = 1e-10  # Ipopt's complementarity tolerance for this solve (default compl_inf_tol 1e-4), also when acceptable
    prob = CollocationPlanProblem(arm1, TH0, THF, 3.0, 2, constraints=pc, **kw,
                                  ipopt_options={"compl_inf_tol": compl, "acceptable_compl_inf_tol": compl})
    c = prob.solve()
    assert c.success, c.message
    r = c.constraints.row("torque", 0)
    assert 0.97 < r.activity and r.relative_violation < 1e-2  # on the limit, between points too
    assert r.multiplier is not None and r.multiplier > 0  # and Ipopt says it binds
    # link 2's limit is inactive: at Ipopt's exit |lambda_c| * slack_c <= compl for each of its 2 nfe ncp rows, and the
    # NLP's slack >= u_max - |fine-grid peak| - 1e-2 u_max (the discretisation the row-0 check allows); the reported
    # multiplier is the objective scale times the sum of |lambda_c|.  (Default compl_inf_tol would allow 1e6 x more.)
    r1 = c.constraints.row("torque", 1)
    slack = 5.0 * (1 - 1e-2) - abs(r1.peak)
    assert slack > 1.0
    assert r1.multiplier <= prob.objective_scale() * 2 * c.nfe * c.ncp * compl / slack < 1e-6 * r.multiplier
    assert c.J_tilde > free.J_tilde  # a binding constraint costs


def test_polynomial_penalty_meets_the_deflection_limit(arm1):
    """'the best motion at t_f = 3 s within these limits' by shooting: the quintic and the unconstrained
    optimum leave the 10 % limit, the penalised plan stays inside on the fine grid."""
    pc = PathConstraints(u_max=(25.0, 2.5), deflection_ratio=0.12)
    plain = OptimalPlanProblem(arm1, TH0, THF, 3.0, 2).solve("least-squares")
    assert not check_constraints(arm1, plain.recursion, pc).satisfied
    pen = OptimalPlanProblem(arm1, TH0, THF, 3.0, 2, constraints=pc).solve("least-squares")
    assert pen.constraints.satisfied, pen.constraints.records()
    # the quadratic penalty leaves a violation that shrinks with its weight: the rounds raised it until the
    # fine grid was inside (within its 0.5 % tolerance), and the plan is still far better than the quintic
    assert pen.penalty_weight >= 1e3 and pen.penalty < 1e-3
    assert pen.J < 0.1 * pen.J_quintic  # measured: 0.040 (the 12 % limit binds; unconstrained it is ~0)
    assert pen.J >= plain.J  # a binding limit costs


# ----------------------------------------------------------------------------- solver outcomes
def test_infeasible_limits_are_a_status_not_an_error(arm1):
    # |theta'| <= 0.2 rad/s covers at most 0.6 rad in 3 s, the move is pi/2: infeasible for any motion
    pc = PathConstraints(dtheta_max=0.2, deflection_ratio=None)
    c = FreeTrajectoryProblem(arm1, TH0, THF, 3.0, constraints=pc, nfe=6, retry=False).solve()
    assert c.status == "infeasible" and not c.success
    assert c.outcome.termination_condition == "infeasible"
    assert "infeasib" in c.message.lower()


def test_polynomial_without_a_feasible_tf_is_the_infeasible_status(arm1):
    """Limits no t_f of the bracket can meet: status 'infeasible' (a value), the search outcome beside it."""
    pc = PathConstraints(u_max=(0.5, 0.05), deflection_ratio=None)
    p = polynomial_min_time(arm1, TH0, THF, pc, m=1, tf_bracket=(2.0, 3.0), max_expand=0, maxiter=10)
    assert p.status == "infeasible" and not p.success and p.search == "no_feasible_tf"
    assert np.isnan(p.tf) and p.tf_infeasible == 3.0
    assert [st.feasible for st in p.steps] == [False]
    assert p.warnings and p.warnings[0].code == "not_converged"


def test_max_iterations_and_solver_errors_are_statuses(arm1):
    base = dict(constraints=PathConstraints(u_max=(25.0, 2.5)), tf_bounds=(1.0, 6.0), nfe=6, retry=False)
    init = OptimalPlanProblem(arm1, TH0, THF, 4.0, 1).solve("least-squares")
    r = MinTimeProblem(arm1, TH0, THF, max_iter=1, **base).solve(init=init)
    assert r.status == "max_iterations" and not r.success and not r.verified
    assert r.iterations == 1 and r.attempts == 1
    e = MinTimeProblem(arm1, TH0, THF, ipopt_options={"no_such_option": 1}, **base).solve(init=init)
    assert e.status == "error" and not e.success and e.message


# ----------------------------------------------------------------------------- minimum time
@pytest.fixture(scope="module")
def limits():
    return PathConstraints(u_max=(25.0, 2.5), deflection_ratio=0.10)


@pytest.fixture(scope="module")
def poly_min(arm1, limits):
    return polynomial_min_time(arm1, TH0, THF, limits, m=2, tf_bracket=(2.2, 3.4), tf_tol=0.05)


def test_polynomial_bisection_brackets_tf_min(arm1, limits, poly_min):
    p = poly_min
    assert p.success, p.steps
    assert p.tf - p.tf_infeasible <= 0.05 + 1e-12
    assert p.plan.J <= p.J_tol and p.constraints.satisfied
    feas = sorted(s.tf for s in p.steps if s.feasible)
    infeas = sorted(s.tf for s in p.steps if not s.feasible)
    assert feas[0] == p.tf and infeas[-1] == p.tf_infeasible < p.tf  # a consistent bracket
    # a tighter limit cannot make the motion faster: at this t_f,min the 8 % limit is not met
    tight = PathConstraints(u_max=(25.0, 2.5), deflection_ratio=0.08)
    plan = OptimalPlanProblem(arm1, TH0, THF, p.tf, 2, constraints=tight).solve("least-squares", B0=p.plan.B,
                                                                                 maxiter=40)
    assert not (plan.J <= p.J_tol and plan.constraints.satisfied)


def test_min_time_collocation_beats_the_polynomial_and_is_verified(arm1, limits, poly_min):
    """Free joint motion >= Eq. (15) search space: t_f,min(collocation) <= t_f,min(polynomial)."""
    ref = refine_mesh(lambda nfe: MinTimeProblem(arm1, TH0, THF, limits, tf_bounds=(1.0, 6.0), nfe=nfe),
                      nfe=10, max_nfe=40, init=poly_min.plan)
    r = ref.result
    assert ref.converged and r.verified, ref.steps
    assert r.tf <= poly_min.tf + 0.02
    assert not r.tf_at_bound
    # the independent re-run: rest-to-rest and inside every limit on the fine grid
    assert r.J_recursion <= r.J_tol and r.constraints.satisfied
    # something must bind at t_f,min, and Ipopt's multipliers name it
    assert r.binding is not None and r.binding.activity > 0.98 and r.binding.multiplier > 0
    # rest-to-rest boundary conditions on the returned trajectory
    for t, th in ((0.0, TH0), (r.tf, THF)):
        s = r.trajectory.evaluate(t)
        np.testing.assert_allclose(s.theta, th, atol=1e-8)
        np.testing.assert_allclose(s.dtheta, 0.0, atol=1e-8)
    # the mesh record: J by re-run is what stopped the refinement, the mesh used is reported
    assert ref.steps[-1].accepted and ref.nfe == ref.steps[-1].nfe and "LEGENDRE" in ref.mesh


def test_multistart_reaches_one_answer_and_bounds_it(arm1, limits):
    """Every start minimises the same objective; the verified optima agree (one answer), the best is returned,
    and no rest-to-rest motion within the limits exists 1 % below it (the free-trajectory bound)."""
    from flexopt.planners.min_time import DEFAULT_STARTS, multistart_min_time

    ref = multistart_min_time(lambda nfe: MinTimeProblem(arm1, TH0, THF, limits, tf_bounds=(1.0, 6.0), tf_guess=3.0,
                                                         nfe=nfe), nfe=10, max_nfe=20)
    r = ref.result
    assert [s.label for s in r.starts] == list(DEFAULT_STARTS)
    verified = [s for s in r.starts if s.verified]
    assert r.verified and len(verified) >= 2
    best = min(verified, key=lambda s: s.objective)
    assert r.tf == pytest.approx(best.tf, rel=1e-12) and r.objective == pytest.approx(best.objective, rel=1e-12)
    # one answer: the starts' verified t_f agree within the 1 % the bound resolves
    assert r.start_spread <= 0.01, r.starts
    lb = r.lower_bound
    assert lb.bounded and lb.tf < r.tf and r.tf_min_lower_bound == pytest.approx(0.99 * r.tf)
    T, J, within, _ = lb.tried[0]
    assert T == pytest.approx(lb.tf) and not (J <= lb.J_tol and within)  # no motion found at the bound


# ----------------------------------------------------------------------------- the study layer
STUDY = study_toml(
    name="min-time-tiny", motion={"theta0": [0.0, 0.0], "thetaf": [1.5707963267948966, 1.5707963267948966], "tf": 3.5},
    limits={"torque": [25.0, 2.5]},
    planners=[{"name": "min-time", "kind": "min_time", "nfe": 8, "max_nfe": 16, "tf_lower": 1.0, "tf_upper": 6.0}],
    controllers=[{"name": "paper", "kind": "constant"}], simulation={"sample_period": 0.001, "t_after": 0.5},
    scenarios=[{"name": "nominal"}, {"name": "disturbed", "preset": "paper"}])


def test_study_min_time_within_the_limits_section(tmp_path):
    """kind = "min_time" through the registry: [limits] is the planner's torque bound, t_f,min in mintime.csv,
    the closed loop on both plants runs the min-time plan, the limits are lines on the figures."""
    from flexopt.reports.figures import build_figures
    from flexopt.reports.html import html_text
    from flexopt.studies import SerialBackend, load_results, parse_study, run_study

    ld = parse_study(STUDY, "min-time-tiny.toml")
    run_study(ld, tmp_path / "res", backend=SerialBackend(), parts=("runs",))
    res = load_results(tmp_path / "res")
    mt = res.mintime
    assert list(mt["planner"]) == ["min-time"]
    row = mt.iloc[0]
    assert row["status"] == "optimal" and bool(row["verified"]), row.to_dict()
    assert 1.0 < row["tf_min_s"] < 3.5 and bool(row["constraints_satisfied"])
    # the multi-start: every default start is listed, and the bound sits just below the answer
    assert row["n_starts"] == 3 and row["starts"].count(" s ") == 3
    assert row["tf_min_lower_bound_s"] == pytest.approx(0.99 * row["tf_min_s"], rel=1e-9)
    # the [limits] torque is the constraint the planner met (activity <= 1 on the fine grid), and something binds
    assert row["activity_torque_1"] <= 1 + 5e-3 and abs(row["peak_torque_1"]) <= 25.0 * (1 + 5e-3)
    assert row["binding_activity"] > 0.98 and isinstance(row["binding_constraint"], str)
    # closed loop of the min-time plan on the nominal and the disturbed plant
    s = res.summary
    mine = s[s["planner"] == "min-time"]
    assert set(mine["scenario"]) == {"nominal", "disturbed"} and set(mine["status"]) == {"success"}
    np.testing.assert_allclose(mine["motion_tf_s"], row["tf_min_s"], rtol=1e-9)
    # limits as lines: metadata carries them, the torque and tip figures draw them
    lm = res.metadata["limits"]
    assert lm["torque_Nm"] == [25.0, 2.5] and lm["deflection_ratio"] == pytest.approx(0.10)
    np.testing.assert_allclose(lm["tip_deflection_m"], [0.1005, 0.052])
    figs = {f.key: f for f in build_figures(res)}
    torque = next(f for k, f in figs.items() if k.startswith("torques-"))
    levels = {round(abs(line.get_ydata()[0]), 9) for line in torque.figure.axes[0].get_lines()
              if line.get_linestyle() == "-."}
    assert levels == {25.0}
    tips = next(f for k, f in figs.items() if k.startswith("tips-"))
    link2 = next(ax for ax in tips.figure.axes if ax.get_ylabel() == "w2(L2) [mm]")  # (the residual panels beside)
    levels = {round(abs(line.get_ydata()[0]), 6) for line in link2.get_lines() if line.get_linestyle() == "-."}
    assert levels == {52.0}  # mm: 10 % of L_2 = 0.52 m
    html = html_text(res, figures=list(figs.values()))
    assert "t_f,min within the limits" in html


def test_study_min_time_keys_are_checked():
    from flexopt.studies import StudyError, parse_study

    bad = STUDY.replace("tf_upper = 6.0", "tf_upper = 0.5")
    with pytest.raises(StudyError, match="tf_lower"):
        parse_study(bad, "bad.toml")
    bad = STUDY.replace("tf_upper = 6.0", "tf_upper = 6.0\ntorque_rate = [1.0, 2.0, 3.0]")
    with pytest.raises(StudyError, match="torque_rate"):
        parse_study(bad, "bad.toml")
