"""The loop a real arm has (issue 22): delay, strain gauges, friction, linear laws on the measured errors, and
the sampled-loop check that includes them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexopt.control import ConstantGain, backward_recursion
from flexopt.control.linear import (ControlLaw, LinearFeedback, LQGWeights, gauge_prefilter, joint_integral, lqg_at,
                                    strain_rate_feedback)
from flexopt.diagnostics import OptionError
from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions
from flexopt.simulation.loop import JointFriction, StrainGauges
from flexopt.simulation.stability import sampled_loop_radii
from flexopt.trajectories import quintic

pytestmark = pytest.mark.numerics

THF = [math.pi / 2, math.pi / 2]
PAPER = ConstantGain(np.array([13.0, 10.0]), np.array([0.2, 0.2]))
SOFT = ConstantGain(np.array([1.3, 1.0]), np.array([0.4, 0.05]))


@pytest.fixture(scope="module")
def plan(model):
    rec = backward_recursion(model, quintic([0.0, 0.0], THF, 5.0))
    assert rec.ok
    return rec


def simulate_lti(law: LinearFeedback, e: np.ndarray) -> np.ndarray:
    """The law's output on an error sequence e (k, ny), in plain numpy (the reference for the kernel)."""
    z = law.Z0 @ e[0]
    out = []
    for ek in e:
        out.append(law.C @ z + law.D @ ek)
        z = law.A @ z + law.B @ ek
    return np.array(out)


def test_strain_rate_law_is_the_filtered_difference_of_a_ramp():
    # eps_k = c k Ts on each gauge: r_k = c (1 - beta^k) exactly (started at rest), u = Ks r
    Ts, fc, c = 0.002, 20.0, 0.3
    beta = math.exp(-2 * math.pi * fc * Ts)
    law = strain_rate_feedback([2.0, -1.0], Ts, 2, 2, fc)
    k = np.arange(200)
    e = np.zeros((k.size, 4))
    e[:, 2] = e[:, 3] = c * k * Ts
    u = simulate_lti(law, e)
    r = c * (1.0 - beta ** k)
    np.testing.assert_allclose(u[:, 0], 2.0 * r, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(u[:, 1], -1.0 * r, rtol=1e-12, atol=1e-14)


def test_series_and_parallel_compose_like_their_parts():
    rng = np.random.default_rng(3)
    e = rng.normal(size=(300, 4))
    Ts = 0.002
    pre = gauge_prefilter(Ts, 2, 2, 30.0)
    law = strain_rate_feedback([1.0, 0.5], Ts, 2, 2, 20.0)
    integ = joint_integral([0.7, 0.2], Ts, 2, 2)
    np.testing.assert_allclose(simulate_lti(law.after(pre), e), simulate_lti(law, simulate_lti(pre, e)),
                               rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(simulate_lti(law.parallel(integ), e), simulate_lti(law, e) + simulate_lti(integ, e),
                               rtol=1e-11, atol=1e-12)
    # the integral of a constant joint error grows by Ts e per sample
    const = np.zeros((50, 4))
    const[:, 0] = 1.0
    np.testing.assert_allclose(simulate_lti(integ, const)[:, 0], 0.7 * Ts * np.arange(50), rtol=1e-12)


def test_a_zero_linear_part_leaves_the_paper_loop_unchanged(model, plan):
    opts = SimulationOptions()
    pert = Perturbation.paper()
    plain = ClosedLoop(plan, PAPER, opts).simulate(model, pert)
    law = ClosedLoop(plan, ControlLaw(PAPER, LinearFeedback.none(2)), opts).simulate(model, pert)
    np.testing.assert_array_equal(plain.u, law.u)
    np.testing.assert_array_equal(plain.tip, law.tip)


def test_a_static_law_on_the_joint_errors_is_a_stiffness(model, plan):
    # Kp through the linear part (D on the joint errors) = Kp in Eq. (13)
    opts = SimulationOptions(velocity="difference", velocity_filter_hz=50.0, encoder_counts=(14400, 2000))
    D = np.zeros((2, 2))
    D[:, :2] = np.diag(SOFT.Kp)
    lin = LinearFeedback(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), D, np.zeros((0, 2)), 2, 0, "Kp")
    a = ClosedLoop(plan, SOFT, opts).simulate(model, Perturbation.paper())
    b = ClosedLoop(plan, ControlLaw(ConstantGain(np.zeros(2), SOFT.Kd), lin), opts).simulate(model,
                                                                                        Perturbation.paper())
    scale = np.max(np.abs(a.u))
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9 * scale)


