"""Mechanics of the closed-loop simulation layer (flexopt.simulation).

Invariants checked: exact rest under zero input, the work-energy balance of
the zero-order-hold loop, seeded noise, the paper's perturbation, metric
units, the tidy tables, the sampled-velocity stability bound, the testbed's
velocity estimate and encoder quantisation, the sampled-loop spectral radius
against simulated energy growth, failure reporting, and the t_f sweep
envelope.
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
from flexopt.simulation.closed_loop import velocity_estimate
from flexopt.simulation.stability import check_sampled_loop, sampled_closed_loop, sampled_loop_spectral_radius
from flexopt.trajectories import quintic

pytestmark = pytest.mark.numerics

TH0 = np.array([0.3, -0.2])
THF = np.array([0.9, 0.4])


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
    with pytest.raises(ValueError, match="velocity must be one of"):
        SimulationOptions(velocity="observer")
    with pytest.raises(ValueError, match="set velocity='difference'"):
        SimulationOptions(velocity_filter_hz=30.0)
    with pytest.raises(ValueError, match="velocity_filter_hz must be"):
        SimulationOptions(velocity="difference", velocity_filter_hz=-5.0)
    with pytest.raises(ValueError, match="needs a sampled controller"):
        SimulationOptions(sample_period=None, velocity="difference")
    with pytest.raises(ValueError, match="needs a sampled controller"):
        SimulationOptions(sample_period=None, encoder_counts=2000)
    with pytest.raises(ValueError, match="encoder_counts must be positive integer"):
        SimulationOptions(encoder_counts=(14400, 0))
    with pytest.raises(ValueError, match="encoder_counts must be positive integer"):
        SimulationOptions(encoder_counts=2000.5)
    with pytest.raises(ValueError, match="encoder_counts has 3 entries"):
        SimulationOptions(encoder_counts=(1, 2, 3)).quantisation_steps(2)
    with pytest.raises(ValueError, match="needs a sampled controller"):
        sampled_closed_loop(ArmModel(table1()), ZERO, SimulationOptions(sample_period=None), TH0)


def test_torque_saturation(model):
    src = rigid_desired(model, quintic(TH0, THF, 1.0))
    g = ConstantGain(Kp=[13.0, 10.0], Kd=[0.2, 0.1])
    res = simulate(model, src, g, SimulationOptions(t_after=0.2, u_limit=0.5))
    assert np.max(np.abs(res.u)) <= 0.5 and res.stats.n_saturated > 0
    (w,) = [w for w in res.metrics.warnings if w.code == "torque_saturated"]
    assert w.value == res.stats.n_saturated and "saturated" in w.text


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
    res = simulate(model, at_rest, g, SimulationOptions(sample_period=0.005, t_after=3.0, max_norm=10.0),
                   Perturbation(dq0=1e-3))
    assert res.status == "blow_up" and not res.ok and "blow-up" in res.message
    assert res.t[-1] < res.blowup_time <= res.t[-1] + 0.005 + 1e-12  # the sample after the last stored one
    (w,) = [w for w in res.metrics.warnings if w.code == "blow_up"]
    assert (w.value, w.threshold) == (res.blowup_time, 10.0)
    assert not res.metrics.valid and np.isnan(res.metrics.end_joint_error)
    assert res.t[-1] < res.tf + 3.0 and np.all(np.isfinite(res.theta))


def test_failed_recursion_is_skipped(model):
    damped = ArmModel(table1().with_damping(0.9))
    rec = backward_recursion(damped, quintic(TH0, THF, 8.0))
    assert not rec.ok
    res = simulate(damped, rec, ConstantGain.paper())
    assert res.status == "skipped" and res.t.size == 0 and not res.metrics.valid
    assert "diverged" in res.message and res.blowup_time is None
    assert [w.code for w in res.metrics.warnings][:1] == ["source_failed"]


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
    ei = shaped_desired(model, TH0, THF, 3.0, kind="ei", v_tol=0.1)
    assert ei.name == "EI-shaped" and ei.shaper.transfer(omega1) == pytest.approx(0.1)  # EI keeps v_tol there
    assert ei.shaper.duration == pytest.approx(sh.shaper.duration) and ei.tf == pytest.approx(3.0)
    rows = closed_loop_point(model, model, TH0, THF, 1.0, options=SimulationOptions(t_after=0.1))
    status = {r["planner"]: r["status"] for r in rows}
    assert status["zvd"] == "skipped"  # the shaper is longer than the 1 s motion
    assert "shaper" in next(r["message"] for r in rows if r["planner"] == "zvd")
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


# ---------------------------------------------------------------------------- testbed velocity estimate
def test_velocity_filter_has_unit_dc_gain():
    """A constant-velocity ramp is measured exactly once the filter transient has died out (DC gain 1)."""
    Ts, fc = 0.002, 30.0
    c = np.array([0.7, -2.5])
    k = np.arange(400)
    ramp = 0.1 + np.outer(k * Ts, c)
    v = velocity_estimate(ramp, Ts, fc)
    alpha = np.exp(-2 * np.pi * fc * Ts)
    np.testing.assert_array_equal(v[0], 0.0)  # starts at rest
    np.testing.assert_allclose(v[1], (1 - alpha) * c, rtol=1e-9)  # a first-order transient ...
    settled = k * Ts > 20 / (2 * np.pi * fc)  # alpha^k < exp(-20)
    assert 0 < settled.argmax() < k.size // 2
    np.testing.assert_allclose(v[settled], np.broadcast_to(c, (settled.sum(), 2)), rtol=1e-8)  # ... then exact
    np.testing.assert_allclose(v[-1], c, rtol=1e-12)
    np.testing.assert_allclose(velocity_estimate(ramp, Ts)[1:], np.broadcast_to(c, (399, 2)), rtol=1e-9)
    # the cutoff is in Hz: a sinusoid at f_c is attenuated by about 1/sqrt(2) (Ts << 1/f_c)
    Ts, fc = 1e-4, 10.0
    t = np.arange(40000) * Ts
    v = velocity_estimate(np.sin(2 * np.pi * fc * t), Ts, fc)
    gain = np.max(np.abs(v[t > 2.0])) / (2 * np.pi * fc)
    assert 0.69 < gain < 0.73


def test_difference_loop_feeds_back_quantised_filtered_angles(model):
    """velocity='difference': the controller's signals are the encoder readings and their filtered difference."""
    Ts, fc, counts = 0.002, 50.0, (14400, 2000)
    src = rigid_desired(model, quintic(TH0, THF, 1.0))
    pert = Perturbation(noise_theta=1e-4, noise_dtheta=1e-3, seed=3)
    opts = SimulationOptions(sample_period=Ts, t_after=0.5, velocity="difference", velocity_filter_hz=fc,
                             encoder_counts=counts)
    res = simulate(model, src, ConstantGain.paper(), opts, pert)
    assert res.ok
    noise = pert.noise(res.t.size, 2)
    step = 2 * np.pi / np.array(counts)
    counts_read = res.theta_meas / step
    np.testing.assert_allclose(counts_read, np.round(counts_read), atol=1e-6)  # whole encoder counts
    assert np.all(np.abs(res.theta_meas - (res.theta + noise.theta)) <= step / 2 + 1e-12)
    np.testing.assert_allclose(res.dtheta_meas, velocity_estimate(res.theta_meas, Ts, fc) + noise.dtheta,
                               rtol=0, atol=1e-9)
    # quantisation dominates: the readings differ from the true angles by up to half a count of joint 2
    assert np.max(np.abs(res.theta_meas[:, 1] - res.theta[:, 1])) > 0.25 * step[1]
    assert {"theta_meas", "dtheta_meas"} <= set(res.to_frame()["variable"])
    # exact velocity: only the angles are quantised
    ex = simulate(model, src, ConstantGain.paper(), SimulationOptions(sample_period=Ts, t_after=0.5,
                                                                       encoder_counts=counts), pert)
    np.testing.assert_allclose(ex.dtheta_meas, ex.dtheta + noise.dtheta, rtol=0, atol=1e-12)
    counts_read = ex.theta_meas / step
    np.testing.assert_allclose(counts_read, np.round(counts_read), atol=1e-6)


