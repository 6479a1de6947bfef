"""Planners (Sec. 3.3, Eq. 14-16): real backward recursions and real Ipopt solves, no mocks.

Table-1 arm, Theta (0, 0) -> (pi/2, pi/2), t_f = 3 s (the paper's fast motion).
"""

from __future__ import annotations

import numpy as np
import pytest

from flexopt.model.dynamics import ArmModel
from flexopt.model.links import table1
from flexopt.planners import (
    METHODS,
    CollocationPlanProblem,
    FreeTrajectoryProblem,
    OptimalPlanProblem,
    compare_m,
    elastic_weights,
    initial_elastic_cost,
    torque_cost,
)

pytestmark = pytest.mark.numerics

TH0 = np.zeros(2)
THF = np.full(2, np.pi / 2)
TF = 3.0
UMAX = np.array([20.0, 2.0])


@pytest.fixture(scope="module")
def plan_m1(model):
    """The m = 1 optimum (2 coefficients for 8 initial elastic conditions: isolated, J* > 0)."""
    return OptimalPlanProblem(model, TH0, THF, TF, 1).solve("nelder-mead")


# ----------------------------------------------------------------------------- costs
def test_initial_elastic_cost_is_eq14(model, plan_m1):
    rec = plan_m1.recursion
    assert initial_elastic_cost(rec.Q0, rec.dQ0) == pytest.approx(0.5 * rec.e2, rel=1e-14)
    # quadratic in the initial state, weights enter linearly
    assert initial_elastic_cost(3 * rec.Q0, 3 * rec.dQ0) == pytest.approx(9 * 0.5 * rec.e2, rel=1e-13)
    K1 = np.diag([1.0, 2.0, 3.0, 4.0])
    lhs = initial_elastic_cost(rec.Q0, rec.dQ0, K1=K1, K2=1.0)
    assert lhs == pytest.approx(0.5 * (rec.Q0 @ K1 @ rec.Q0 + rec.dQ0 @ rec.dQ0), rel=1e-14)
    with pytest.raises(ValueError, match="positive definite"):
        elastic_weights(np.diag([1.0, -1.0, 1.0, 1.0]), 4)
    with pytest.raises(ValueError):
        elastic_weights(np.ones(3), 4)


def test_torque_cost_matches_fine_quadrature_and_scales(model, plan_m1):
    rec = plan_m1.recursion
    c = torque_cost(model, rec.trajectory, rec, UMAX)
    t = np.linspace(0.0, TF, 20001)
    u = rec.desired(t).u_ff / UMAX
    ref = np.trapezoid(np.sum(u**2, axis=1), t) / TF
    assert c == pytest.approx(ref, rel=1e-6)
    assert torque_cost(model, rec.trajectory, rec, 2 * UMAX) == pytest.approx(c / 4, rel=1e-12)


# ----------------------------------------------------------------------------- shooting
def test_optimiser_lowers_J_below_the_quintic(model, plan_m1):
    r = plan_m1
    assert r.success and r.status == "converged", r.message
    assert r.J_quintic > 0.1  # the fast quintic is far from rest at t0 (Fig. 3 at t_f = 3 s)
    assert r.J < 0.1 * r.J_quintic
    assert r.n_recursions >= r.iterations > 0
    # the reported J is the recursion's J along the returned trajectory
    assert r.J == pytest.approx(0.5 * r.recursion.e2, rel=1e-12)
    assert r.recursion.trajectory is r.trajectory


def test_optimal_B_meets_the_boundary_conditions_exactly(model, plan_m1):
    traj = plan_m1.trajectory
    scale = np.abs(traj.coefficients).max() * TF**traj.degree
    for t, th in ((0.0, TH0), (TF, THF)):
        s = traj.evaluate(t)
        np.testing.assert_allclose(s.theta, th, atol=1e-13 * scale)
        np.testing.assert_allclose(s.dtheta, 0.0, atol=1e-13 * scale)
        np.testing.assert_allclose(s.ddtheta, 0.0, atol=1e-13 * scale)
    # and the trajectory is not the quintic
    assert np.abs(plan_m1.B).max() > 1e-3


@pytest.mark.parametrize("method", [m for m in METHODS if m != "nelder-mead"])
def test_methods_reach_the_same_isolated_optimum(model, plan_m1, method):
    r = OptimalPlanProblem(model, TH0, THF, TF, 1).solve(method)
    assert r.success, (method, r.message)
    assert r.J == pytest.approx(plan_m1.J, rel=1e-5)
    t = np.linspace(0, TF, 301)
    assert np.abs(r.trajectory(t) - plan_m1.trajectory(t)).max() < 1e-3


def test_large_m_drives_J_to_numerical_zero(model):
    prob = OptimalPlanProblem(model, TH0, THF, TF, 5)
    target = 1e-6 * prob.quintic.J
    r = prob.solve("least-squares", target=target)
    assert r.status == "target_reached" and r.success
    assert r.J <= target


def test_compare_m_is_monotone_with_warm_starts(model):
    rs = compare_m(model, TH0, THF, TF, ms=(2, 1), method="least-squares")
    assert [r.m for r in rs] == [1, 2]
    assert rs[1].J <= rs[0].J * (1 + 1e-9)
    assert rs[1].J < 1e-3 * rs[0].J_quintic