def test_the_delay_applies_the_feedback_d_samples_late_on_a_timely_feedforward(model, plan):
    d = 2
    opts = SimulationOptions(delay_samples=d)
    loop = ClosedLoop(plan, SOFT, opts)
    r = loop.simulate(model, Perturbation.paper())
    fb = SOFT.Kp * (loop.theta_d - r.theta_meas) + SOFT.Kd * (loop.dtheta_d - r.dtheta_meas)
    np.testing.assert_allclose(r.u[:d], loop.u_ff[:d], rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.u[d:], loop.u_ff[d:] + fb[:-d], rtol=1e-12, atol=1e-12)


def test_lqg_at_its_design_point_has_the_separation_principle_spectrum(model):
    # the closed loop of the plant and the LQG (with the delay line) has the regulator's and the estimator's
    # eigenvalues (and zeros for the delay line): the radius of the assembled recursion is their largest
    opts = SimulationOptions.testbed()
    w = LQGWeights()
    G = model.gauge_matrix("tip")
    des = lqg_at(model, THF, opts.sample_period, opts.delay_samples, G, w, opts.measurement_std(2))
    Gq = np.zeros((2, model.N))
    Gq[:, 2:] = G
    rho = sampled_loop_radii(model, np.array([THF]), np.zeros((1, 2)), np.zeros((1, 2)),
                             SimulationOptions.testbed(velocity="exact", velocity_filter_hz=None), des.law, Gq)[0]
    expect = max(np.max(np.abs(des.regulator_poles)), np.max(np.abs(des.estimator_poles)))
    assert expect < 1.0
    assert rho == pytest.approx(expect, abs=1e-9)


def test_the_paper_gains_are_unstable_with_one_sample_of_delay(model):
    # the check includes the delay: the paper's gains (Kd 0.2) are stable at 2 ms without it, not with it
    th = np.array([[0.0, 0.0], THF])
    Kp, Kd = np.broadcast_to(PAPER.Kp, (2, 2)), np.broadcast_to(PAPER.Kd, (2, 2))
    assert np.max(sampled_loop_radii(model, th, Kp, Kd, SimulationOptions())) < 1.0
    assert np.max(sampled_loop_radii(model, th, Kp, Kd, SimulationOptions(delay_samples=1))) > 1.0


def test_the_sampled_check_predicts_the_growth_of_a_delayed_loop(model):
    # unstable by the check (radius rho > 1, an 83 Hz pair): holding still at Theta_f, a 1e-9 rad error grows in
    # the simulated loop at log(rho) / Ts while it is small (larger, the arm's nonlinearity bounds it)
    opts = SimulationOptions(delay_samples=1, t_after=0.6, max_norm=1e9)
    rho = np.max(sampled_loop_radii(model, np.array([THF]), PAPER.Kp[None], PAPER.Kd[None], opts))
    hold = backward_recursion(model, quintic(THF, THF, 0.2))
    r = ClosedLoop(hold, PAPER, opts).simulate(model, Perturbation(dtheta0=1e-9))
    err = np.maximum.accumulate(np.abs(r.theta - r.theta_d).max(axis=1))
    sel = (err > 1e-8) & (err < 1e-5)
    assert np.count_nonzero(sel) > 50
    rate = np.polyfit(r.t[sel], np.log(err[sel]), 1)[0]
    assert rho > 1.0
    assert rate == pytest.approx(math.log(rho) / opts.sample_period, rel=0.1)


def test_friction_feedforward_removes_most_of_the_friction_error(model, plan):
    fr = JointFriction(viscous=(0.05, 0.01), coulomb=(0.0, 0.0))
    opts = SimulationOptions(friction=fr, t_after=1.0)
    plain = ClosedLoop(plan, SOFT, opts).summary(model)
    comp = ClosedLoop(plan, ControlLaw(SOFT, None, friction_feedforward=True), opts).summary(model)
    base = ClosedLoop(plan, SOFT, SimulationOptions(t_after=1.0)).summary(model)
    # viscous friction known exactly: the compensated run differs from the frictionless one only by the friction
    # of the tracking error, far less than the uncompensated run's
    err = lambda s: float(s.metrics.final_joint_error)  # noqa: E731
    assert err(plain) > 5 * abs(err(comp) - err(base))


