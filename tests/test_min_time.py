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
    c = CollocationPlanProblem(arm1, TH0, THF, 3.0, 2, constraints=pc, **kw).solve()
    assert c.success, c.message
    r = c.constraints.row("torque", 0)
    assert 0.97 < r.activity and r.relative_violation < 1e-2  # on the limit, between points too
    assert r.multiplier is not None and r.multiplier > 0  # and Ipopt says it binds
    assert c.constraints.row("torque", 1).multiplier < 1e-6 * r.multiplier
    assert c.J_tilde > free.J_tilde  # a binding constraint costs


def test_polynomial_penalty_meets_the_deflection_limit(arm1):
    """'the best motion at t_f = 3 s within these limits' by shooting: the quintic and the unconstrained
    optimum leave the 10 % limit, the penalised plan stays inside on the fine grid."""
    pc = PathConstraints(u_max=(25.0, 2.5), deflection_ratio=0.12)
    plain = OptimalPlanProblem(arm1, TH0, THF, 3.0, 2).solve("least-squares")
    assert not check_constraints(arm1, plain.recursion, pc).satisfied
    pen = OptimalPlanProblem(arm1, TH0, THF, 3.0, 2, constraints=pc).solve("least-squares")
    assert pen.constraints.satisfied, pen.constraints.records()
    assert pen.penalty < 1e-6 and pen.J < 1e-2 * pen.J_quintic


# ----------------------------------------------------------------------------- solver outcomes
def test_infeasible_limits_are_a_status_not_an_error(arm1):
    pc = PathConstraints(u_max=(0.5, 0.05), deflection_ratio=None)  # 1/40 of what the motion needs
    c = FreeTrajectoryProblem(arm1, TH0, THF, 3.0, constraints=pc, nfe=6, retry=False).solve()
    assert c.status == "infeasible" and not c.success
    assert c.outcome.termination_condition == "infeasible"
    assert "infeasib" in c.message.lower()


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
    return polynomial_min_time(arm1, TH0, THF, limits, m=3, tf_bracket=(2.0, 4.0), tf_tol=0.02)


def test_polynomial_bisection_brackets_tf_min(arm1, limits, poly_min):
    p = poly_min
    assert p.success, p.steps
    assert p.tf - p.tf_infeasible <= 0.02 + 1e-12
    assert p.plan.J <= p.J_tol and p.constraints.satisfied
    feas = sorted(s.tf for s in p.steps if s.feasible)
    infeas = sorted(s.tf for s in p.steps if not s.feasible)
    assert feas[0] == p.tf and infeas[-1] == p.tf_infeasible < p.tf  # a consistent bracket
    # a tighter limit cannot make the motion faster
    tight = polynomial_min_time(arm1, TH0, THF, PathConstraints(u_max=(25.0, 2.5), deflection_ratio=0.08), m=3,
                                tf_bracket=(p.tf_infeasible, 5.0), tf_tol=0.05)
    assert tight.success and tight.tf > p.tf_infeasible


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
