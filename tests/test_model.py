"""Physics invariants of the assumed-modes arm model (paper Sec. 2)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from flexopt.model import codegen
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import Arm, Link, table1

RNG = np.random.default_rng(1234)


@pytest.fixture(scope="module")
def arm3g():
    """A three-link arm with uneven modes, damping off, gravity on."""
    links = (
        Link(0.8, 1.5, 30.0, m_tip=2.0, J_tip=0.02, J_hub=1e-3, n_modes=1),
        Link(0.6, 1.0, 8.0, m_tip=0.8, J_tip=5e-3, J_hub=5e-4, n_modes=2),
        Link(0.4, 0.5, 2.0, m_tip=0.2, J_tip=1e-4, J_hub=1e-4, n_modes=3),
    )
    return ArmModel(Arm(links, gravity=9.81, name="three"))


def random_state(model, scale_q=0.05, scale_v=0.5):
    q = np.concatenate([RNG.uniform(-np.pi, np.pi, model.n), RNG.normal(0, scale_q, model.ne)])
    qd = RNG.normal(0, scale_v, model.N)
    return q, qd


@pytest.mark.parametrize("name", ["model", "arm3g"])
def test_mass_matrix_symmetric_positive_definite(name, request):
    model = request.getfixturevalue(name)
    for _ in range(50):
        q, _ = random_state(model)
        M = model.mass_matrix(q)
        assert np.allclose(M, M.T, atol=0, rtol=0)
        assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("name", ["model", "arm3g"])
def test_power_balance_mdot_minus_2c(name, request):
    """q'^T h_c = 1/2 q'^T Mdot q' (the skew-symmetry of Mdot - 2C), gravity removed."""
    model = request.getfixturevalue(name)
    eps = 1e-6
    for _ in range(20):
        q, qd = random_state(model)
        Mdot = (model.mass_matrix(q + eps * qd) - model.mass_matrix(q - eps * qd)) / (2 * eps)
        h = model.bias(q, qd) - model.bias(q, np.zeros(model.N))  # velocity part only
        lhs = qd @ h
        rhs = 0.5 * qd @ Mdot @ qd
        assert abs(lhs - rhs) <= 1e-6 * (1 + abs(rhs))
        # h is quadratic in q': h(q, 2 q') - g = 4 (h(q, q') - g)
        h2 = model.bias(q, 2 * qd) - model.bias(q, np.zeros(model.N))
        assert np.allclose(h2, 4 * h, rtol=1e-10, atol=1e-10)


def test_gravity_term_is_potential_gradient(arm3g):
    q, _ = random_state(arm3g)
    g = arm3g.bias(q, np.zeros(arm3g.N))
    eps = 1e-6
    grad = np.array([
        (arm3g.energy(q + eps * e, 0 * q).gravity - arm3g.energy(q - eps * e, 0 * q).gravity) / (2 * eps)
        for e in np.eye(arm3g.N)
    ])
    assert np.allclose(g, grad, rtol=1e-6, atol=1e-7)


def _simulate(model, x0, t_end, u_fun=None, rtol=1e-11, atol=1e-12):
    """Plant with u(t), augmented with the input power integral and the damping loss."""
    N, n = model.N, model.n
    u_fun = u_fun or (lambda t: np.zeros(n))

    def f(t, y):
        u = u_fun(t)
        dx = model.rhs(t, y[:-2], u)
        qd = y[N:2 * N]
        return np.concatenate([dx, [qd[:n] @ u, qd @ model.D @ qd]])

    return solve_ivp(f, (0, t_end), np.concatenate([x0, [0.0, 0.0]]), method="DOP853",
                     rtol=rtol, atol=atol, dense_output=False)


@pytest.mark.parametrize("name", ["model", "arm3g"])
def test_free_motion_conserves_energy(name, request):
    model = request.getfixturevalue(name)
    q, qd = random_state(model, scale_q=0.02, scale_v=0.3)
    sol = _simulate(model, np.concatenate([q, qd]), 10.0)
    assert sol.success
    E = [model.energy(y[:model.N], y[model.N:2 * model.N]).total for y in sol.y.T]
    drift = np.max(np.abs(np.array(E) - E[0])) / abs(E[0])
    assert drift < 1e-7, drift


def test_energy_rate_equals_joint_power(model):
    """dE/dt = Theta'^T u (no damping) and dE/dt = Theta'^T u - q'^T D q' (damped)."""
    u_fun = lambda t: np.array([0.8 * math.sin(2 * t), -0.3 * math.cos(3 * t)])
    x0 = np.zeros(2 * model.N)
    for m in (model, ArmModel(table1().with_damping(0.02))):
        sol = _simulate(m, x0, 4.0, u_fun)
        y = sol.y[:, -1]
        E1 = m.energy(y[:m.N], y[m.N:2 * m.N]).total
        work, loss = y[-2], y[-1]
        assert abs(work) > 1e-2  # the input really did work
        assert abs(E1 - (work - loss)) < 1e-8 * max(1.0, abs(work))
        if m.D.any():
            assert loss > 1e-6