def test_gauges_read_the_tips_with_their_noise(model, plan):
    g = StrainGauges(noise=1e-4, bias=(2e-4, 0.0))
    opts = SimulationOptions(gauges=g)
    loop = ClosedLoop(plan, ControlLaw(SOFT, LinearFeedback.none(2, 2)), opts)
    pert = Perturbation(seed=5)
    chain = loop.chain(model, pert)
    assert chain.noise.shape == (loop.t.size, 2)
    assert np.max(np.abs(chain.noise)) <= 1e-4 and np.max(np.abs(chain.noise)) > 0.9e-4
    np.testing.assert_array_equal(chain.bias, [2e-4, 0.0])
    np.testing.assert_allclose(chain.G[:, 2:], model.tip_matrix)
    np.testing.assert_array_equal(chain.noise, loop.chain(model, pert).noise)  # the seed's own stream


def test_curvature_gauges_read_the_second_derivative_at_the_hub(model):
    G = model.gauge_matrix("curvature")
    for i, (sl, ms) in enumerate(zip(model.elastic_slices, model.mode_shapes)):
        h = 1e-4 * ms.length
        x = np.array([0.0, h, 2 * h])
        phi = ms.shape(x)
        fd = (phi[2] - 2 * phi[1] + phi[0]) / h**2  # one-sided, O(h)
        np.testing.assert_allclose(G[i, sl.start - model.n: sl.stop - model.n], fd, rtol=1e-2)


def test_options_reject_what_the_loop_cannot_have():
    with pytest.raises(OptionError, match="delay_samples"):
        SimulationOptions(delay_samples=-1)
    with pytest.raises(OptionError, match="sampled controller"):
        SimulationOptions(sample_period=None, gauges=StrainGauges())
    with pytest.raises(OptionError, match="noise"):
        StrainGauges(noise=-1.0)
    with pytest.raises(OptionError, match="signal"):
        StrainGauges(signal="strain")
    tb = SimulationOptions.testbed(delay_samples=0)
    assert tb.loop == "testbed" and tb.delay_samples == 0 and tb.gauges is not None


def test_a_law_that_reads_gauges_needs_them_declared(model, plan):
    law = ControlLaw(SOFT, strain_rate_feedback([1.0, 1.0], 0.002, 2, 2))
    with pytest.raises(OptionError, match="gauge"):
        ClosedLoop(plan, law, SimulationOptions())


def test_study_testbed_loop_fills_the_preset_and_keeps_explicit_keys():
    from flexopt.studies.specs import SimulationSpec
    from flexopt.simulation.loop import TESTBED

    o = SimulationSpec(loop="testbed").build()
    for key in ("velocity", "velocity_filter_hz", "encoder_counts", "delay_samples", "gauges", "friction"):
        assert getattr(o, key) == TESTBED[key], key
    o2 = SimulationSpec.model_validate(SimulationSpec(loop="testbed", delay_samples=0).model_dump(mode="json"))
    assert o2.build().delay_samples == 0 and o2.build().gauges == TESTBED["gauges"]



def test_a_study_runs_controllers_on_both_loops(tmp_path, write_study):
    from flexopt.studies import SerialBackend, load_study, run_study
    from flexopt.studies.results import load_results

    path = write_study(
        tmp_path, name="loops",
        arm={"preset": "table1", "modes": 1},
        motion={"theta0": [0.0, 0.0], "thetaf": THF, "tf": 5.0},
        planners=[{"name": "method", "kind": "quintic"}],
        controllers=[{"name": "paper-ideal", "kind": "constant", "loop": "ideal"},
                     {"name": "lqg", "kind": "lqg"}],
        simulation={"loop": "testbed", "t_after": 1.0},
        scenarios=[{"name": "disturbed", "preset": "paper"}])
    run = run_study(load_study(path), tmp_path / "out", backend=SerialBackend(), parts=("runs",))
    assert run.ok, run.failures
    df = load_results(tmp_path / "out").summary.set_index("controller")
    assert df.loc["paper-ideal", "loop"] == "ideal" and df.loc["lqg", "loop"] == "testbed"
    assert (df["status"] == "success").all()
    assert df.loc["lqg", "sampled_spectral_radius"] < 1.0
    # the ideal entry is the paper's loop: the same run as SimulationOptions.ideal() by hand
    from flexopt.model.dynamics import ArmModel
    from flexopt.model.links import table1

    m1 = ArmModel(table1(1))
    rec = backward_recursion(m1, quintic([0.0, 0.0], THF, 5.0))
    ref = ClosedLoop(rec, ConstantGain.paper(), SimulationOptions.ideal(t_after=1.0)).summary(m1, Perturbation.paper())
    assert df.loc["paper-ideal", "residual_peak_m"] == pytest.approx(ref.metrics.residual_peak, rel=1e-9)


