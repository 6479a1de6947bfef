"""Control layer (paper Sec. 3.2): backward recursion Eq. (11)-(12), feedforward Eq. (10), gains Eq. (13)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexopt.control import (
    ConstantGain,
    ScheduledGain,
    backward_recursion,
    elastic_acceleration,
    feedforward,
    rigid_computed_torque,
    schedule_gain,
)
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import Arm, table1, table1_vertical
from flexopt.trajectories import quintic

pytestmark = pytest.mark.numerics

THF = np.array([np.pi / 2, np.pi / 2])


@pytest.fixture(scope="module")
def slow(model):
    return backward_recursion(model, quintic([0, 0], THF, 5.0))


def elastic_part(model, x):
    n, N = model.n, model.N
    return np.concatenate([x[n:N], x[N + n:]])


# ----------------------------------------------------------------------------- consistency
def test_feedforward_alone_brings_the_plant_to_rest(model):
    """Start ON the desired state, apply u_ff(t) only (continuous time): the arm ends at rest at t_f,
    to within the recursion tolerance, and the error shrinks monotonically as that tolerance tightens."""
    tf = 5.0
    traj = quintic([0, 0], THF, tf)
    errors, joint_errors = [], []
    for rtol in (1e-5, 1e-7, 1e-9):
        rec = backward_recursion(model, traj, rtol=rtol, atol=1e-2 * rtol)
        assert rec.ok
        sol = solve_ivp(lambda t, x: model.rhs(t, x, rec.feedforward_at(t)), (0.0, tf), rec.initial_state,
                        method="DOP853", rtol=1e-11, atol=1e-13)
        assert sol.success
        x_end = sol.y[:, -1]
        errors.append(np.linalg.norm(elastic_part(model, x_end)))
        joint_errors.append(np.abs(x_end[:model.n] - THF).max())
    # the elastic state at t_f is far below its initial size |e| and falls with the recursion tolerance
    e0 = np.sqrt(backward_recursion(model, traj).e2)
    assert errors[-1] < 1e-6 * e0
    assert errors[0] > errors[1] > errors[2]
    assert errors[0] > 10 * errors[2]
    assert joint_errors[-1] < 1e-7


def test_desired_motion_satisfies_both_halves_of_the_model(model, slow):
    """u_ff (Eq. 10) applied at x_d(t) reproduces Theta_d'' and Q_d'' (Eq. 4-5) in the full forward dynamics."""
    t = np.linspace(0.0, 5.0, 23)
    d = slow.desired(t)
    for i in range(t.size):
        acc = model.forward_dynamics(np.r_[d.theta[i], d.Q[i]], np.r_[d.dtheta[i], d.dQ[i]], d.u_ff[i])
        scale = 1.0 + np.abs(acc).max()
        assert np.allclose(acc[:model.n], d.ddtheta[i], atol=1e-10 * scale)
        assert np.allclose(acc[model.n:], d.ddQ[i], atol=1e-10 * scale)


def test_scalar_feedforward_matches_the_grid_evaluation(slow):
    t = np.array([-1.0, 0.0, 0.37, 2.5, 4.99, 5.0, 6.0])
    u = slow.desired(t).u_ff
    for i, ti in enumerate(t):
        assert np.allclose(slow.feedforward_at(ti), u[i], rtol=1e-13, atol=1e-13)
        assert np.allclose(slow.desired(ti).u_ff, u[i], rtol=1e-13, atol=1e-13)


def test_dense_output_is_a_solution_of_eq11(model, slow):
    """Q_d' is the derivative of Q_d and Q_d'' (Eq. 11) the derivative of Q_d' along the dense output."""
    t = np.linspace(0.2, 4.8, 15)
    h = 1e-4
    d, dp, dm = slow.desired(t), slow.desired(t + h), slow.desired(t - h)
    scale = np.abs(d.ddQ).max()
    assert np.allclose((dp.Q - dm.Q) / (2 * h), d.dQ, atol=1e-6 * np.abs(d.dQ).max())
    assert np.allclose((dp.dQ - dm.dQ) / (2 * h), d.ddQ, atol=1e-5 * scale)


# ----------------------------------------------------------------------------- boundary values, |e|^2
def test_rest_at_tf_by_construction_and_rest_outside(model, slow):
    assert np.all(slow.solution.y_nodes[0] == 0.0)
    d = slow.desired(np.array([-1.0, 5.0, 6.0]))
    assert np.all(d.Q == 0) and np.all(d.dQ == 0)
    assert np.all(d.ddQ[[0, 2]] == 0) and np.allclose(d.ddQ[1], 0.0, atol=1e-12)  # Theta_d''(tf) ~ 1e-16
    assert np.allclose(d.theta[0], 0.0) and np.allclose(d.theta[1:], THF)
    assert np.all(d.dtheta[[0, 2]] == 0) and np.all(d.ddtheta[[0, 2]] == 0)
    assert np.allclose(d.u_ff, 0.0, atol=1e-14)  # h_r at rest, no gravity
    x0 = slow.initial_state
    assert x0.shape == (2 * model.N,)
    assert np.array_equal(elastic_part(model, x0), np.r_[slow.Q0, slow.dQ0])
    assert slow.e2 == pytest.approx(slow.Q0 @ slow.Q0 + slow.dQ0 @ slow.dQ0)
    assert slow.e2 > 0 and 0 < slow.peak_deflection_ratio < 0.1


def test_static_feedforward_with_gravity():
    """Outside [t0, tf] the desired state rests at the static equilibrium Q_eq(Theta) (not Q = 0) and
    u_ff is h_r there: the torque that holds the sagging arm."""
    model = ArmModel(Arm(table1().links, gravity=9.81))
    rec = backward_recursion(model, quintic([0.3, -0.2], [0.5, 0.1], 4.0))
    assert rec.ok
    d = rec.desired(np.array([-0.5, 4.5]))
    for i, th in enumerate(([0.3, -0.2], [0.5, 0.1])):
        Q_eq = model.static_equilibrium(th)
        q = np.r_[th, Q_eq]
        assert np.allclose(d.Q[i], Q_eq, rtol=0, atol=1e-12) and np.all(d.dQ[i] == 0)
        # at rest: K_ee Q + h_e = 0 (the elastic rows balance), and u_ff = h_r
        h = model.bias(q, np.zeros(model.N))
        assert np.allclose(model.K[model.n:, model.n:] @ Q_eq + h[model.n:], 0.0, atol=1e-9)
        assert np.allclose(d.u_ff[i], h[:model.n], rtol=1e-12)
        assert np.allclose(model.rest_torque(th), h[:model.n], rtol=1e-12)
        assert np.allclose(rec.feedforward_at([-0.5, 4.5][i]), h[:model.n], rtol=1e-12)
        # the sag matters: the torque differs from the one of the arm held straight (Q = 0)
        h0 = model.bias(np.r_[th, np.zeros(model.ne)], np.zeros(model.N))
        assert np.abs(h[:model.n] - h0[:model.n]).max() > 0.01 * np.abs(h0[:model.n]).max()
    assert np.allclose(rec.Q_restf, model.static_equilibrium([0.5, 0.1]))
    e = rec.Q0 - rec.Q_rest0
    assert rec.e2 == pytest.approx(e @ e + rec.dQ0 @ rec.dQ0)


def test_faster_motion_has_much_larger_initial_elastic_error(model, slow):
    fast = backward_recursion(model, quintic([0, 0], THF, 2.0))
    assert fast.ok
    assert fast.e2 > 100 * slow.e2
    assert fast.peak_deflection_ratio > 3 * slow.peak_deflection_ratio


def test_zero_motion_gives_zero_elastic_motion(model):
    rec = backward_recursion(model, quintic([0.4, -0.3], [0.4, -0.3], 3.0))
    assert rec.ok
    assert rec.e2 == 0.0
    assert np.all(rec.solution.y_nodes == 0.0)


def _one_link():
    return ArmModel(Arm((table1().links[0],), name="one"))


def test_reversed_motion_flips_the_elastic_motion_one_link():
    """n = 1: Eq. (11) is invariant under (Theta, Q) -> (-Theta, -Q) (h_e is odd in Q, even in Theta'),
    so reversing the motion flips Q_d exactly."""
    model = _one_link()
    plus = backward_recursion(model, quintic([0.0], [1.2], 1.5))
    minus = backward_recursion(model, quintic([0.0], [-1.2], 1.5))
    assert plus.ok and minus.ok and plus.e2 > 0
    assert np.array_equal(plus.solution.t_nodes, minus.solution.t_nodes)
    assert np.array_equal(plus.solution.y_nodes, -minus.solution.y_nodes)


def test_mirror_symmetry_and_base_rotation_two_links(model):
    """n = 2, no gravity: the mirror image of a motion from Theta = 0 has the opposite Q_d; rotating the
    base angle theta_1 leaves Q_d unchanged (M and h depend on relative angles only)."""
    ref = backward_recursion(model, quintic([0, 0], THF, 3.0))
    mirror = backward_recursion(model, quintic([0, 0], -THF, 3.0))
    shifted = backward_recursion(model, quintic([0.7, 0], THF + [0.7, 0], 3.0))
    scale = np.abs(ref.solution.y_nodes).max()
    assert np.allclose(mirror.Q0, -ref.Q0, atol=1e-12 * scale) and np.allclose(mirror.dQ0, -ref.dQ0, atol=1e-12 * scale)
    assert np.allclose(shifted.Q0, ref.Q0, atol=1e-12 * scale) and np.allclose(shifted.dQ0, ref.dQ0, atol=1e-12 * scale)


# ----------------------------------------------------------------------------- damping (Remark 2)
@pytest.mark.parametrize("zeta,reason", [(0.3, "max|y|"), (0.05, "link lengths")])
def test_large_damping_diverges_without_raising(zeta, reason):
    model = ArmModel(table1().with_damping(zeta))
    rec = backward_recursion(model, quintic([0, 0], THF, 5.0))
    assert rec.status == "diverged" and not rec.ok
    assert reason in rec.message and "damping" in rec.message
    for v in (rec.e2, rec.peak_deflection_ratio, rec.t_stop):
        assert np.isfinite(v)
    assert np.all(np.isfinite(rec.Q0)) and np.all(np.isfinite(rec.dQ0))
    with pytest.raises(ValueError, match="diverged"):
        rec.desired(1.0)


def test_realistic_damping_changes_little(slow):
    model = ArmModel(table1().with_damping(0.005))
    rec = backward_recursion(model, quintic([0, 0], THF, 5.0))
    assert rec.ok
    assert abs(rec.e2 / slow.e2 - 1.0) < 0.5
    y, y_ref = np.r_[rec.Q0, rec.dQ0], np.r_[slow.Q0, slow.dQ0]
    assert np.linalg.norm(y - y_ref) < 0.3 * np.linalg.norm(y_ref)


def test_step_limit_is_a_failure_status(model):
    rec = backward_recursion(model, quintic([0, 0], THF, 5.0), max_steps=5)
    assert rec.status == "failed" and "step limit" in rec.message
    assert np.isfinite(rec.e2) and rec.t_stop > 0


def test_option_validation(model):
    traj = quintic([0, 0], THF, 5.0)
    with pytest.raises(ValueError, match="rtol"):
        backward_recursion(model, traj, rtol=0.0)
    with pytest.raises(ValueError, match="joints"):
        backward_recursion(model, quintic([0], [1], 5.0))


# ----------------------------------------------------------------------------- feedforward
def _rigid_two_link(model, theta, dtheta, ddtheta):
    """Closed-form rigid two-link torque M_rr(theta_2) theta'' + h_r (Q = 0): distributed beams, hub rotors
    spinning with their link, tip loads (mass at the tip, rotary inertia)."""
    l1, l2 = model.arm.links
    L1, L2 = l1.length, l2.length
    I1 = l1.J_hub + l1.rho * L1**3 / 3 + l1.m_tip * L1**2 + l1.J_tip + (l2.mass + l2.m_tip) * L1**2
    I2 = l2.J_hub + l2.rho * L2**3 / 3 + l2.m_tip * L2**2 + l2.J_tip
    c = L1 * (l2.rho * L2**2 / 2 + l2.m_tip * L2)
    out = np.empty_like(theta)
    for i, (th, dth, ddth) in enumerate(zip(theta, dtheta, ddtheta)):
        c2, s2 = np.cos(th[1]), np.sin(th[1])
        M = np.array([[I1 + I2 + 2 * c * c2, I2 + c * c2], [I2 + c * c2, I2]])
        h = np.array([-c * s2 * (2 * dth[0] * dth[1] + dth[1] ** 2), c * s2 * dth[0] ** 2])
        out[i] = M @ ddth + h
    return out


def test_feedforward_with_zero_elastic_motion_is_the_rigid_computed_torque(model):
    traj = quintic([0.2, -0.4], [1.9, 1.3], 2.5)
    t = np.linspace(-0.5, 3.0, 41)
    s = traj.evaluate(t)
    u = rigid_computed_torque(model, traj, t)
    assert np.allclose(u, _rigid_two_link(model, s.theta, s.dtheta, s.ddtheta), rtol=1e-12, atol=1e-12)
    z = np.zeros((t.size, model.ne))
    assert np.array_equal(feedforward(model, traj, t, z, z, z), u)
    for i in (5, 20, 33):
        p = model.partition(np.r_[s.theta[i], np.zeros(model.ne)], np.r_[s.dtheta[i], np.zeros(model.ne)])
        assert np.allclose(u[i], p.M_rr @ s.ddtheta[i] + p.h_r, rtol=1e-12, atol=1e-12)


def test_feedforward_computes_eq11_acceleration_when_omitted(model, slow):
    t = np.linspace(0.0, 5.0, 11)
    d = slow.desired(t)
    assert np.allclose(feedforward(model, slow.trajectory, t, d.Q, d.dQ), d.u_ff, rtol=1e-13, atol=1e-13)
    ddQ = elastic_acceleration(model, d.theta, d.dtheta, d.ddtheta, d.Q, d.dQ)
    assert np.array_equal(ddQ, d.ddQ)
    with pytest.raises(ValueError, match="shape"):
        elastic_acceleration(model, d.theta, d.dtheta, d.ddtheta, d.Q[:, :2], d.dQ)


# ----------------------------------------------------------------------------- gains
def test_constant_and_scheduled_gain_values():
    g = ConstantGain.paper()
    assert np.array_equal(g.at(3.0).Kp, [13, 10]) and np.array_equal(g.at(3.0).Kd, [0.2, 0.2])
    s = g.sample(np.linspace(0, 1, 4))
    assert s.Kp.shape == (4, 2) and np.all(s.Kd == 0.2)
    sg = ScheduledGain(t=[0.0, 1.0, 2.0], k=[2.0, 4.0, 8.0], ratio=0.5, n=2)
    kp, kd = sg.at(0.5)
    assert np.allclose(kp, 3.0) and np.allclose(kd, 1.5)
    ss = sg.sample([-1.0, 1.5, 9.0])
    assert np.allclose(ss.Kp[:, 0], [2.0, 6.0, 8.0]) and np.allclose(ss.Kd, 0.5 * ss.Kp)
    for bad in (dict(Kp=[1, -1], Kd=[0, 0]), dict(Kp=[1, 2], Kd=[0.1])):
        with pytest.raises(ValueError):
            ConstantGain(**bad)
    with pytest.raises(ValueError, match="> 0"):
        ScheduledGain(t=[0, 1], k=[1, 0])
    with pytest.raises(ValueError, match="increasing"):
        ScheduledGain(t=[1, 0], k=[1, 1])


def _independent_abscissa(model, x, u, k, ratio):
    """max Re lambda of the closed loop, Jacobian by forward differences of model.rhs (another code path)."""
    N, n = model.N, model.n
    f0 = model.rhs(0.0, x, u)
    A = np.empty((2 * N, 2 * N))
    for j in range(2 * N):
        h = 1e-7 * max(1.0, abs(x[j]))
        xp = x.copy()
        xp[j] += h
        A[:, j] = (model.rhs(0.0, xp, u) - f0) / h
    B = np.vstack([np.zeros((N, n)), np.linalg.solve(model.mass_matrix(x[:N]), model.W)])
    G = np.hstack([np.eye(n), np.zeros((n, model.ne)), ratio * np.eye(n), np.zeros((n, model.ne))])
    return np.linalg.eigvals(A - k * B @ G).real.max()


def test_schedule_gain_meets_its_criterion(model, slow):
    t = np.linspace(0.0, 5.0, 9)
    sg = schedule_gain(model, slow, t_grid=t, margin=0.05)
    assert np.all(sg.k > 0) and sg.feasible.all()
    assert np.allclose(sg.sigma, 0.05 * model.locked_frequencies([0, 0])[0], rtol=0.1)
    d = slow.desired(t)
    k_lo = sg.k.min()
    for i in range(t.size):
        a = _independent_abscissa(model, d.state[i], d.u_ff[i], sg.k[i], 0.5)
        assert a <= -sg.sigma[i] * (1 - 1e-4)
        assert a == pytest.approx(sg.abscissa[i], abs=1e-4 * sg.sigma[i])
        # smallest: 5 % less gain misses the margin
        assert _independent_abscissa(model, d.state[i], d.u_ff[i], sg.k[i] / 1.05, 0.5) > -sg.sigma[i]
    # gain samples follow k(t) with Kd = 0.5 Kp
    s = sg.sample(t)
    assert np.allclose(s.Kp[:, 1], sg.k) and np.allclose(s.Kd, 0.5 * s.Kp)
    assert k_lo > 1.0  # the margin is not met by the lowest gains


def test_schedule_gain_flags_unreachable_margin(model, slow):
    sg = schedule_gain(model, slow, t_grid=[2.5], margin=5.0)
    assert not sg.feasible.any()
    assert sg.abscissa[0] > -sg.sigma[0]
    with pytest.raises(ValueError, match="margin"):
        schedule_gain(model, slow, margin=0.0)


def test_sampled_schedule_tends_to_continuous_and_flags_slow_sampling(model, slow):
    """A fast zero-order hold reproduces the continuous schedule; at the testbed's 5 ms the joint-2 velocity
    gain 0.5 k exceeds what its hub inertia tolerates (about 2 J_hub / Ts) and the margin is out of reach."""
    t = [1.0, 2.5, 4.0]
    cont = schedule_gain(model, slow, t_grid=t)
    fast = schedule_gain(model, slow, t_grid=t, sample_period=1e-4)
    assert fast.feasible.all() and fast.sample_period == 1e-4
    assert np.allclose(fast.k, cont.k, rtol=0.02)
    slow_zoh = schedule_gain(model, slow, t_grid=t, sample_period=5e-3)
    assert not slow_zoh.feasible.any()
    assert np.all(slow_zoh.abscissa > -slow_zoh.sigma)


@pytest.mark.parametrize("rtol, atol", [(1e-8, 1e-10), (1e-10, 1e-12)])
def test_recursion_along_a_constant_trajectory_stays_at_the_equilibrium(rtol, atol):
    """Under gravity, Theta_d constant: Eq. (11) from (Q_eq, 0) stays at (Q_eq, 0), so |e|^2 = 0 and u_ff = h_r.

    The bounds come from the integrator, not from one machine.  DOP853's error control keeps each step's
    error in the RMS norm over the 2 n_e states below 1, so a component of Q may be off by up to
    sqrt(2 n_e) (atol + rtol max|Q|) (= 2.4e-9 at the default tolerances).  A Q error delta in the fastest
    locked mode (omega_max = 395 rad/s here) swings the elastic velocity by omega_max delta: so Q' may
    reach omega_max times Q's bound (about 1e-6), although Q itself stays within 1e-9, and Q'' and
    u_ff - h_r = M_re Q'' (Eq. 10) omega_max^2 times it.  The bounds scale with the tolerance (the
    second case).
    """
    model = ArmModel(table1_vertical())
    th = np.array([0.4, -0.3])
    rec = backward_recursion(model, quintic(th, th, 2.0), rtol=rtol, atol=atol)
    assert rec.ok
    Q_eq = model.static_equilibrium(th)
    t = np.linspace(0.0, 2.0, 21)
    d = rec.desired(t)
    assert np.abs(Q_eq).max() > 1e-3  # it does sag
    tol_Q = np.sqrt(2 * model.ne) * (atol + rtol * np.abs(Q_eq).max())
    omega_max = model.locked_frequencies(th).max()
    np.testing.assert_allclose(d.Q, np.tile(Q_eq, (t.size, 1)), rtol=0, atol=tol_Q)
    np.testing.assert_allclose(d.dQ, 0.0, rtol=0, atol=omega_max * tol_Q)
    assert rec.e2 <= (1.0 + omega_max**2) * tol_Q**2 * model.ne
    # Eq. (11) turns that Q error into Q'' ~ omega_max^2 delta, and Eq. (10) into u_ff - h_r = M_re Q''
    np.testing.assert_allclose(d.ddQ, 0.0, rtol=0, atol=omega_max**2 * tol_Q)
    M_re = model.mass_matrix(np.concatenate([th, Q_eq]))[:model.n, model.n:]
    u_tol = np.abs(M_re).sum(axis=1) * omega_max**2 * tol_Q
    np.testing.assert_array_less(np.abs(d.u_ff - model.rest_torque(th)), np.tile(u_tol, (t.size, 1)))
