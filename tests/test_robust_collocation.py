"""Issue 11, part 1: the multi-scenario collocation cross-check of the robust planner (real Ipopt, no mocks).

The plant copies share Theta_d, Q_d and u_ff and follow their own generated
equations under continuous PD; the collocation's own ensemble objective must
agree with the shooting objective (continuous closed loops by solve_ivp) of
the same B, and both formulations must agree on the optimum.  One mode per
link keeps the NLP small (N = 4); the bench runs the Table-1 arm with two.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexopt.control import ConstantGain
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import table1
from flexopt.planners.robust import Ensemble, RobustPlanProblem
from flexopt.planners.robust_collocation import RobustCollocationProblem, quadrature_weights
from flexopt.simulation import Perturbation
from flexopt.studies import StudyError, parse_study

TH0, THF = [0.0, 0.0], [math.pi / 2, math.pi / 2]
GAIN = ConstantGain(np.array([13.0, 10.0]), np.array([0.4, 0.4]))
GAP_TOL = 0.03  # collocation J_robust against the shooting re-evaluation of the same B (nfe = 16 + 6, ncp = 3)
PLANT_TOL = 0.05  # the same per plant
MESH = dict(window=0.5, nfe=16, window_nfe=6, sim_rtol=1e-7, sim_atol=1e-9)


@pytest.fixture(scope="module")
def model1():
    return ArmModel(table1(1))


@pytest.fixture(scope="module")
def two_plants(model1):
    ens = Ensemble((Perturbation(EI_scale=0.9), Perturbation()), np.ones(2))
    prob = RobustCollocationProblem(model1, TH0, THF, 3.0, 2, ens, GAIN, **MESH)
    return prob, prob.solve()


# the module's Ipopt solves stay out of the numerics pass (time; identical under varied arithmetic)
@pytest.mark.numerics
def test_quadrature_weights_integrate_polynomials():
    import pyomo.dae as dae
    import pyomo.environ as pyo

    for scheme in ("LAGRANGE-LEGENDRE", "LAGRANGE-RADAU"):
        m = pyo.ConcreteModel()
        m.s = dae.ContinuousSet(bounds=(0.0, 1.0))
        m.x = pyo.Var(m.s)
        pyo.TransformationFactory("dae.collocation").apply_to(m, wrt=m.s, nfe=3, ncp=3, scheme=scheme)
        fe = set(m.s.get_finite_elements())
        pts = [s for s in sorted(m.s) if (s not in fe if scheme == "LAGRANGE-LEGENDRE" else s > 0)]
        w = quadrature_weights(m.s, pts)
        assert sum(w.values()) == pytest.approx(1.0, rel=1e-12)
        assert sum(wi * c ** 2 for c, wi in w.items()) == pytest.approx(1 / 3, rel=1e-12)  # degree ncp - 1: exact
        # pyomo rounds the points to 6 decimals (|delta| <= 5e-7), so the rule is exact to degree ncp - 1 only; for
        # f = c^4 the error is <= sum |w_i| |(f - p)'(x_i)| delta <= 1 * (max|f^(3)| / 3!) h^2 delta, h = 1/3
        h, delta = 1 / 3, 5e-7
        assert abs(sum(wi * c ** 4 for c, wi in w.items()) - 0.2) <= 24 / 6 * h ** 2 * delta


def test_exact_model_ensemble_reaches_rest(model1):
    """One plant equal to the planning model: exact feedforward, so the optimum leaves ~no residual (from the
    quintic, whose residual is large) and its B is a rest-to-rest plan by the recursion (small Eq. 14 J)."""
    ens = Ensemble((Perturbation(),), np.ones(1))
    prob = RobustCollocationProblem(model1, TH0, THF, 3.0, 3, ens, GAIN, **MESH)
    res = prob.solve(init=np.zeros((2, 3)))
    assert res.status == "optimal", res.message
    assert res.J_robust_start > 1.0  # the quintic: mm-scale residual
    assert res.J_robust < 1e-3 * res.J_robust_start, (res.J_robust_start, res.J_robust)
    assert res.J_robust_shooting < 1e-2 * res.J_robust_start
    quintic_J = prob.shooting.shooting.quintic.J
    assert res.J < 1e-2 * quintic_J, (res.J, quintic_J)


def test_collocation_agrees_with_shooting(model1, two_plants):
    prob, res = two_plants
    assert res.status == "optimal", res.message
    assert res.n_plants == 2 and res.per_plant.shape == (2,)
    # its own objective is the statistic of its per-plant values, and the shooting objective of its B agrees
    assert res.J_robust == pytest.approx(float(np.dot(prob.ensemble.weights, res.per_plant)) + res.torque_term)
    assert abs(res.gap) < GAP_TOL, (res.J_robust, res.J_robust_shooting)
    assert np.allclose(res.per_plant, res.per_plant_shooting, rtol=PLANT_TOL, atol=1e-4)
    # it improves on the start (the nominal optimal plan) by more than the discretisation error
    assert res.J_robust_shooting < (1.0 - 2 * GAP_TOL) * res.J_robust_start, (res.J_robust_start,
                                                                               res.J_robust_shooting)


def test_shooting_from_the_collocation_optimum_finds_no_much_lower_cost(model1, two_plants):
    """Both solve the same problem: the shooting planner (continuous control) started at the collocation's B
    improves it by at most the discretisation error."""
    prob, res = two_plants
    assert prob.eval_options.sample_period is None  # continuous control
    sh = RobustPlanProblem(model1, TH0, THF, 3.0, 2, prob.ensemble, GAIN, prob.eval_options, stride=1)
    out = sh.solve(B0=res.B, maxiter=2)
    assert out.J_robust_start == pytest.approx(res.J_robust_shooting, rel=1e-9)
    assert out.J_robust >= (1.0 - 2 * GAP_TOL) * res.J_robust_shooting, (res.J_robust_shooting, out.J_robust)


def test_worst_statistic_is_refused_by_name(model1):
    from flexopt.diagnostics import OptionError

    ens = Ensemble((Perturbation(EI_scale=0.9), Perturbation()), np.ones(2))
    with pytest.raises(OptionError) as exc:
        RobustCollocationProblem(model1, TH0, THF, 3.0, 1, ens, GAIN, statistic="worst", **MESH)
    assert exc.value.option == "statistic"


STUDY = """
name = "rc"
[arm]
preset = "table1"
modes = 1
[motion]
theta0 = [0.0, 0.0]
thetaf = [1.5707963267948966, 1.5707963267948966]
tf = [3.0]
[[planners]]
name = "robust"
kind = "robust"
m = 2
ranges = { EI_scale = [0.9, 1.0] }
Kp = [13.0, 10.0]
Kd = [0.4, 0.4]
window = 0.5
{extra}
[simulation]
t_after = 0.5
[[scenarios]]
name = "nominal"
"""


@pytest.mark.parametrize("extra, key", [
    ('[[planners]]\nname = "rc"\nkind = "robust_collocation"\ncross_check = "robus"\n', "cross_check"),
    ('[[planners]]\nname = "rc"\nkind = "robust_collocation"\ncross_check = "robust"\nm = 3\n', "cross_check"),
    ('[[planners]]\nname = "rc"\nkind = "robust_collocation"\ncross_check = "robust"\nsolver_options = { tol = -1 }\n',
     "tol"),
    ('[[planners]]\nname = "rc"\nkind = "robust_collocation"\ncross_check = "robust"\nnfe = 1\n', "nfe"),
    ('[[planners]]\nname = "rc"\nkind = "robust_collocation"\nstatistic = "worst"\n', "statistic"),
    ('[[planners]]\nname = "rc"\nkind = "robust_collocation"\ncross_check = "robust"\nwindow_nfe = 0\n', "window_nfe"),
])
def test_study_entry_errors_name_the_key(extra, key):
    with pytest.raises(StudyError) as exc:
        parse_study(STUDY.replace("{extra}", extra))
    assert key in str(exc.value), str(exc.value)


def test_study_entry_of_the_same_problem_parses():
    study = parse_study(STUDY.replace("{extra}", '[[planners]]\nname = "rc"\nkind = "robust_collocation"\n'
                                                 'cross_check = "robust"\nm = 2\nranges = { EI_scale = [0.9, 1.0] }\n'
                                                 'Kp = [13.0, 10.0]\nKd = [0.4, 0.4]\nwindow = 0.5\nnfe = 16\n'))
    rc = next(p for p in study.study.planners if p.label == "rc")
    assert rc.kind == "robust_collocation" and rc.role == "method" and rc.nfe == 16
    assert "cross_check" not in rc.physics()


def test_crosscheck_table_has_the_robust_columns_only_for_the_robust_pair():
    from flexopt.studies.jobs import Job, Labels
    from flexopt.studies.records import PlanRecord
    from flexopt.studies.tables import crosscheck_table

    def job(name, kind, result, partner=None):
        labels = Labels(tf=3.0, planner=name, kind=kind, m=2, cross_check=partner)
        return Job("points/plan", name, "k", None, labels, result=PlanRecord.from_data({"status": "success",
                                                                                      **result}))

    robust = {"status": "success", "J": 1e-4, "J_tilde": 1e-4, "J_robust": 0.121, "seconds": 30.0}
    colloc = {"status": "success", "J": 1.2e-4, "J_tilde": 1.2e-4, "J_robust": 0.119, "J_robust_shooting": 0.121,
              "gap": -0.017, "seconds": 20.0}
    df = crosscheck_table([job("robust", "robust", robust), job("rc", "robust_collocation", colloc, "robust")])
    row = df.iloc[0]
    assert (row["planner"], row["partner"]) == ("rc", "robust")
    assert (row["J_robust"], row["partner_J_robust"], row["J_robust_shooting"], row["J_robust_gap"]) == \
        (0.119, 0.121, 0.121, -0.017)
    plain = crosscheck_table([job("optimal", "optimal", {"J": 1.0, "J_tilde": 1.0}),
                              job("colloc", "collocation", {"J": 1.0, "J_tilde": 1.0}, "optimal")])
    assert "J_robust" not in plain.columns and len(plain) == 1