def _loop_energy(plant, res, gain, theta_d):
    """Plant energy plus the PD spring 1/2 Kp (theta - theta_d)^2: the closed-loop energy of a perturbation."""
    return _energy(plant, res) + 0.5 * np.sum(gain.Kp * (res.theta - theta_d) ** 2, axis=1)


@pytest.mark.parametrize("Ts, velocity, fc", [(0.002, "exact", None), (0.002, "difference", 50.0),
                                              (0.002, "difference", 30.0), (0.005, "difference", 20.0)])
def test_sampled_spectral_radius_predicts_simulated_energy_growth(model, Ts, velocity, fc):
    """Stable (rho < 1) <=> the energy of a small perturbation decays; unstable: it grows at 2 log(rho) / Ts."""
    theta = np.zeros(2)
    src = rigid_desired(model, quintic(theta, theta, 0.5))
    g = ConstantGain.paper()
    opts = SimulationOptions(sample_period=Ts, t_after=1.0, rtol=1e-9, atol=1e-22, velocity=velocity,
                             velocity_filter_hz=fc)
    loop = sampled_closed_loop(model, g, opts, theta)
    assert loop.spectral_radius == sampled_loop_spectral_radius(model, g, opts, theta)
    res = simulate(model, src, g, opts, Perturbation(dtheta0=1e-9, dq0=1e-9))
    assert res.ok and res.metrics.sampled_spectral_radius == pytest.approx(loop.spectral_radius, rel=1e-6)
    E = _loop_energy(model, res, g, theta)
    print(f"Ts={Ts} {velocity} fc={fc}: rho={loop.spectral_radius:.7f}, E_end/E_0={E[-1] / E[0]:.3g}")
    if loop.stable:
        assert E[-1] < 0.8 * E[0] and np.max(E[res.t > 0.5]) < E[0]
        assert "sampled_loop_unstable" not in {w.code for w in res.metrics.warnings}
    else:
        assert E[-1] > 1e3 * E[0]
        (w,) = [w for w in res.metrics.warnings if w.code == "sampled_loop_unstable"]
        assert w.value == res.metrics.sampled_spectral_radius >= w.threshold == 1.0 and "unstable" in w.text
        # while the perturbation is still small (linear regime), log E grows at twice the predicted rate:
        # fit the second half of that regime (the faster, decaying components are gone by then)
        t_lin = res.t[np.argmax(E > 1e8 * E[0])] if np.any(E > 1e8 * E[0]) else res.t[-1]
        win = (res.t > t_lin / 2) & (res.t <= t_lin)
        slope = np.polyfit(res.t[win], np.log(E[win]), 1)[0]
        print(f"  energy growth {slope:.4g} 1/s, predicted 2 log(rho) / Ts = {2 * loop.equivalent_abscissa:.4g} 1/s")
        assert slope == pytest.approx(2 * loop.equivalent_abscissa, rel=0.05)
    assert loop.stable == (velocity == "exact" or fc == 50.0)  # the designs chosen: two of each


