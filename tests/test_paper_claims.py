"""The paper's Sec. 4.2 claims as inequalities between computed quantities.

Setup (paper Sec. 4.2): Table-1 arm, two clamped modes per link, nominal
plant without elastic damping, Theta (0, 0) -> (pi/2, pi/2), quintic joint
motion, plant starting from REST while the desired elastic motion starts at
Q_d(t0) != 0.

Sampling.  The experiment's constant gains (``ConstantGain.paper()``) run
with the DEFAULT digital controller, ``SimulationOptions()`` (2 ms zero-order
hold, exact joint velocity).  The testbed's own 5 ms is unstable with those
gains in this model whatever the velocity estimate (checked below:
``test_testbed_period_is_unstable_with_paper_gains``); the testbed-like
measurement chain (filtered backward difference of 14400/2000-count encoder
angles) is checked at 1 ms.  The time-scheduled K = k(t) [I, 0.5 I] of
Sec. 4.2 (``schedule_gain`` along the method's desired motion, k ~ 8-10,
Kd ~ 4-5) needs Ts <= ~0.15 ms (2 J_2 / Kd_2) and runs at 0.1 ms.  Every run
checks that its own linearised sampled loop is stable (spectral radius < 1).
The same gain is used for the method and the baselines.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexopt.control import ConstantGain, schedule_gain
from flexopt.simulation import PLANNERS, Perturbation, SimulationOptions, simulate, tf_sweep
from flexopt.simulation.stability import check_sampled_loop

pytestmark = pytest.mark.numerics

TH0 = np.zeros(2)
THF = np.array([np.pi / 2, np.pi / 2])
OPTIONS = {
    "paper": SimulationOptions(),  # the default digital controller
    "sched": SimulationOptions(sample_period=1e-4, output_period=1e-3),
    "testbed": SimulationOptions(sample_period=1e-3, velocity="difference", velocity_filter_hz=50.0,
                                 encoder_counts=(14400, 2000)),
}


@pytest.fixture(scope="module")
def lengths(model):
    return np.array([link.length for link in model.arm.links])


@pytest.fixture(scope="module")
def sources(model):
    return {(name, tf): PLANNERS[name](model, TH0, THF, tf) for name in PLANNERS for tf in (5.0, 3.0)
            if not (name != "method" and tf == 3.0)}


@pytest.fixture(scope="module")
def gains(model, sources):
    return {"paper": ConstantGain.paper(), "testbed": ConstantGain.paper(),
            ("sched", 5.0): schedule_gain(model, sources[("method", 5.0)]),
            ("sched", 3.0): schedule_gain(model, sources[("method", 3.0)])}


@pytest.fixture(scope="module")
def run(model, sources, gains):
    cache = {}

    def _run(planner, tf, gain, disturbed=False):
        key = (planner, tf, gain, disturbed)
        if key not in cache:
            g = gains[(gain, tf)] if gain == "sched" else gains[gain]
            res = simulate(model, sources[(planner, tf)], g, OPTIONS[gain],
                           Perturbation.paper() if disturbed else None)
            assert res.ok, res.status
            assert res.metrics.sampled_spectral_radius < 1.0  # the sampled loop is locally stable
            assert "sampled_loop_unstable" not in {w.code for w in res.metrics.warnings}
            cache[key] = res
        return cache[key]
    return _run


@pytest.mark.parametrize("gain, negligible, factor", [("paper", 2e-3, 5.0), ("sched", 1e-3, 5.0)])
def test_slow_motion_negligible_residual_far_below_rigid_baselines(run, lengths, gain, negligible, factor):
    """t_f = 5 s: residual tip vibration negligible with the method, several times below both baselines."""
    method = run("method", 5.0, gain).metrics
    assert np.all(method.residual_peak_tip / lengths < negligible)
    for baseline in ("rigid", "zvd"):
        other = run(baseline, 5.0, gain).metrics
        ratio = other.residual_peak_tip / method.residual_peak_tip
        print(f"{gain}: {baseline}/method residual peak per link = {ratio}")
        assert np.all(ratio >= factor)
        assert np.all(other.residual_peak_tip / lengths >= negligible / 2)  # the baselines do vibrate


@pytest.mark.parametrize("gain", ["paper", "sched"])
def test_slow_motion_reaches_goal(run, gain):
    """The joints reach Theta_f with small error (Figs. 5-6), better than rigid computed torque at t_f."""
    m = run("method", 5.0, gain).metrics
    assert m.final_joint_error < 2e-2 and m.end_joint_error < 2e-2
    assert m.final_joint_error < 0.5 * run("rigid", 5.0, gain).metrics.final_joint_error
    assert m.valid


def test_disturbed_plant_still_reaches_goal_with_small_vibration(run, lengths):
    """Perturbation.paper(): joint positioning still achieved, small residual vibration (Figs. 11-14)."""
    for gain, at_tf, at_end in (("sched", 5e-2, 5e-2), ("paper", 1e-1, 2e-2)):
        m = run("method", 5.0, gain, disturbed=True).metrics
        nominal = run("method", 5.0, gain).metrics
        rigid = run("rigid", 5.0, gain, disturbed=True).metrics
        print(f"{gain}, disturbed: error at t_f {m.final_joint_error:.3g}, at t_f + 2 s "
              f"{m.end_joint_error:.3g} rad; residual peak {m.residual_peak_tip} m (rigid {rigid.residual_peak_tip})")
        # the constant gains are slow (Kp_1 = 13 N m/rad on ~8.5 kg m^2): the error left at t_f by the
        # heavier tips shrinks within the 2 s window (rad; the motion is |Theta_f| = 2.2 rad)
        assert m.final_joint_error < at_tf and m.end_joint_error < at_end
        assert np.all(m.residual_peak_tip / lengths < 2e-2)
        assert np.all(m.residual_peak_tip > nominal.residual_peak_tip)  # the disturbance is felt ...
        assert m.residual_peak < rigid.residual_peak  # ... yet the method still beats rigid computed torque


@pytest.mark.parametrize("gain, err_factor", [("paper", 2.0), ("sched", 3.0)])
def test_fast_plain_quintic_tracks_worse(run, gain, err_factor):
    """t_f = 3 s with the plain quintic (Fig. 17): clearly worse tracking and residual vibration than at 5 s."""
    fast = run("method", 3.0, gain).metrics
    slow = run("method", 5.0, gain).metrics
    print(f"{gain}: t_f=3 vs 5: final error {fast.final_joint_error:.3g} vs {slow.final_joint_error:.3g}, "
          f"residual {fast.residual_peak:.3g} vs {slow.residual_peak:.3g}")
    assert fast.final_joint_error > err_factor * slow.final_joint_error
    assert fast.end_joint_error > err_factor * slow.end_joint_error
    assert fast.residual_peak > 5 * slow.residual_peak
    assert fast.e2 > 100 * slow.e2
    # the desired deflection leaves the small-deflection range at 3 s, not at 5 s
    threshold = OPTIONS[gain].validity_threshold
    assert fast.peak_deflection_ratio_desired > threshold > slow.peak_deflection_ratio_desired
    assert not fast.valid and slow.valid


def test_testbed_measurement_chain_keeps_the_slow_motion_claim(run, lengths):
    """Encoder angles (14400 / 2000 counts), filtered backward difference (50 Hz), 1 ms: still far below rigid."""
    method = run("method", 5.0, "testbed").metrics
    rigid = run("rigid", 5.0, "testbed").metrics
    exact = run("method", 5.0, "paper").metrics
    ratio = rigid.residual_peak_tip / method.residual_peak_tip
    print(f"testbed chain: method residual {method.residual_peak_tip} m, rigid/method {ratio}")
    assert np.all(method.residual_peak_tip / lengths < 5e-3)
    assert np.all(ratio >= 2.5) and rigid.residual_peak >= 4 * method.residual_peak
    # the coarse joint-2 encoder (3.1 mrad) is what the second link feels
    assert method.residual_peak_tip[1] > exact.residual_peak_tip[1]
    assert method.final_joint_error < 2e-2


def test_testbed_period_is_unstable_with_paper_gains(model, sources, gains):
    """5 ms (the testbed's period): no first-order filtered difference stabilises the paper's gains here.

    The default 2 ms is stable with a factor 2 of gain margin on Kp and on Kd, nominal and disturbed.
    The scheduled gain is far beyond any of these periods, filter or not.
    """
    src = sources[("method", 5.0)]
    disturbed = Perturbation.paper().plant(model)
    paper = ConstantGain.paper()

    def radius(plant, gain, **kw):
        return check_sampled_loop(plant, src, gain, SimulationOptions(**kw), n_points=3).max_spectral_radius

    testbed = [radius(model, paper, sample_period=0.005, velocity="difference", velocity_filter_hz=fc)
               for fc in (2.0, 5.0, 10.0, 20.0, 30.0, 50.0, 100.0, None)]
    exact = radius(model, paper, sample_period=0.005)
    print(f"5 ms: exact velocity rho = {exact:.4g}; filtered difference rho = {np.round(testbed, 4)}")
    assert min(testbed) > 1.05 and exact > 1.05
    for plant in (model, disturbed):
        for g in (paper, ConstantGain(Kp=2 * paper.Kp, Kd=paper.Kd), ConstantGain(Kp=paper.Kp, Kd=2 * paper.Kd)):
            assert radius(plant, g) < 1.0
    for fc in (10.0, 50.0, None):
        assert radius(model, gains[("sched", 5.0)], velocity="difference", velocity_filter_hz=fc) > 1.0
    assert radius(model, gains[("sched", 5.0)], sample_period=1e-4) < 1.0


def test_testbed_period_simulation_agrees(model, sources, lengths):
    """The analysis above in simulation: at 5 ms the testbed estimate lets the tips vibrate ~100x more."""
    opts = SimulationOptions(sample_period=0.005, velocity="difference", velocity_filter_hz=20.0)
    res = simulate(model, sources[("method", 5.0)], ConstantGain.paper(), opts)
    default = simulate(model, sources[("method", 5.0)], ConstantGain.paper())
    assert res.metrics.sampled_spectral_radius > 1.0
    assert "sampled_loop_unstable" in {w.code for w in res.metrics.warnings}
    print(f"5 ms testbed estimate: residual {res.metrics.residual_peak_tip} m "
          f"against {default.metrics.residual_peak_tip}")
    assert np.all(res.metrics.residual_peak_tip > 10 * default.metrics.residual_peak_tip)


def test_initial_elastic_error_rises_steeply_for_fast_motion(model):
    """Fig. 3: |e|^2(t_f) rises steeply as t_f shrinks; report the critical t_f of the envelope criterion."""
    s = tf_sweep(model, TH0, THF)
    assert all(st == "success" for st in s.status)
    assert s.e2_at(2.0) > 100 * s.e2_at(5.0)
    assert s.e2_at(3.0) > 10 * s.e2_at(5.0)
    assert np.all(np.diff(s.envelope) <= 0) and np.all(s.envelope >= s.e2)
    # not monotone: dips where t_f fits whole periods
    assert np.any(np.diff(s.e2) > 0)
    print(f"critical t_f = {s.critical_tf} s (envelope >= {s.threshold:g} x slow level = {s.level:.3g})")
    assert s.critical_tf is not None and 2.0 <= s.critical_tf <= 4.0
