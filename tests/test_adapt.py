"""Issue 11: run-to-run identification, the adaptation loop, [adapt] in studies, robust (ensemble) planning.

Short runs (t_f = 3 s, a short residual window) on the Table-1 arm: identification
must recover known scales from a synthetic run (tight without noise, inside its
95 % interval with the paper's noise), one re-plan on the identified model must
cut the residual of the disturbed plant, the robust plan must lower its own
ensemble objective, and schema errors must name the key.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from flexopt.control import ConstantGain, backward_recursion
from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions
from flexopt.simulation.identification import identify, record_run, true_parameters
from flexopt.studies import StudyError, parse_study
from flexopt.trajectories import quintic
from conftest import OPTIMAL_M5, PAPER_MOTION_3S, study_toml

pytestmark = pytest.mark.numerics

TH0, THF = [0.0, 0.0], [math.pi / 2, math.pi / 2]
OPTS = SimulationOptions(t_after=0.5)


@pytest.fixture(scope="module")
def quintic3(model):
    """The quintic at t_f = 3 s and its backward recursion on the nominal model."""
    return backward_recursion(model, quintic(TH0, THF, 3.0))


def _record(model, source, pert, tip_noise, seed=3):
    run = ClosedLoop(source, ConstantGain.paper(), OPTS).simulate(model, pert)
    assert run.ok
    return record_run(run, tip_noise=tip_noise, seed=seed)


def test_identification_noise_free_is_tight(model, quintic3):
    plant = Perturbation(m_tip_scale=1.1, EI_scale=0.8)
    rec = _record(model, quintic3, plant, tip_noise=1e-8)
    res = identify(model, rec, kinds=("m_tip", "EI"), per_link=False)
    truth = true_parameters(model.arm, plant.apply(model.arm), res.specs)
    assert res.success, res.message
    np.testing.assert_allclose(truth, [1.1, 0.8])
    assert np.max(res.relative_errors(truth)) < 1e-5
    assert np.all(res.ci95 < 1e-4)
    # the fit started from the nominal scales: it moved by the whole error
    assert abs(res.value("EI_scale") - 1.0) > 0.19


def test_identification_noisy_within_ci(model, quintic3):
    plant = Perturbation.paper(seed=5)  # the paper's parameter errors, initial errors and angle noise
    rec = _record(model, quintic3, plant, tip_noise=1e-4)
    res = identify(model, rec, kinds=("m_tip", "EI"), per_link=False)
    truth = true_parameters(model.arm, plant.apply(model.arm), res.specs)
    assert res.success, res.message
    assert np.max(res.relative_errors(truth)) < 0.02  # the 2 %
    assert np.all(res.covers(truth)), (res.values, res.ci95, truth)
    assert np.all(res.ci95 > 0)
    assert 0.7 < res.reduced_chi2 < 1.3  # the declared noise explains the misfit
    # the unknown initial joint errors are found too (1e-2 rad per joint)
    np.testing.assert_allclose(res.initial_states[0][:2], quintic3.desired(np.array([0.0])).theta[0] + 1e-2,
                               atol=1e-4)


def test_identification_damping_kind(model, quintic3):
    plant = Perturbation(EI_scale=0.9, plant_damping=0.02)
    rec = _record(model, quintic3, plant, tip_noise=1e-6)
    res = identify(model, rec, kinds=("EI", "damping"), per_link=False)
    truth = true_parameters(model.arm, plant.apply(model.arm), res.specs)
    assert res.names == ("EI_scale", "damping")
    np.testing.assert_allclose(res.values, truth, rtol=1e-3, atol=2e-4)


STUDY = study_toml(name="adapt-test", arm={"preset": "table1"}, motion=PAPER_MOTION_3S,
                   planners=[{"kind": "quintic"}, OPTIMAL_M5], controller={"Kp": [13.0, 10.0], "Kd": [0.2, 0.2]},
                   simulation={"t_after": 0.5},
                   scenarios=[{"name": "nominal"}, {"name": "params", "m_tip_scale": 1.1, "EI_scale": 0.8}])


def test_adapt_study_lowers_the_residual(tmp_path):
    from flexopt.studies import run_study
    from flexopt.studies.results import ADAPT

    ld = parse_study(STUDY + "\n[adapt]\niterations = 1\nplanner = \"opt\"\n", "adapt-test.toml")
    run = run_study(ld, tmp_path / "out", parts=("runs",))
    assert run.ok, run.failures
    tab = pd.read_csv(tmp_path / "out" / ADAPT)
    assert list(tab["iteration"]) == [0, 1]
    assert (tab["status"] == "success").all()
    before, after = tab["residual_mm"]
    assert after < 0.1 * before, (before, after)  # 16 mm -> 0.2 mm measured
    assert after < 0.5
    first = tab.iloc[0]
    assert abs(first["EI_scale"] - 0.8) < 1e-3 and abs(first["m_tip_scale"] - 1.1) < 1e-3
    assert first["EI_scale_truth"] == pytest.approx(0.8)
    # iteration 1 planned on the identified model
    assert tab.iloc[1]["planned_EI_scale"] == pytest.approx(first["EI_scale"])
    # the adapted plan's torques stay within 1.5x the nominal plan's
    assert tab["peak_u1"].iloc[1] < 1.5 * tab["peak_u1"].iloc[0]
    # the HTML report shows the table (identified against truth per iteration)
    from flexopt.reports.html import html_text
    from flexopt.studies.results import load_results

    html = html_text(load_results(tmp_path / "out"), figures=[])
    assert 'id="adapt"' in html and "EI_scale identified" in html


@pytest.mark.parametrize("extra, key, words", [
    ("[adapt]\niterations = 0\n", "adapt.iterations", ">= 1"),
    ("[adapt]\niteration = 2\n", "adapt.iteration", "did you mean 'iterations'"),
    ("[adapt]\nscenario = \"param\"\n", "adapt.scenario", "did you mean 'params'"),
    ("[adapt]\nplanner = \"quintic\"\n", "adapt.planner", "optimal"),
    ("[adapt]\ncontroller = \"pd\"\n", "adapt.controller", "no controller"),
    ("[adapt]\nidentify = [\"EI\", \"mass\"]\n", "adapt.identify[1]", "not an allowed value"),
    ("[adapt]\nstrain_gauge_noise = -1.0\n", "adapt.strain_gauge_noise", ">= 0"),
])
def test_adapt_schema_errors_name_the_key(extra, key, words):
    with pytest.raises(StudyError) as info:
        parse_study(STUDY + "\n" + extra, "bad.toml")
    msg = str(info.value)
    assert f"{key}:" in msg and words in msg, msg


def test_adapt_needs_a_parameter_scenario():
    text = STUDY.split("[[scenarios]]\nname = \"params\"")[0] + "\n[adapt]\n"
    with pytest.raises(StudyError) as info:
        parse_study(text, "bad.toml")
    assert "adapt.scenario:" in str(info.value)


# ----------------------------------------------------------------------------- robust planning
def test_ensemble_rules():
    from flexopt.planners.robust import Ensemble

    c = Ensemble.from_ranges({"m_tip_scale": [1.0, 1.2], "EI_scale": [0.8, 1.0]}, "corners")
    assert c.size == 5 and np.isclose(c.weights.sum(), 1.0)
    assert {(p.m_tip_scale, p.EI_scale) for p in c.plants} >= {(1.0, 0.8), (1.2, 1.0), (1.0, 1.0), (1.2, 0.8)}
    g = Ensemble.from_ranges({"EI_scale": [0.8, 1.2]}, "gauss-hermite", order=3)
    x = np.array([p.EI_scale for p in g.plants])
    # Gauss-Hermite of N(1.0, 0.1^2): exact mean and variance
    assert np.dot(g.weights, x) == pytest.approx(1.0)
    assert np.dot(g.weights, (x - 1.0) ** 2) == pytest.approx(0.01)
    assert g.mean_plant().EI_scale == pytest.approx(1.0)
    from flexopt.diagnostics import OptionError

    with pytest.raises(OptionError, match="unknown ensemble parameter"):
        Ensemble.from_ranges({"EI": [0.8, 1.0]})
    with pytest.raises(OptionError, match="low <= high"):
        Ensemble.from_ranges({"EI_scale": [1.0, 0.8]})


def test_robust_plan_lowers_its_ensemble_objective(model):
    from flexopt.planners.robust import Ensemble, RobustPlanProblem

    ens = Ensemble.from_ranges({"EI_scale": [0.8, 1.0]}, "corners")
    prob = RobustPlanProblem(model, TH0, THF, 3.0, 2, ens, ConstantGain(np.array([13.0, 10.0]), np.array([0.4, 0.4])),
                             SimulationOptions(t_after=0.5), stride=5)
    res = prob.solve(maxiter=4)
    assert res.status in ("converged", "max_iterations")
    assert res.J_robust < 0.8 * res.J_robust_start, (res.J_robust_start, res.J_robust)
    # the objective is what an independent closed loop measures: the RMS residual of each plant
    loop = ClosedLoop(res.recursion, prob.gain, prob.options)
    t, e, status = loop.tip_error(model, ens.plants[0])
    win = e[t >= 3.0 - 1e-12]
    assert status == "success"
    assert np.sqrt(np.mean(np.sum(win ** 2, axis=1))) * 1e3 == pytest.approx(res.per_plant_mm[0], rel=0.05)


def test_robust_worst_case_statistic_runs_and_does_not_worsen(model):
    from flexopt.planners.robust import Ensemble, RobustPlanProblem

    ens = Ensemble.from_ranges({"EI_scale": [0.85, 1.0]}, "corners", center=False)
    prob = RobustPlanProblem(model, TH0, THF, 3.0, 1, ens, ConstantGain(np.array([13.0, 10.0]), np.array([0.4, 0.4])),
                             SimulationOptions(t_after=0.3), statistic="worst", stride=10, u_limit_ratio=1.5)
    res = prob.solve(maxiter=3)
    assert res.statistic == "worst"
    assert res.J_robust <= res.J_robust_start
    assert res.J_robust == pytest.approx(float(np.max(res.per_plant_mm ** 2)) + prob.torque_term(res.B), rel=1e-9)
    assert np.all(np.isnan(res.per_plant_joint_mrad))  # no joint term


def test_secant_jacobian_is_exact_on_a_linear_map_and_meets_the_secant_condition():
    from flexopt.planners.robust import SecantJacobian

    rng = np.random.default_rng(3)
    A = rng.standard_normal((6, 3))
    lin = SecantJacobian(lambda x: A @ x + 1.0, h=1e-6, refresh=3)
    xs = [rng.standard_normal(3) for _ in range(7)]
    for x in xs:  # forward differences and Broyden updates both reproduce a linear map's Jacobian
        assert np.allclose(lin(x), A, atol=1e-6)
    assert (lin.n_fd, lin.n_secant) == (3, 4)  # calls 1, 4, 7 by differences, the others by updates

    f = lambda x: np.array([np.sin(x[0]) * x[1], x[0] ** 2 + np.exp(x[1]), x[0] * x[1] ** 3])  # noqa: E731
    jac = SecantJacobian(f, h=1e-7, refresh=10)
    x0, x1 = np.array([0.3, -0.2]), np.array([0.35, -0.1])
    J0 = jac(x0)
    exact0 = np.array([[np.cos(0.3) * -0.2, np.sin(0.3)], [0.6, np.exp(-0.2)], [(-0.2) ** 3, 3 * 0.3 * 0.04]])
    assert np.allclose(J0, exact0, atol=1e-5)
    J1 = jac(x1)
    assert np.allclose(J1 @ (x1 - x0), f(x1) - f(x0), atol=1e-12)  # the secant condition
    assert jac.n_secant == 1 and not np.allclose(J1, J0)


# ----------------------------------------------------------------------------- robustness-aware PD design
def test_design_gains_picks_the_best_feasible_candidate_inside_the_bound(model, quintic3):
    from flexopt.planners.robust import Ensemble, design_gains
    from flexopt.simulation.closed_loop import zoh_velocity_gain_limit

    ens = Ensemble.from_ranges({"EI_scale": [0.8, 1.0]}, "corners", center=False)
    opts = SimulationOptions(t_after=0.6)
    d = design_gains(model, quintic3, ens, opts, kp_scales=(0.1, 1.0), kd_fractions=(0.25, 0.9), joint_tol=0.05)
    assert d.status == "designed" and len(d.candidates) == 4
    lim = min(float(np.min(zoh_velocity_gain_limit(p.plant(model), opts.sample_period, th) / d.kd_bound))
              for p in ens.plants for th in (TH0, THF))
    assert lim >= 1.0 - 1e-12  # the bound is the smallest over the motion's points (ends included)
    for c in d.candidates:
        assert np.all(c.Kd < d.kd_bound)  # inside the sampled-loop bound
        assert c.feasible == (c.spectral_radius < 1.0 and c.end_joint_error <= 0.05)
    feas = [c for c in d.candidates if c.feasible]
    assert d.best.residual_mm == min(c.residual_mm for c in feas)
    np.testing.assert_array_equal(d.gain.Kd, d.best.Kd)
    # the candidates' figures are what an independent closed loop measures
    run = ClosedLoop(quintic3, d.gain, opts).summary(model, ens.plants[0])
    peaks = [ClosedLoop(quintic3, d.gain, opts).summary(model, p).metrics.residual_peak * 1e3 for p in ens.plants]
    assert run.status == "success"
    assert d.best.residual_mm == pytest.approx(float(np.dot(ens.weights, peaks)), rel=1e-9)
    # an impossible joint tolerance: nothing is feasible, the base gain is kept
    d0 = design_gains(model, quintic3, ens, opts, kp_scales=(1.0,), kd_fractions=(0.5,), joint_tol=1e-12)
    assert d0.status == "no_feasible_gain" and d0.best is None
    np.testing.assert_array_equal(d0.gain.Kp, ConstantGain.paper().Kp)


def test_robust_plan_with_designed_gains_and_joint_term(model):
    from flexopt.planners.robust import Ensemble, RobustPlanProblem

    ens = Ensemble.from_ranges({"EI_scale": [0.85, 1.0]}, "corners", center=False)
    prob = RobustPlanProblem(model, TH0, THF, 3.0, 1, ens, ConstantGain.paper(), SimulationOptions(t_after=0.4),
                             stride=10, joint_weight=1.0,
                             gain_design={"kp_scales": (0.25, 1.0), "kd_fractions": (0.5,), "joint_tol": 0.1})
    res = prob.solve(maxiter=3, refresh=2)
    assert res.gain_status == "designed"
    np.testing.assert_array_equal(res.Kd, prob.design.gain.Kd)
    assert res.J_robust <= res.J_robust_start + 1e-12 or res.J_robust <= prob.cost(res.B)
    # J_k = tip MS + w x joint MS: the objective's parts are the RMS figures of the result
    J = prob.per_plant(res.B)
    np.testing.assert_allclose(J, res.per_plant_mm ** 2 + res.per_plant_joint_mrad ** 2, rtol=1e-9)
    assert np.all(res.per_plant_joint_mrad > 0)


@pytest.mark.parametrize("extra, key, words", [
    ('kd_fractions = [0.5, 1.0]', "controllers[0].kd_fractions[1]", "must be < 1"),
    ('joint_tol = 0.0', "controllers[0].joint_tol", "must be > 0"),
    ('ranges = { EI = [0.8, 1.0] }', "controllers[0]", "unknown ensemble parameter 'EI'"),
])
def test_designed_controller_schema_errors_name_the_key(extra, key, words):
    text = STUDY.replace("[controller]\nKp = [13.0, 10.0]\nKd = [0.2, 0.2]\n",
                         f'[[controllers]]\nname = "designed"\nkind = "designed"\n{extra}\n', 1)
    assert "[controller]" not in text
    with pytest.raises(StudyError) as info:
        parse_study(text, "bad.toml")
    msg = str(info.value)
    assert key in msg and words in msg, msg


def test_designed_controller_runs_in_a_study(tmp_path, model):
    """A ``kind = "designed"`` controller: the runs use the gains design_gains picks for the plan."""
    from flexopt.planners.robust import Ensemble, design_gains
    from flexopt.studies import run_study
    from flexopt.studies.results import SUMMARY

    ctrl = ('[[controllers]]\nname = "designed"\nkind = "designed"\nranges = { EI_scale = [0.8, 1.0] }\n'
            'kp_scales = [0.25, 1.0]\nkd_fractions = [0.5]\njoint_tol = 0.2\nwindow = 0.5\n')
    text = STUDY.replace("[controller]\nKp = [13.0, 10.0]\nKd = [0.2, 0.2]\n", ctrl, 1)
    opt = '[[planners]]\nname = "opt"\nkind = "optimal"\nm = 5\noptimizer = "least-squares"\ntarget_ratio = 1e-6\n'
    assert opt in text
    text = text.replace(opt, "")  # the quintic only
    run = run_study(parse_study(text, "designed.toml"), tmp_path / "out", parts=("runs",))
    assert run.ok, run.failures
    tab = pd.read_csv(tmp_path / "out" / SUMMARY)
    row = tab[(tab["controller"] == "designed") & (tab["scenario"] == "nominal")].iloc[0]
    # the same design by hand, and the same closed loop
    src = backward_recursion(model, quintic(TH0, THF, 3.0))
    opts = SimulationOptions(t_after=0.5)
    d = design_gains(model, src, Ensemble.from_ranges({"EI_scale": [0.8, 1.0]}), opts, kp_scales=(0.25, 1.0),
                     kd_fractions=(0.5,), joint_tol=0.2)
    assert d.status == "designed"
    m = ClosedLoop(src, d.gain, opts).summary(model, Perturbation()).metrics
    assert row["residual_peak_m"] == pytest.approx(m.residual_peak, rel=1e-6)


def test_designed_controller_runs_a_robust_plan_with_the_gains_it_was_shaped_for(model):
    """A robust entry with gains = "design" records its gains; a designed controller of the same keys uses
    them (a re-design on the final plan may pick others); other keys design anew."""
    from flexopt.studies.planners.base import PlanProblem
    from flexopt.studies.controllers import DesignedController
    from flexopt.studies.planners.robust import RobustPlanner
    from flexopt.studies.tasks import plan_record

    keys = dict(ranges={"EI_scale": [0.85, 1.0]}, kp_scales=[0.25, 1.0], kd_fractions=[0.5], joint_tol=0.1)
    entry = RobustPlanner(kind="robust", m=1, gains="design", window=0.4, maxiter=2, refresh=2, **keys)
    res = entry.plan(PlanProblem(model, np.asarray(TH0), np.asarray(THF), 3.0, 1e-8, 1e-10))
    rec = plan_record(res)
    assert rec.planned_gain["Kd"] == np.asarray(res.Kd).tolist()
    same = DesignedController(kind="designed", window=0.4, **keys)
    g = same.build_for_plan(model, res.recursion, 0.002, rec.planned_gain)
    np.testing.assert_array_equal(g.Kp, res.Kp)
    np.testing.assert_array_equal(g.Kd, res.Kd)
    other = DesignedController(kind="designed", window=0.4, **{**keys, "kp_scales": [0.1]})
    g2 = other.build_for_plan(model, res.recursion, 0.002, rec.planned_gain)
    np.testing.assert_allclose(g2.Kp, 0.1 * ConstantGain.paper().Kp)  # its own design: the only candidate


def test_robust_plan_on_gauss_hermite_nodes_weights_the_plants(model):
    """A Gauss-Hermite ensemble: the objective is the weighted mean of the per-plant figures (not the plain mean)."""
    from flexopt.planners.robust import Ensemble, RobustPlanProblem

    ens = Ensemble.from_ranges({"EI_scale": [0.8, 1.0]}, "gauss-hermite", order=3)
    assert not np.allclose(ens.weights, ens.weights[0])  # the centre node weighs 2/3
    prob = RobustPlanProblem(model, TH0, THF, 3.0, 1, ens, ConstantGain(np.array([13.0, 10.0]), np.array([0.4, 0.4])),
                             SimulationOptions(t_after=0.3), stride=10)
    res = prob.solve(maxiter=3, refresh=2)
    J = prob.per_plant(res.B)
    assert res.J_robust == pytest.approx(float(np.dot(ens.weights, J)), rel=1e-9)
    assert res.J_robust < res.J_robust_start