def test_shooting_failures_are_statuses(model):
    r = OptimalPlanProblem(model, TH0, THF, TF, 1).solve("nelder-mead", maxiter=1)
    assert r.status == "max_iterations" and not r.success
    # heavy modal damping: the backward recursion diverges (Remark 2) -> finite penalty, failed status
    damped = ArmModel(table1().with_damping(0.3))
    prob = OptimalPlanProblem(damped, TH0, THF, TF, 1)
    assert prob.quintic.recursion.status == "diverged"
    c = prob.cost(np.zeros(prob.shape))
    assert np.isfinite(c) and c >= prob.penalty
    r = prob.solve("nelder-mead", maxiter=5)
    assert not r.success and r.status in ("failed", "max_iterations")


def test_option_validation(model):
    with pytest.raises(ValueError, match="method"):
        OptimalPlanProblem(model, TH0, THF, TF, 1).solve("newton")
    with pytest.raises(ValueError, match="u_max"):
        OptimalPlanProblem(model, TH0, THF, TF, 1, torque_weight=1.0)
    with pytest.raises(ValueError, match="scheme"):
        CollocationPlanProblem(model, TH0, THF, TF, 1, scheme="EULER")
    with pytest.raises(ValueError, match="nfe"):
        CollocationPlanProblem(model, TH0, THF, TF, 1, nfe=0)
    with pytest.raises(ValueError, match="jerk_weight"):
        FreeTrajectoryProblem(model, TH0, THF, TF, jerk_weight=0.0)


# ----------------------------------------------------------------------------- collocation
def test_collocation_agrees_with_shooting_and_refines(model, plan_m1):
    gaps = []
    t = np.linspace(0, TF, 301)
    for nfe in (10, 20):
        c = CollocationPlanProblem(model, TH0, THF, TF, 1, nfe=nfe).solve(init=plan_m1)
        assert c.success, c.message
        gaps.append(abs(c.J - plan_m1.J) / plan_m1.J)
        # the collocation's B, re-evaluated by recursion, is no better than the shooting optimum
        assert c.J_recursion >= plan_m1.J * (1 - 1e-6)
        dev = np.abs(c.trajectory(t) - plan_m1.trajectory(t)).max()
    assert gaps[1] < gaps[0] and gaps[1] < 5e-3, gaps
    assert dev < 2e-3
    assert c.nfe == 20 and c.scheme == "LAGRANGE-LEGENDRE" and c.iterations >= 1
    # Eq. (12) in the transcription
    np.testing.assert_allclose(c.Q[-1], 0.0, atol=1e-9)
    np.testing.assert_allclose(c.dQ[-1], 0.0, atol=1e-9)


def test_torque_penalised_cross_check(model):
    """J~ = J + Sec. 4.2 torque term: well posed; both methods agree on the minimum."""
    kw = dict(torque_weight=1.0, u_max=UMAX)
    s = OptimalPlanProblem(model, TH0, THF, TF, 2, **kw).solve("least-squares")
    assert s.success and s.J_tilde < s.J_tilde_quintic
    c = CollocationPlanProblem(model, TH0, THF, TF, 2, nfe=20, **kw).solve()
    assert c.success, c.message
    assert abs(c.J_tilde - s.J_tilde) / s.J_tilde < 2e-3
    assert c.J_tilde_recursion >= s.J_tilde * (1 - 1e-4)


def test_collocation_failure_is_a_status(model):
    c = CollocationPlanProblem(model, TH0, THF, TF, 1, nfe=5, max_iter=1).solve()
    assert c.status == "solver_failed" and not c.success and not c.usable
    assert c.solver_exit == "max_iterations" and c.termination_condition == "maxIterations"
    assert c.attempts == 2  # retried once from another guess
    assert np.isfinite(c.J) and c.B.shape == (2, 1)


# ----------------------------------------------------------------------------- free trajectory
def test_free_trajectory_bounds_the_polynomial_planner(model):
    kw = dict(torque_weight=1.0, u_max=UMAX)
    poly = OptimalPlanProblem(model, TH0, THF, TF, 1, **kw).solve("least-squares")
    prob = FreeTrajectoryProblem(model, TH0, THF, TF, nfe=10, **kw)
    f = prob.solve(reference=poly)
    assert f.success, f.message
    assert f.gap is not None and f.gap.gap > 0
    assert f.J_tilde_recursion < poly.J_tilde
    # rest-to-rest boundary conditions (Eq. 6, 8) on the returned JointTrajectory
    for t, th in ((0.0, TH0), (TF, THF)):
        smp = f.trajectory.evaluate(t)
        np.testing.assert_allclose(smp.theta, th, atol=1e-8)
        np.testing.assert_allclose(smp.dtheta, 0.0, atol=1e-8)
        np.testing.assert_allclose(smp.ddtheta, 0.0, atol=1e-8)
    # the collocation's own J~ is that of its trajectory up to discretisation error
    assert abs(f.J_tilde - f.J_tilde_recursion) < 0.05 * f.J_tilde_recursion


def test_on_iteration_reports_a_non_increasing_best_cost(model):
    seen = []
    r = OptimalPlanProblem(model, TH0, THF, TF, 1).solve("nelder-mead", on_iteration=seen.append, maxiter=40)
    assert r.status == "max_iterations" and 30 <= len(seen) == r.iterations <= 40
    assert [s.iteration for s in seen] == list(range(1, len(seen) + 1))
    J = np.array([s.J_tilde for s in seen])
    assert np.all(np.diff(J) <= 0) and J[-1] < r.J_quintic
    assert np.all(np.diff(r.history[:, 1]) <= 0) and r.history[-1, 0] == r.n_recursions