def test_friction_in_the_actuators_is_the_loops_friction(model):
    fr = JointFriction(viscous=(0.01, 0.002), coulomb=(0.03, 0.005), coulomb_velocity=0.07)
    from flexopt.simulation.perturbation import perturbed_model

    with_fr = perturbed_model(model, fr.apply(model.arm))
    v = np.array([0.3, -0.02])
    np.testing.assert_allclose(with_fr.joint_friction(v), fr.torque(v, 2), rtol=1e-14)
    np.testing.assert_array_equal(fr.params(model), with_fr.params)


def test_design_law_keeps_the_stable_candidates(model, plan):
    from flexopt.planners.robust import Ensemble, design_law

    ens = Ensemble.from_ranges({"EI_scale": [0.9, 1.0]}, "corners")
    opts = SimulationOptions.testbed(t_after=1.0)
    soft = ControlLaw(ConstantGain(np.array([1.3, 1.0]), np.array([0.4, 0.03])),
                      strain_rate_feedback([0.02, 0.02], 0.002, 2, 2, 20.0), True)
    d = design_law(model, plan, ens, opts, [ControlLaw(PAPER, LinearFeedback.none(2, 2)), soft], ["paper", "soft"],
                   joint_tol=0.5)
    assert [c.feasible for c in d.candidates] == [False, True]
    assert d.candidates[0].spectral_radius > 1.0 > d.candidates[1].spectral_radius
    assert d.status == "designed" and d.law is soft and d.index == 1
    none = design_law(model, plan, ens, opts, [ControlLaw(PAPER, LinearFeedback.none(2, 2))], joint_tol=0.5)
    assert none.status == "no_feasible_gain"


def test_robust_entry_shapes_the_plan_for_a_strain_rate_law_on_the_testbed_loop(model):
    from flexopt.studies.planners.base import PlanProblem
    from flexopt.studies.planners.robust import RobustPlanner

    entry = RobustPlanner(kind="robust", name="robust", gains="strain_rate", loop="testbed", m=2)
    prob = entry.problem(PlanProblem(model, np.zeros(2), np.array(THF), 5.0, 1e-8, 1e-10))
    assert prob.options.loop == "testbed" and prob.options.delay_samples == 1 and prob.options.gauges is not None
    assert prob.law_design is not None
    issues = RobustPlanner(kind="robust", name="r", gains="strain_rate").check(None, 2, 4)
    assert [i.path for i in issues] == ["loop"]


def test_the_testbed_page_quotes_the_bench_result_file():
    # docs/testbed.md's tables are the rendering of bench/results/testbed_bench.json (scripts/bench_tables.py)
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, str(root / "scripts" / "bench_tables.py"), "--check"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    page = (root / "docs" / "testbed.md").read_text()
    assert "| testbed loop, disturbed plant (mm) |" in page and "| 5 s | strain-rate, designed |" in page


def test_the_report_says_which_loop_the_runs_were_simulated_on():
    import pandas as pd

    from flexopt.reports.headline import loops_line

    one = pd.DataFrame({"controller": ["paper", "paper"], "loop": ["ideal", "ideal"]})
    assert loops_line(one) == "Simulated on the ideal loop."
    two = pd.DataFrame({"controller": ["paper-ideal", "lqg", "lqg"], "loop": ["ideal", "testbed", "testbed"]})
    assert loops_line(two) == "Simulated on: paper-ideal, the ideal loop; lqg, the testbed loop."
    assert loops_line(pd.DataFrame({"controller": ["paper"]})) == ""