def test_check_sampled_loop_along_a_motion(model):
    src = backward_recursion(model, quintic(TH0, THF, 2.0))
    opts = SimulationOptions(velocity="difference", velocity_filter_hz=50.0)
    chk = check_sampled_loop(model, src, ConstantGain.paper(), opts, n_points=4)
    np.testing.assert_allclose(chk.t, np.linspace(0.0, 2.0, 4))
    np.testing.assert_allclose(chk.theta[[0, -1]], [TH0, THF], atol=1e-12)
    assert chk.stable and chk.max_spectral_radius == np.max(chk.spectral_radius)
    assert chk.loops[0].matrix.shape == (2 * model.N + 4, 2 * model.N + 4)  # plant + theta_{k-1} + filter


# ----------------------------------------------------------------------------- gravity
VERTICAL_GAIN = ConstantGain(Kp=[400.0, 40.0], Kd=[15.0, 0.4])


@pytest.fixture(scope="module")
def vertical():
    from flexopt.model import table1_vertical

    return ArmModel(table1_vertical())


def test_holding_still_under_gravity_stays_at_the_static_equilibrium(vertical):
    """The plant starts at its own equilibrium; with the recursion's feedforward (gravity torque) it does not move."""
    th = np.array([0.4, -0.3])
    # the plant is driven by the recursion's error too (u_ff from its Q_d, Q_d'): at the default rtol 1e-8 that
    # moved it by up to 4.9e-9 in Q and 8.5e-9 in theta under other arithmetic (NUMBA_CPU_NAME=generic, OpenBLAS
    # Prescott), 2e-10 on the host; at rtol 1e-10 its share is < 1e-11 everywhere, and the simulation's own
    # promise bounds the rest:
    rec = backward_recursion(vertical, quintic(th, th, 1.0), rtol=1e-10, atol=1e-12)
    opts = SimulationOptions(t_after=0.5)
    res = simulate(vertical, rec, VERTICAL_GAIN, opts)
    assert res.ok
    Q_eq = vertical.static_equilibrium(th)
    np.testing.assert_allclose(res.Q[0], Q_eq, rtol=0, atol=0)  # the start is the rest state, not Q = 0
    # DOP853's RMS error norm over the 2N states admits per-component errors sqrt(2N)(atol + rtol |x_i|): at rest
    # |theta| = |th| and |Q| = |Q_eq|; the residual is tip_matrix (Q - Q_eq), so at most its row sums times Q's bound
    k = np.sqrt(2 * vertical.N)
    tol_Q = k * (opts.atol + opts.rtol * np.abs(Q_eq).max())
    tol_theta = k * (opts.atol + opts.rtol * np.abs(th).max())
    assert np.abs(res.Q - Q_eq).max() < tol_Q and np.abs(res.theta - th).max() < tol_theta
    assert res.metrics.residual_peak < np.abs(vertical.tip_matrix).sum(axis=1).max() * tol_Q  # from the static sag
    assert np.abs(res.tip[0]).max() > 1e-3  # which is there


def test_slow_motion_under_gravity_leaves_small_residual_vibration(vertical):
    """Raise the vertical arm in 5 s: the tips end near rest (residual << static sag), better than the rigid plan."""
    traj = quintic([0.0, 0.0], [np.pi / 2, np.pi / 2], 5.0)
    opts = SimulationOptions(t_after=1.0)
    res = simulate(vertical, backward_recursion(vertical, traj), VERTICAL_GAIN, opts)
    rigid = simulate(vertical, rigid_desired(vertical, traj), VERTICAL_GAIN, opts)
    assert res.ok and rigid.ok
    sag0 = np.abs(vertical.tip_deflection(vertical.static_equilibrium([0.0, 0.0]))).max()
    print(f"residual {res.metrics.residual_peak_tip} m (rigid {rigid.metrics.residual_peak_tip}), sag {sag0:.3g} m")
    assert res.metrics.residual_peak < 0.03 * sag0
    assert res.metrics.residual_peak < 0.5 * rigid.metrics.residual_peak
    assert res.metrics.final_joint_error < 5e-3
