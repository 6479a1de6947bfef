"""Mechanics of the closed-loop simulation layer (flexopt.simulation).

Invariants checked: exact rest under zero input, the work-energy balance of
the zero-order-hold loop, seeded noise, the paper's perturbation, metric
units, the tidy tables, the sampled-velocity stability bound, failure
reporting, and the t_f sweep envelope.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexopt.control import ConstantGain, backward_recursion
from flexopt.model import ArmModel, table1
from flexopt.simulation import (
    Perturbation,
    RigidDesired,
    SimulationOptions,
    closed_loop_point,
    critical_tf,
    metrics_table,
    rigid_desired,
    shaped_desired,
    simulate,
    tf_sweep,
    upper_envelope,
    zoh_velocity_gain_limit,
)
from flexopt.trajectories import quintic

TH0 = np.array([0.3, -0.2])
THF = np.array([0.9, 0.4])


@pytest.fixture(scope="module")
def model():
    return ArmModel(table1())


@pytest.fixture(scope="module")
def at_rest(model):
    """A zero motion (Theta0 -> Theta0): rigid computed torque is identically zero."""
    return rigid_desired(model, quintic(TH0, TH0, 1.0))


ZERO = ConstantGain(Kp=[0.0, 0.0], Kd=[0.0, 0.0])


def _energy(plant, res):
    return np.array([plant.energy(np.r_[a, b], np.r_[c, d]).total
                     for a, b, c, d in zip(res.theta, res.Q, res.dtheta, res.dQ)])


def test_zoh_rest_with_zero_input_stays_at_rest_exactly(model, at_rest):
    res = simulate(model, at_rest, ZERO, SimulationOptions(t_after=0.5))
    assert res.ok
    assert np.all(res.u == 0.0)
    assert np.all(res.theta == TH0) and np.all(res.dtheta == 0.0)
    assert np.all(res.Q == 0.0) and np.all(res.dQ == 0.0)
    assert res.metrics.residual_peak == 0.0 and res.metrics.final_joint_error == 0.0


def test_zoh_work_of_joint_torques_equals_energy_change(model):
    """No damping, no gravity: E(t) - E(t0) = work of the held torques (integrator accuracy)."""
    src = backward_recursion(model, quintic(TH0, THF, 1.5))
    opts = SimulationOptions(sample_period=0.002, t_after=0.5, rtol=1e-10, atol=1e-12)
    res = simulate(model, src, ConstantGain(Kp=[13.0, 10.0], Kd=[0.2, 0.1]), opts,
                   Perturbation(dtheta0=0.01, dq0=1e-3))
    assert res.ok
    dE = _energy(model, res) - _energy(model, res)[0]
    scale = np.max(np.abs(res.work))
    assert scale > 1e-2  # the torques did real work
    assert np.max(np.abs(dE - res.work)) < 1e-6 * scale


def test_plant_damping_dissipates_energy(model):
    """With modal damping in the plant the energy gained is strictly less than the work done."""
    src = rigid_desired(model, quintic(TH0, THF, 1.5))
    pert = Perturbation(dq0=2e-3, plant_damping=0.02)
    res = simulate(model, src, ConstantGain(Kp=[13.0, 10.0], Kd=[0.2, 0.1]),
                   SimulationOptions(sample_period=0.002, t_after=0.5), pert)
    damped = pert.plant(model)
    dE = _energy(damped, res) - _energy(damped, res)[0]
    assert dE[-1] < res.work[-1] - 1e-6
    assert np.all(np.diff(dE - res.work) <= 1e-9)  # dissipation never negative


def test_noise_is_seeded_and_bounded(model):
    src = rigid_desired(model, quintic(TH0, THF, 1.0))
    g = ConstantGain(Kp=[13.0, 10.0], Kd=[0.2, 0.1])
    opts = SimulationOptions(t_after=0.2)
    p1 = Perturbation(noise_theta=1e-3, noise_dtheta=1e-3, seed=7)
    a, b = simulate(model, src, g, opts, p1), simulate(model, src, g, opts, p1)
    c = simulate(model, src, g, opts, p1.with_seed(8))
    clean = simulate(model, src, g, opts)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.theta, b.theta)
    assert not np.array_equal(a.u, c.u)
    # the torque perturbation at the first sample is -Kp*n_theta - Kd*n_dtheta, with |n| <= amplitude
    du0 = a.u[0] - clean.u[0]
    assert np.all(np.abs(du0) <= (g.Kp + g.Kd) * 1e-3 + 1e-15) and np.any(du0 != 0)
    noise = p1.noise(20000, 2)
    assert np.max(np.abs(noise.theta)) <= 1e-3 and np.max(np.abs(noise.theta)) > 0.999e-3
    assert abs(np.mean(noise.dtheta)) < 2e-5  # centred


def test_paper_perturbation_is_applied(model, at_rest):
    pert = Perturbation.paper()
    arm = pert.apply(model.arm)
    for a, b in zip(model.arm.links, arm.links):
        assert a.m_tip * 1.1 == pytest.approx(b.m_tip) and a.EI * 0.8 == pytest.approx(b.EI)
    plant = pert.plant(model)
    # heavier tips and softer beams: every locked frequency drops
    assert np.all(plant.locked_frequencies(TH0) < model.locked_frequencies(TH0))
    res = simulate(model, at_rest, ZERO, SimulationOptions(t_after=0.0), Perturbation(
        m_tip_scale=1.1, EI_scale=0.8, dtheta0=1e-2, dq0=1e-3))
    np.testing.assert_array_equal(res.theta[0], TH0 + 1e-2)
    np.testing.assert_array_equal(res.Q[0], [1e-3, 0.0, 1e-3, 0.0])
    # the paper's stated initial tip displacements: 1.05 cm and 0.6 cm (rigid rotation + first mode)
    lengths = np.array([l.length for l in arm.links])
    tip0 = 1e-2 * lengths + res.tip[0]
    np.testing.assert_allclose(tip0, [0.0105, 0.006], rtol=0.1)


def test_metrics_units_and_definitions(model, at_rest):
    """Residual tip metrics are the peak / RMS of w_i(L_i) in metres over [t_f, t_f + t_after]."""
    res = simulate(model, at_rest, ZERO, SimulationOptions(t_after=1.0), Perturbation(dq0=1e-3))
    m = res.metrics
    phi_tip = np.array([ms.tip[0] for ms in model.mode_shapes])
    np.testing.assert_allclose(res.tip[0], 1e-3 * phi_tip)
    win = res.t >= res.tf - 1e-12
    np.testing.assert_allclose(m.residual_peak_tip, np.max(np.abs(res.tip[win]), axis=0))
    np.testing.assert_allclose(m.residual_rms_tip, np.sqrt(np.mean(res.tip[win] ** 2, axis=0)))
    assert np.all(m.residual_rms_tip < m.residual_peak_tip)
    lengths = np.array([l.length for l in model.arm.links])
    assert m.peak_deflection_ratio_sim == pytest.approx(np.max(np.abs(res.tip) / lengths))
    assert m.peak_deflection_ratio_desired == 0.0 and m.e2 is None and m.valid
    i_f = int(np.argmax(win))
    assert m.final_joint_error == pytest.approx(np.linalg.norm(res.theta[i_f] - TH0))


def test_tidy_tables(model, at_rest):
    a = simulate(model, at_rest, ZERO, SimulationOptions(t_after=0.2, output_period=0.05))
    b = simulate(model, at_rest, ZERO, SimulationOptions(t_after=0.2), Perturbation(dq0=1e-3))
    df = metrics_table([({"planner": "rest", "plant": "nominal"}, a), ({"planner": "rest", "plant": "kicked"}, b)])
    assert len(df) == 2
    for col in ("planner", "plant", "status", "tf_s", "final_error_rad", "final_error_joint2_rad",
                "residual_peak_tip1_m", "residual_peak_tip2_m", "residual_rms_tip2_m", "peak_u1_Nm",
                "e2", "peak_deflection_ratio_sim", "valid", "zoh_gain_ratio"):
        assert col in df.columns
    assert df.loc[1, "residual_peak_tip1_m"] > df.loc[0, "residual_peak_tip1_m"] == 0.0
    assert list(metrics_table({"x": a})["run"]) == ["x"]
    fr = a.to_frame()
    assert list(fr.columns) == ["t", "variable", "index", "value"]
    assert len(fr) == a.t.size * (7 * model.n + 2 * model.ne)
    assert np.allclose(np.diff(a.t), 0.05)  # output decimation


def test_options_and_perturbation_validation():
    with pytest.raises(ValueError, match="integer multiple"):
        SimulationOptions(sample_period=0.005, output_period=0.007)
    with pytest.raises(ValueError, match="t_after"):
        SimulationOptions(t_after=-1.0)
    with pytest.raises(ValueError, match="u_limit"):
        SimulationOptions(u_limit=-2.0)
    with pytest.raises(ValueError, match="EI_scale"):
        Perturbation(EI_scale=0.0)
    with pytest.raises(ValueError, match="noise_theta"):
        Perturbation(noise_theta=-1e-5)
    with pytest.raises(ValueError, match="plant_damping"):
        Perturbation(plant_damping=1.5)


def test_torque_saturation(model):
    src = rigid_desired(model, quintic(TH0, THF, 1.0))
    g = ConstantGain(Kp=[13.0, 10.0], Kd=[0.2, 0.1])
    res = simulate(model, src, g, SimulationOptions(t_after=0.2, u_limit=0.5))
    assert np.max(np.abs(res.u)) <= 0.5 and res.stats.n_saturated > 0
    assert any("saturated" in w for w in res.metrics.warnings)


def test_zoh_velocity_gain_bound(model, at_rest):
    """Sampled joint-velocity feedback on joint 2: energy decays just below 2 J/Ts and grows just above."""
    Ts = 0.005
    lim = zoh_velocity_gain_limit(model, Ts, TH0)
    J = 1.0 / np.diag(np.linalg.inv(model.mass_matrix(np.r_[TH0, np.zeros(model.ne)])))[:2]
    np.testing.assert_allclose(lim, 2 * J / Ts)
    ends = {}
    for f in (0.8, 1.25):
        g = ConstantGain(Kp=[0.0, 0.0], Kd=[0.0, f * lim[1]])
        res = simulate(model, at_rest, g, SimulationOptions(sample_period=Ts, t_after=2.0),
                       Perturbation(dq0=1e-3))
        E = _energy(model, res)
        ends[f] = E[-1] / E[0]
        assert (res.metrics.zoh_gain_ratio >= 1.0) == (f > 1.0)
    assert ends[0.8] < 1.0 < ends[1.25]


def test_blow_up_is_reported_not_raised(model, at_rest):
    g = ConstantGain(Kp=[0.0, 0.0], Kd=[0.0, 0.5])  # ~2.8x the 5 ms bound on joint 2
    res = simulate(model, at_rest, g, SimulationOptions(t_after=3.0, max_norm=10.0), Perturbation(dq0=1e-3))
    assert res.status.startswith("blow-up") and not res.ok
    assert not res.metrics.valid and np.isnan(res.metrics.end_joint_error)
    assert res.t[-1] < res.tf + 3.0 and np.all(np.isfinite(res.theta))


def test_failed_recursion_is_skipped(model):
    damped = ArmModel(table1().with_damping(0.9))
    rec = backward_recursion(damped, quintic(TH0, THF, 8.0))
    assert not rec.ok
    res = simulate(damped, rec, ConstantGain.paper())
    assert res.status.startswith("skipped") and res.t.size == 0 and not res.metrics.valid


def test_continuous_control_matches_fast_sampling(model):
    src = backward_recursion(model, quintic(TH0, THF, 1.0))
    g = ConstantGain(Kp=[13.0, 10.0], Kd=[0.2, 0.1])
    cont = simulate(model, src, g, SimulationOptions(sample_period=None, t_after=0.3, output_period=0.01))
    fast = simulate(model, src, g, SimulationOptions(sample_period=1e-4, t_after=0.3, output_period=0.01))
    slow = simulate(model, src, g, SimulationOptions(sample_period=2e-3, t_after=0.3, output_period=0.01))
    assert cont.ok and fast.ok and slow.ok and cont.t.size == fast.t.size
    scale = np.max(np.abs(cont.state()), axis=0)
    d_fast = np.max(np.abs(cont.state() - fast.state()) / scale)
    d_slow = np.max(np.abs(cont.state() - slow.state()) / scale)
    assert d_fast < 0.1 * d_slow  # first order in Ts: the hold error shrinks ~20x for a 20x shorter period
    assert d_fast < 1e-2


def test_baseline_sources(model):
    rd = rigid_desired(model, quintic(TH0, THF, 3.0))
    d = rd.desired(np.linspace(-0.5, 3.5, 9))
    assert np.all(d.Q == 0) and rd.e2 is None
    np.testing.assert_allclose(d.u_ff[[0, -1]], 0.0, atol=1e-12)  # rest outside the motion, no gravity
    sh = shaped_desired(model, TH0, THF, 3.0)
    assert isinstance(sh, RigidDesired) and sh.tf == pytest.approx(3.0)
    omega1 = model.locked_frequencies(THF)[0]
    assert sh.shaper.transfer(omega1) < 1e-12  # ZVD nulls the tuned mode
    np.testing.assert_allclose(sh.trajectory(3.0), THF)
    rows = closed_loop_point(model, model, TH0, THF, 1.0, options=SimulationOptions(t_after=0.1))
    status = {r["planner"]: r["status"] for r in rows}
    assert status["zvd"].startswith("skipped")  # the shaper is longer than the 1 s motion
    assert status["rigid"] == "success"


def test_envelope_and_critical_tf_definition():
    tf = np.arange(1.0, 6.0)
    e2 = np.array([50.0, 0.1, 5.0, 0.01, 0.02])
    env = upper_envelope(e2)
    np.testing.assert_array_equal(env, [50.0, 5.0, 5.0, 0.02, 0.02])
    assert critical_tf(tf, e2, threshold=100.0) == 3.0  # level 2.0: E(3) = 5 >= 2 > E(4)
    assert critical_tf(tf, e2, threshold=10.0, relative=False) == 1.0
    assert critical_tf(tf, e2, threshold=1e3, relative=False) is None


def test_tf_sweep_small_grid(model):
    calls = []
    s = tf_sweep(model, TH0, THF, [1.5, 2.0, 3.0, 4.0], on_point=lambda i, n: calls.append((i, n)))
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert np.all(s.envelope >= s.e2) and np.all(np.diff(s.envelope) <= 0)
    assert s.e2_at(1.5) > s.e2_at(4.0)
    assert list(s.to_frame().columns) == ["tf_s", "e2", "envelope", "peak_deflection_ratio", "status"]