def _rigid_two_link(arm: Arm):
    """Closed-form rigid two-link arm with distributed link mass, tip loads and hubs."""
    l1, l2 = arm.links
    I1 = l1.rho * l1.length**3 / 3 + l1.m_tip * l1.length**2 + l1.J_tip + l1.J_hub
    I2 = l2.rho * l2.length**3 / 3 + l2.m_tip * l2.length**2 + l2.J_tip + l2.J_hub
    m2 = l2.rho * l2.length + l2.m_tip
    s = l2.rho * l2.length**2 / 2 + l2.m_tip * l2.length
    L1 = l1.length

    def M(th):
        c = math.cos(th[1])
        return np.array([[I1 + I2 + m2 * L1**2 + 2 * s * L1 * c, I2 + s * L1 * c], [I2 + s * L1 * c, I2]])

    def h(th, w):
        sn = math.sin(th[1])
        return np.array([-s * L1 * sn * (2 * w[0] * w[1] + w[1] ** 2), s * L1 * sn * w[0] ** 2])

    return M, h


def test_rigid_blocks_match_closed_form_two_link(model):
    M_rigid, h_rigid = _rigid_two_link(model.arm)
    for _ in range(20):
        th = RNG.uniform(-np.pi, np.pi, 2)
        w = RNG.normal(0, 1, 2)
        q = np.concatenate([th, np.zeros(model.ne)])
        qd = np.concatenate([w, np.zeros(model.ne)])
        P = model.partition(q, qd)
        assert np.allclose(P.M_rr, M_rigid(th), rtol=1e-12, atol=1e-12)
        assert np.allclose(P.h_r, h_rigid(th, w), rtol=1e-10, atol=1e-12)


def test_stiff_limit_tends_to_rigid_arm():
    """With EI -> infinity the joint motion under a smooth torque tends to the rigid arm's."""
    u_fun = lambda t: np.array([4.0, 0.4]) * math.sin(math.pi * t) ** 2
    t_end = 1.0
    base = table1()
    M_rigid, h_rigid = _rigid_two_link(base)

    def rigid(t, y):
        return np.concatenate([y[2:], np.linalg.solve(M_rigid(y[:2]), u_fun(t) - h_rigid(y[:2], y[2:]))])

    ref = solve_ivp(rigid, (0, t_end), np.zeros(4), method="DOP853", rtol=1e-11, atol=1e-13).y[:2, -1]
    errors = []
    for scale in (1.0, 1e2, 1e3):
        model = ArmModel(base.perturbed(EI_scale=scale))
        sol = _simulate(model, np.zeros(2 * model.N), t_end, u_fun, rtol=1e-9, atol=1e-11)
        errors.append(np.linalg.norm(sol.y[:2, -1] - ref))
    assert errors[0] > 1e-4  # flexibility matters at the nominal EI
    assert errors[1] < errors[0] / 10 and errors[2] < errors[1] / 3, errors


def test_single_link_linear_model_in_closed_form():
    """At rest, one link: M(0) and K match the textbook linear clamped-mass model."""
    link = Link(0.9, 1.2, 20.0, m_tip=0.7, J_tip=0.01, J_hub=0.02, n_modes=3)
    model = ArmModel(Arm((link,)))
    ms = model.mode_shapes[0]
    M = model.mass_matrix(np.zeros(model.N))
    L = link.length
    assert math.isclose(M[0, 0], link.J_hub + link.rho * L**3 / 3 + link.m_tip * L**2 + link.J_tip, rel_tol=1e-12)
    coupling = ms.int_x_phi + link.m_tip * L * ms.tip + link.J_tip * ms.tip_slope
    assert np.allclose(M[0, 1:], coupling, rtol=1e-12)
    assert np.allclose(M[1:, 1:], np.eye(3), atol=1e-10)  # unit generalized mass with tip loads
    assert np.allclose(model.locked_frequencies([0.0]), ms.omega, rtol=1e-9)


