"""The paper's Sec. 4.2 claims as inequalities between computed quantities.

Setup (paper Sec. 4.2): Table-1 arm, two clamped modes per link, nominal
plant without elastic damping, Theta (0, 0) -> (pi/2, pi/2), quintic joint
motion, plant starting from REST while the desired elastic motion starts at
Q_d(t0) != 0.

Sampling.  The simulations use a 0.1 ms zero-order hold, i.e. practically
continuous control.  At the testbed's 5 ms, sampled velocity feedback on
joint 2 is unstable for Kd_2 > 2 J_2 / Ts ~ 0.18 N m s/rad in this model
(J_2 = 1/(M^-1)_22 ~ 4.5e-4 kg m^2, see ``zoh_velocity_gain_limit``): the
scheduled gain (Kd = 0.5 k, k ~ 8-10) and even the experiment's Kd_2 = 0.2
are beyond it.  Each run checks that its own gains are inside the bound.

Gains: the experiment's constants (``ConstantGain.paper()``) and the
time-scheduled K = k(t) [I, 0.5 I] of Sec. 4.2 (``schedule_gain`` along the
method's desired motion), the same gain for the method and the baselines.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexopt.control import ConstantGain, schedule_gain
from flexopt.model import ArmModel, table1
from flexopt.simulation import PLANNERS, Perturbation, SimulationOptions, simulate, tf_sweep

TH0 = np.zeros(2)
THF = np.array([np.pi / 2, np.pi / 2])
OPTS = SimulationOptions(sample_period=1e-4, output_period=1e-3, t_after=2.0)


@pytest.fixture(scope="module")
def model():
    return ArmModel(table1())


@pytest.fixture(scope="module")
def lengths(model):
    return np.array([link.length for link in model.arm.links])


@pytest.fixture(scope="module")
def sources(model):
    return {(name, tf): PLANNERS[name](model, TH0, THF, tf) for name in PLANNERS for tf in (5.0, 3.0)
            if not (name != "method" and tf == 3.0)}


@pytest.fixture(scope="module")
def gains(model, sources):
    return {"paper": ConstantGain.paper(),
            ("sched", 5.0): schedule_gain(model, sources[("method", 5.0)]),
            ("sched", 3.0): schedule_gain(model, sources[("method", 3.0)])}


@pytest.fixture(scope="module")
def run(model, sources, gains):
    cache = {}

    def _run(planner, tf, gain, disturbed=False):
        key = (planner, tf, gain, disturbed)
        if key not in cache:
            g = gains[gain] if gain == "paper" else gains[(gain, tf)]
            res = simulate(model, sources[(planner, tf)], g, OPTS, Perturbation.paper() if disturbed else None)
            assert res.ok, res.status
            assert res.metrics.zoh_gain_ratio < 1.0  # the sampled loop is inside its stability bound
            cache[key] = res
        return cache[key]
    return _run


@pytest.mark.parametrize("gain, negligible, factor", [("paper", 2e-3, 4.0), ("sched", 1e-3, 5.0)])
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


def test_slow_motion_reaches_goal(run):
    """The joints reach Theta_f with small error (Figs. 5-6), better than the rigid baselines at t_f."""
    m = run("method", 5.0, "sched").metrics
    assert m.final_joint_error < 1e-2 and m.end_joint_error < 1e-2
    assert m.final_joint_error < run("rigid", 5.0, "sched").metrics.final_joint_error
    assert m.valid


def test_disturbed_plant_still_reaches_goal_with_small_vibration(run, lengths):
    """Perturbation.paper(): joint positioning still achieved, small residual vibration (Figs. 11-14)."""
    m = run("method", 5.0, "sched", disturbed=True).metrics
    nominal = run("method", 5.0, "sched").metrics
    print("disturbed: final error", m.final_joint_error, "residual peak", m.residual_peak_tip)
    assert m.final_joint_error < 5e-2  # rad; 2 % of the 2.2 rad motion
    assert np.all(m.residual_peak_tip / lengths < 1e-2)
    assert np.all(m.residual_peak_tip > nominal.residual_peak_tip)  # the disturbance is felt ...
    for gain in ("sched", "paper"):  # ... yet the method still beats rigid computed torque on that plant
        rigid = run("rigid", 5.0, gain, disturbed=True).metrics
        method = run("method", 5.0, gain, disturbed=True).metrics
        assert method.residual_peak < rigid.residual_peak


def test_fast_plain_quintic_tracks_worse(run):
    """t_f = 3 s with the plain quintic (Fig. 17): clearly worse tracking and residual vibration than at 5 s."""
    fast = run("method", 3.0, "sched").metrics
    slow = run("method", 5.0, "sched").metrics
    print("t_f=3 vs 5: final error", fast.final_joint_error, slow.final_joint_error,
          "residual", fast.residual_peak, slow.residual_peak)
    assert fast.final_joint_error > 3 * slow.final_joint_error
    assert fast.residual_peak > 5 * slow.residual_peak
    assert fast.e2 > 100 * slow.e2
    # the desired deflection leaves the small-deflection range at 3 s, not at 5 s
    assert fast.peak_deflection_ratio_desired > OPTS.validity_threshold > slow.peak_deflection_ratio_desired
    assert not fast.valid and slow.valid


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