@pytest.mark.parametrize("name", ["model", "arm3g"])
def test_numeric_algebraic_and_sympy_agree(name, request):
    """The numba kernels, the algebraic (Pyomo-facing) path and sympy itself agree to round-off."""
    pyo = pytest.importorskip("pyomo.environ")
    model = request.getfixturevalue(name)
    sa = codegen.symbolic_arm(model.n, model.modes, model.gravity_on)
    lam_M = sp.lambdify([sa.q, sa.p], sa.M, "numpy")
    lam_h = sp.lambdify([sa.q, sa.qd, sa.p], sa.h, "numpy")
    q, qd = random_state(model)
    M_num, h_num = model.mass_matrix(q), model.bias(q, qd)
    M_sym = np.array(lam_M(q, model.params), dtype=float)
    h_sym = np.array(lam_h(q, qd, model.params), dtype=float).ravel()
    assert np.allclose(M_num, M_sym, rtol=1e-12, atol=1e-12)
    assert np.allclose(h_num, h_sym, rtol=1e-11, atol=1e-11)

    m = pyo.ConcreteModel()
    m.q = pyo.Var(range(model.N), initialize=dict(enumerate(q)))
    m.qd = pyo.Var(range(model.N), initialize=dict(enumerate(qd)))
    M_alg, h_alg = model.algebraic_terms([m.q[i] for i in range(model.N)],
                                         [m.qd[i] for i in range(model.N)], pyo.sin, pyo.cos)
    M_val = np.array([[pyo.value(e) for e in row] for row in M_alg])
    h_val = np.array([pyo.value(e) for e in h_alg])
    assert np.allclose(M_val, M_num, rtol=1e-12, atol=1e-12)
    assert np.allclose(h_val, h_num, rtol=1e-12, atol=1e-12)
    Me, he = model.algebraic_elastic_rows([m.q[i] for i in range(model.N)],
                                          [m.qd[i] for i in range(model.N)], pyo.sin, pyo.cos)
    assert np.allclose(np.array([[pyo.value(e) for e in r] for r in Me]), M_num[model.n:], rtol=1e-12, atol=1e-12)
    assert np.allclose([pyo.value(e) for e in he], h_num[model.n:], rtol=1e-12, atol=1e-12)


def test_tip_positions_stretched_arm(model):
    q = np.zeros(model.N)
    tips = model.tip_positions(q)
    L1, L2 = (l.length for l in model.arm.links)
    assert np.allclose(tips, [[L1, 0], [L1 + L2, 0]])
    q[:2] = [np.pi / 2, np.pi / 2]
    assert np.allclose(model.tip_positions(q), [[0, L1], [-L2, L1]], atol=1e-12)
    # a pure first-link deflection moves the second tip by w + L2 * w'
    q = np.zeros(model.N)
    q[2] = 1e-3
    ms = model.mode_shapes[0]
    tips = model.tip_positions(q)
    assert math.isclose(tips[0, 1], 1e-3 * ms.tip[0], rel_tol=1e-12)
    assert math.isclose(tips[1, 1], 1e-3 * ms.tip[0] + L2 * math.sin(1e-3 * ms.tip_slope[0]), rel_tol=1e-9)


def test_bad_link_data_is_refused():
    with pytest.raises(ValueError, match="EI"):
        Link(1.0, 1.0, -1.0)
    with pytest.raises(ValueError, match="n_modes"):
        Link(1.0, 1.0, 1.0, n_modes=0)


def _same_model(a: ArmModel, b: ArmModel, rtol: float) -> None:
    """Every attribute of two models agrees (arrays to rtol of their scale, mode shapes field by field)."""
    from dataclasses import fields

    for key, vb in vars(b).items():
        if key == "kernels":
            continue
        va = getattr(a, key)
        pairs = [(va, vb)]
        if key == "mode_shapes":
            pairs = [(getattr(ma, f.name), getattr(mb, f.name)) for ma, mb in zip(va, vb) for f in fields(mb)]
        for x, y in pairs:
            if isinstance(y, np.ndarray) or isinstance(y, float):
                x, y = np.asarray(x, float), np.asarray(y, float)
                assert x.shape == y.shape, key
                assert np.max(np.abs(x - y), initial=0.0) <= rtol * max(np.max(np.abs(y), initial=0.0), 1e-300), key
            else:
                assert x == y, key


@pytest.mark.parametrize("arm_fixture", ["model", "arm3g"])
def test_with_rigidity_equals_a_fresh_model(arm_fixture, request):
    """A new EI only scales omega (sqrt) and the modal stiffness: the shortcut equals ArmModel(arm)."""
    base = request.getfixturevalue(arm_fixture)
    scales = (0.8, 1.3, 0.6)[:base.n]
    arm = Arm(tuple(dataclasses.replace(l, EI=l.EI * s, damping_ratio=0.01 * i)
                    for i, (l, s) in enumerate(zip(base.arm.links, scales))),
              gravity=base.arm.gravity, boundary_loads=base.arm.boundary_loads, name="stiffer")
    fast = base.with_rigidity(arm)
    _same_model(fast, ArmModel(arm), rtol=1e-13)
    assert fast.mode_shapes[0].omega[0] == pytest.approx(base.mode_shapes[0].omega[0] * math.sqrt(scales[0]))
    with pytest.raises(ValueError, match="only in the links' EI"):
        base.with_rigidity(base.arm.perturbed(m_tip_scale=1.1))
