"""Physics invariants of the assumed-modes arm model (paper Sec. 2), and the recursion against the oracle.

The recursive model (flexopt.model.recursive) is checked against the symbolic
Lagrangian (flexopt.model.symbolic, differentiated by sympy, evaluated by
lambdify) for n <= 3, and by invariants for n = 3 and n = 4: a symmetric
positive definite M, the skew property q'^T h = 1/2 q'^T Mdot q' (velocity
part), gravity = grad V, energy conservation of the free arm and
dE/dt = joint power under torques, damping and friction.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from flexopt.model import symbolic, tape
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import Actuator, Arm, Link, table1, table1_vertical, three_link

pytestmark = pytest.mark.numerics

RNG = np.random.default_rng(1234)


@pytest.fixture(scope="module")
def arm2(model):
    """The Table-1 arm (the session's ``model``)."""
    return model


def _three(modes, gravity=9.81):
    """A three-link arm with uneven links, gravity on."""
    links = (
        Link(0.8, 1.5, 30.0, m_tip=2.0, J_tip=0.02, J_hub=1e-3),
        Link(0.6, 1.0, 8.0, m_tip=0.8, J_tip=5e-3, J_hub=5e-4),
        Link(0.4, 0.5, 2.0, m_tip=0.2, J_tip=1e-4, J_hub=1e-4),
    )
    return Arm(links, gravity=gravity, name="three").with_modes(modes)


@pytest.fixture(scope="module")
def arm3g():
    """Three links, modes (1, 2, 3), gravity on (generic kernels)."""
    return ArmModel(_three((1, 2, 3)), backend="generic")


@pytest.fixture(scope="module")
def arm4g():
    """Four links x 2 modes, gravity on, geared rotors on the joints (generic kernels)."""
    links = (
        Link(0.7, 1.2, 25.0, m_tip=1.0, J_tip=0.01, J_hub=1e-3),
        Link(0.6, 0.9, 12.0, m_tip=0.6, J_tip=4e-3, J_hub=5e-4),
        Link(0.5, 0.6, 5.0, m_tip=0.3, J_tip=1e-3, J_hub=2e-4),
        Link(0.4, 0.4, 2.0, m_tip=0.1, J_tip=1e-4, J_hub=1e-4),
    )
    act = tuple(Actuator(rotor_inertia=r, gear_ratio=20.0) for r in (5e-6, 3e-6, 2e-6, 1e-6))
    return ArmModel(Arm(links, gravity=9.81, name="four", actuators=act).with_modes(2), backend="generic")


def random_state(model, scale_q=0.05, scale_v=0.5):
    q = np.concatenate([RNG.uniform(-np.pi, np.pi, model.n), RNG.normal(0, scale_q, model.ne)])
    qd = RNG.normal(0, scale_v, model.N)
    return q, qd


ARMS = ["arm2", "arm3g", "arm4g"]


@pytest.mark.parametrize("name", ARMS)
def test_mass_matrix_symmetric_positive_definite(name, request):
    model = request.getfixturevalue(name)
    for _ in range(50):
        q, _ = random_state(model)
        M = model.mass_matrix(q)
        assert np.allclose(M, M.T, atol=0, rtol=0)
        assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("name", ARMS)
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


@pytest.mark.parametrize("name", ["arm3g", "arm4g"])
def test_h_is_the_christoffel_form_of_M_and_mdot_minus_2c_is_skew(name, request):
    """From M alone: C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) q'_i gives h_c = C q'.

    And N = Mdot - 2C is skew.
    """
    model = request.getfixturevalue(name)
    eps = 1e-6
    N = model.N
    q, qd = random_state(model)
    dM = np.array([(model.mass_matrix(q + eps * e) - model.mass_matrix(q - eps * e)) / (2 * eps) for e in np.eye(N)])
    C = 0.5 * (np.einsum("ikj,i->kj", dM, qd) + np.einsum("jki,i->kj", dM, qd) - np.einsum("kij,i->kj", dM, qd))
    h_c = model.bias(q, qd) - model.bias(q, np.zeros(N))
    assert np.allclose(C @ qd, h_c, rtol=1e-6, atol=1e-6 * np.abs(h_c).max())
    S = np.einsum("ikj,i->kj", dM, qd) - 2 * C  # Mdot - 2C
    assert np.abs(S + S.T).max() <= 1e-6 * np.abs(S).max()
    assert np.abs(S).max() > 1e-3  # not trivially zero


@pytest.mark.parametrize("name", ["arm3g", "arm4g"])
def test_gravity_term_is_potential_gradient(name, request):
    model = request.getfixturevalue(name)
    q, _ = random_state(model)
    g = model.bias(q, np.zeros(model.N))
    eps = 1e-6
    grad = np.array([
        (model.energy(q + eps * e, 0 * q).gravity - model.energy(q - eps * e, 0 * q).gravity) / (2 * eps)
        for e in np.eye(model.N)
    ])
    assert np.abs(g).max() > 1.0
    assert np.allclose(g, grad, rtol=1e-6, atol=1e-7)


def _simulate(model, x0, t_end, u_fun=None, rtol=1e-11, atol=1e-12):
    """Plant with u(t), augmented with the input power integral and the damping and friction losses."""
    N, n = model.N, model.n
    u_fun = u_fun or (lambda t: np.zeros(n))

    def f(t, y):
        u = u_fun(t)
        dx = model.rhs(t, y[:-2], u)
        qd = y[N:2 * N]
        loss = qd @ model.D @ qd + qd[:n] @ model.joint_friction(qd)
        return np.concatenate([dx, [qd[:n] @ u, loss]])

    return solve_ivp(f, (0, t_end), np.concatenate([x0, [0.0, 0.0]]), method="DOP853",
                     rtol=rtol, atol=atol, dense_output=False)


@pytest.mark.parametrize("name", ARMS)
def test_free_motion_conserves_energy(name, request):
    model = request.getfixturevalue(name)
    q, qd = random_state(model, scale_q=0.02, scale_v=0.3)
    sol = _simulate(model, np.concatenate([q, qd]), 3.0)
    assert sol.success
    E = np.array([model.energy(y[:model.N], y[model.N:2 * model.N]).total for y in sol.y.T])
    T0 = model.energy(q, qd).kinetic
    drift = np.max(np.abs(E - E[0])) / max(abs(E[0]), T0)
    assert drift < 1e-7, drift


def test_energy_rate_equals_joint_power(arm2):
    """dE/dt = Theta'^T u (no damping) and dE/dt = Theta'^T u - q'^T D q' (damped)."""
    def u_fun(t):
        return np.array([0.8 * math.sin(2 * t), -0.3 * math.cos(3 * t)])

    x0 = np.zeros(2 * arm2.N)
    for model in (arm2, ArmModel(table1().with_damping(0.02))):
        sol = _simulate(model, x0, 4.0, u_fun)
        y = sol.y[:, -1]
        E1 = model.energy(y[:model.N], y[model.N:2 * model.N]).total
        work, loss = y[-2], y[-1]
        assert abs(work) > 1e-2  # the input really did work
        assert abs(E1 - (work - loss)) < 1e-8 * max(1.0, abs(work))
        if model.D.any():
            assert loss > 1e-6


@pytest.mark.parametrize("n_links", [3, 4])
def test_energy_balance_under_torques_gravity_and_friction(n_links, arm3g, arm4g):
    """E(t) - E(0) = int Theta'^T u dt - int (q'^T D q' + Theta'^T tau_f) dt, with gravity, for n = 3 and 4."""
    base = arm3g if n_links == 3 else arm4g
    arm = base.arm.with_damping(0.01).with_actuators(
        tuple(Actuator(rotor_inertia=2e-6, gear_ratio=30.0, viscous=0.02, coulomb=0.05, coulomb_velocity=0.05)
              for _ in range(n_links)))
    model = ArmModel(arm, backend="generic")
    def u_fun(t):
        return np.array([3.0 * math.sin(2 * t + k) for k in range(n_links)])

    q0 = model.rest_state(np.linspace(-0.4, 0.6, n_links))
    x0 = np.concatenate([q0, np.zeros(model.N)])
    sol = _simulate(model, x0, 2.0, u_fun)
    assert sol.success
    E = [model.energy(y[:model.N], y[model.N:2 * model.N]).total for y in sol.y.T[[0, -1]]]
    work, loss = sol.y[-2, -1], sol.y[-1, -1]
    assert abs(work) > 1e-2 and loss > 1e-4
    assert abs((E[1] - E[0]) - (work - loss)) < 1e-7 * max(1.0, abs(work))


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


def test_rigid_blocks_match_closed_form_two_link(arm2):
    M_rigid, h_rigid = _rigid_two_link(arm2.arm)
    for _ in range(20):
        th = RNG.uniform(-np.pi, np.pi, 2)
        w = RNG.normal(0, 1, 2)
        q = np.concatenate([th, np.zeros(arm2.ne)])
        qd = np.concatenate([w, np.zeros(arm2.ne)])
        P = arm2.partition(q, qd)
        assert np.allclose(P.M_rr, M_rigid(th), rtol=1e-12, atol=1e-12)
        assert np.allclose(P.h_r, h_rigid(th, w), rtol=1e-10, atol=1e-12)


def test_stiff_limit_tends_to_rigid_arm():
    """With EI -> infinity the joint motion under a smooth torque tends to the rigid arm's."""
    def u_fun(t):
        return np.array([4.0, 0.4]) * math.sin(math.pi * t) ** 2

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


def test_tip_positions_stretched_arm(arm2):
    q = np.zeros(arm2.N)
    tips = arm2.tip_positions(q)
    L1, L2 = (l.length for l in arm2.arm.links)
    assert np.allclose(tips, [[L1, 0], [L1 + L2, 0]])
    q[:2] = [np.pi / 2, np.pi / 2]
    assert np.allclose(arm2.tip_positions(q), [[0, L1], [-L2, L1]], atol=1e-12)
    # a pure first-link deflection moves the second tip by w + L2 * w'
    q = np.zeros(arm2.N)
    q[2] = 1e-3
    ms = arm2.mode_shapes[0]
    tips = arm2.tip_positions(q)
    assert math.isclose(tips[0, 1], 1e-3 * ms.tip[0], rel_tol=1e-12)
    assert math.isclose(tips[1, 1], 1e-3 * ms.tip[0] + L2 * math.sin(1e-3 * ms.tip_slope[0]), rel_tol=1e-9)


def test_bad_link_data_is_refused():
    with pytest.raises(ValueError, match="EI"):
        Link(1.0, 1.0, -1.0)
    with pytest.raises(ValueError, match="n_modes"):
        Link(1.0, 1.0, 1.0, n_modes=0)


# ----------------------------------------------------------------------------- the oracle
def _oracle(model):
    """Sympy's own Lagrangian for this structure, lambdified, and its parameter vector."""
    sa = symbolic.derive(model.n, model.modes, model.gravity_on)
    f = {
        "M": sp.lambdify([sa.q, sa.p], sa.M, "numpy"),
        "h": sp.lambdify([sa.q, sa.qd, sa.p], sa.h, "numpy"),
        "V": sp.lambdify([sa.q, sa.p], sa.V_gravity, "numpy"),
        "tips": sp.lambdify([sa.q, sa.p], sa.tips, "numpy"),
    }
    return f, symbolic.parameter_vector(model.arm, model.mode_shapes)


@pytest.fixture(scope="module", params=[("table1", (2, 2), 0.0), ("three", (1, 1, 1), 9.81)],
                ids=["2x2", "3x1-gravity"])
def oracle_case(request):
    name, modes, g = request.param
    arm = table1(modes) if name == "table1" else _three(modes, gravity=g)
    models = {b: ArmModel(arm, backend=b) for b in ("generic", "unrolled")}
    return models, _oracle(models["generic"])


def test_recursion_agrees_with_the_symbolic_oracle(oracle_case):
    """M, h, the gravity potential and the tips of both compiled backends agree with sympy's Lagrangian to 1e-12."""
    models, (f, po) = oracle_case
    worst = 0.0
    for model in models.values():
        for _ in range(12):
            q, qd = random_state(model)
            ref = {"M": np.array(f["M"](q, po), float), "h": np.array(f["h"](q, qd, po), float).ravel(),
                   "V": float(f["V"](q, po)) if model.gravity_on else 0.0,
                   "tips": np.array(f["tips"](q, po), float)}
            got = {"M": model.mass_matrix(q), "h": model.bias(q, qd), "V": model.energy(q, qd).gravity,
                   "tips": model.tip_positions(q)}
            for k in ref:
                scale = max(1.0, float(np.max(np.abs(ref[k]))))
                err = float(np.max(np.abs(np.asarray(got[k]) - ref[k]))) / scale
                worst = max(worst, err)
                assert err < 1e-12, (model.backend, k, err)
    assert worst > 0.0  # two independent computations: not bit-identical


def test_algebraic_path_agrees_with_the_kernels(oracle_case):
    """The traced equations replayed on Pyomo variables (the collocation's path) equal the compiled kernels."""
    pyo = pytest.importorskip("pyomo.environ")
    models, _ = oracle_case
    model = models["unrolled"]
    q, qd = random_state(model)
    m = pyo.ConcreteModel()
    m.q = pyo.Var(range(model.N), initialize=dict(enumerate(q)))
    m.qd = pyo.Var(range(model.N), initialize=dict(enumerate(qd)))
    qs, qds = [m.q[i] for i in range(model.N)], [m.qd[i] for i in range(model.N)]
    M_alg, h_alg = model.algebraic_terms(qs, qds, pyo.sin, pyo.cos)
    M_num, h_num = model.mass_matrix(q), model.bias(q, qd)
    assert np.allclose(np.vectorize(pyo.value)(M_alg).astype(float), M_num, rtol=1e-12, atol=1e-12)
    assert np.allclose(np.vectorize(pyo.value)(h_alg).astype(float), h_num, rtol=1e-12, atol=1e-12)
    Me, he = model.algebraic_elastic_rows(qs, qds, pyo.sin, pyo.cos)
    assert np.allclose(np.vectorize(pyo.value)(Me).astype(float), M_num[model.n:], rtol=1e-12, atol=1e-12)
    assert np.allclose(np.vectorize(pyo.value)(he).astype(float), h_num[model.n:], rtol=1e-12, atol=1e-12)


def test_backends_agree_and_kernel_modules_are_per_structure():
    """Generic loops and straight-line code give the same equations; the straight-line kernels are their own module."""
    arm = three_link(1)
    g, u = ArmModel(arm, backend="generic"), ArmModel(arm, backend="unrolled")
    assert g.kernels.__name__ == "flexopt.model.kernels" and u.kernels.__name__ != g.kernels.__name__
    assert ArmModel(arm).kernels is u.kernels  # the same structure shares one compiled module
    for _ in range(10):
        q, qd = random_state(g)
        x = np.concatenate([q, qd])
        uu = RNG.normal(size=g.n)
        assert np.allclose(g.mass_matrix(q), u.mass_matrix(q), rtol=1e-13, atol=1e-13)
        assert np.allclose(g.bias(q, qd), u.bias(q, qd), rtol=1e-12, atol=1e-12)
        assert np.allclose(g.rhs(0.0, x, uu), u.rhs(0.0, x, uu), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("size", [0, 1, 2, 4, 6, 7])
def test_unrolled_cholesky_solve_is_spd_solve_bit_for_bit(size):
    """spd_solve_source(n): the loops of spd_solve unrolled for one size -- the same bits, A only read, and
    False on a matrix that is not positive definite."""
    from numba import njit  # not cached: exec'd source has no file

    from flexopt.numerics.linalg import spd_solve, spd_solve_source

    ns: dict = {"njit": njit, "sqrt": math.sqrt}
    exec(spd_solve_source(size, "solve"), ns)
    solve = ns["solve"]
    rng = np.random.default_rng(size)
    for _ in range(20):
        a = rng.normal(size=(size, size))
        A = a @ a.T + 0.1 * np.eye(size)
        b = rng.normal(size=size)
        x_loop, x_unrolled = np.empty(size), np.empty(size)
        A_before = A.copy()
        assert spd_solve(A.copy(), b, x_loop) and solve(A, b, x_unrolled)
        assert np.array_equal(x_loop, x_unrolled) and np.array_equal(A, A_before)
        if size:
            assert np.allclose(A_before @ x_unrolled, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())
            A[size - 1, size - 1] = -1.0  # not positive definite
            assert not solve(A, b, x_unrolled) and not spd_solve(A.copy(), b, x_loop)


def test_linearisation_jacobian_is_central_differences_of_the_dynamics(arm2):
    """linearise's compiled Jacobian (model.kernels.dynamics_jacobian) is the central difference of the forward
    dynamics column by column, bit for bit, and B = [0; M^-1 W]."""
    from flexopt.control.feedback import linearise

    model = arm2
    N = model.N
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = rng.normal(size=2 * N) * 0.1
        u = rng.normal(size=model.n)
        lin = linearise(model, x, u)
        for j in range(2 * N):
            h = 1e-6 * max(1.0, abs(x[j]))
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            col = (model.rhs(0.0, xp, u)[N:] - model.rhs(0.0, xm, u)[N:]) / (2 * h)
            assert np.array_equal(lin.A[N:, j], col)
        assert np.array_equal(lin.A[:N, N:], np.eye(N)) and not lin.A[:N, :N].any()
        assert np.allclose(lin.B[N:], np.linalg.solve(model.mass_matrix(x[:N]), model.W))


def test_traced_program_folds_structural_zeros_and_grows_polynomially():
    """The tracer shares and folds: the program for M and h grows like n N^2, not exponentially."""
    sizes = []
    for n in (1, 2, 3, 4):
        arm = Arm(tuple(Link(0.5, 1.0, 10.0, m_tip=0.1) for _ in range(n))).with_modes(2)
        m = ArmModel(arm, backend="generic")
        progs = tape.trace_arm(m.params, symbolic_params=True)
        sizes.append(len(progs.both) / (n * m.N**2))
    assert max(sizes) / min(sizes) < 4, sizes
    # a one-link arm at rest: the joint row of M is the rigid inertia, the structural zeros are gone
    p = ArmModel(Arm((Link(0.5, 1.0, 10.0, n_modes=1),)), backend="generic").params
    assert len(tape.trace_arm(p).both) < 40


# ----------------------------------------------------------------------------- actuators
def test_reflected_rotor_inertia_adds_on_the_joint_diagonal(arm2):
    act = (Actuator(rotor_inertia=3e-5, gear_ratio=50.0), Actuator(rotor_inertia=1e-5, gear_ratio=20.0))
    geared = ArmModel(table1().with_actuators(act))
    q, qd = random_state(arm2)
    dM = geared.mass_matrix(q) - arm2.mass_matrix(q)
    assert np.allclose(np.diag(dM)[:2], [3e-5 * 2500, 1e-5 * 400], rtol=1e-12)
    assert np.allclose(dM - np.diag(np.diag(dM)), 0.0, atol=1e-13)
    assert np.allclose(geared.bias(q, qd), arm2.bias(q, qd), rtol=1e-13, atol=1e-13)  # constant: no h term


def test_joint_friction_acts_in_the_plant_only(arm2):
    act = Actuator(viscous=0.3, coulomb=0.2, coulomb_velocity=0.01)
    fric = ArmModel(table1().with_actuators(act))
    q, qd = random_state(arm2)
    tau = fric.joint_friction(qd)
    assert np.allclose(tau, 0.3 * qd[:2] + 0.2 * np.tanh(qd[:2] / 0.01), rtol=1e-14)
    u = np.array([0.5, -0.1])
    # the forward dynamics see the friction as a torque opposing the joints
    assert np.allclose(fric.forward_dynamics(q, qd, u), arm2.forward_dynamics(q, qd, u - tau), rtol=1e-11, atol=1e-11)
    # the planning equations (M, h) do not
    assert np.array_equal(fric.mass_matrix(q), arm2.mass_matrix(q))
    assert np.array_equal(fric.bias(q, qd), arm2.bias(q, qd))
    assert fric.arm.has_friction and not fric.arm.without_friction().has_friction
    with pytest.raises(ValueError, match="gear_ratio"):
        Actuator(gear_ratio=0.0)
    with pytest.raises(ValueError, match="one Actuator per joint"):
        Arm(table1().links, actuators=(act,))


# ----------------------------------------------------------------------------- rest under gravity
@pytest.mark.parametrize("name", ["arm3g", "arm4g"])
def test_static_equilibrium_balances_gravity_and_stays_at_rest(name, request):
    model = request.getfixturevalue(name)
    theta = np.linspace(0.3, -0.5, model.n)
    Q = model.static_equilibrium(theta)
    q = np.concatenate([theta, Q])
    h = model.bias(q, np.zeros(model.N))
    n = model.n
    assert np.abs(Q).max() > 1e-4  # the links really sag
    assert np.allclose(model.K[n:, n:] @ Q + h[n:], 0.0, atol=1e-10 * np.abs(h[n:]).max())
    # held by the rest torque, the arm released there does not move
    u = model.rest_torque(theta)
    assert np.allclose(u, h[:n], rtol=1e-12)
    sol = solve_ivp(lambda t, x: model.rhs(t, x, u), (0, 1.0), np.concatenate([q, np.zeros(model.N)]),
                    method="DOP853", rtol=1e-10, atol=1e-12)
    assert np.abs(sol.y[:, -1] - sol.y[:, 0]).max() < 1e-8
    # small gravity: Q_eq tends to the linear estimate -K^-1 dV/dQ(Theta, 0)
    weak = ArmModel(Arm(model.arm.links, gravity=1e-3, actuators=model.arm.actuators), backend="generic")
    g0 = weak.bias(np.concatenate([theta, np.zeros(model.ne)]), np.zeros(model.N))[n:]
    lin = np.linalg.solve(weak.K[n:, n:], -g0)
    assert np.allclose(weak.static_equilibrium(theta), lin, rtol=1e-3, atol=1e-12)
    assert np.array_equal(ArmModel(Arm(model.arm.links), backend="generic").static_equilibrium(theta),
                          np.zeros(model.ne))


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
    _same_model(fast, ArmModel(arm, backend=base.backend), rtol=1e-13)
    assert fast.mode_shapes[0].omega[0] == pytest.approx(base.mode_shapes[0].omega[0] * math.sqrt(scales[0]))
    with pytest.raises(ValueError, match="only in the links' EI"):
        base.with_rigidity(base.arm.perturbed(m_tip_scale=1.1))


def test_vertical_preset_sags_as_the_closed_form_cantilever():
    """table1_vertical at the horizontal: each link's tip sag against the Euler-Bernoulli cantilever.

    Link 1 carries its own weight (q L^4 / 8 EI), the point load of its tip mass, link 2 and link 2's
    tip (P L^3 / 3 EI) and the moment of link 2's weight and tip about link 1's tip (M L^2 / 2 EI);
    link 2 its own weight and its tip mass.  Two clamped modes per link converge to the static
    solution to well under 1 %; the docstring quotes these figures (2.89 % and 0.93 %).
    """
    arm = table1_vertical(2)
    model = ArmModel(arm)
    l1, l2 = arm.links
    g = arm.gravity
    w = -model.tip_deflection(model.static_equilibrium(np.zeros(2)))  # sag is downward (negative)
    m2 = l2.rho * l2.length
    P = (l1.m_tip + m2 + l2.m_tip) * g
    M = (0.5 * m2 + l2.m_tip) * l2.length * g
    w1 = l1.rho * g * l1.length**4 / (8 * l1.EI) + P * l1.length**3 / (3 * l1.EI) + M * l1.length**2 / (2 * l1.EI)
    w2 = l2.rho * g * l2.length**4 / (8 * l2.EI) + l2.m_tip * g * l2.length**3 / (3 * l2.EI)
    np.testing.assert_allclose(w, [w1, w2], rtol=5e-3)
    # without the moment of link 2's weight, link 1's sag would be off by far more than the modal error
    w1_no_moment = w1 - M * l1.length**2 / (2 * l1.EI)
    assert abs(w[0] - w1_no_moment) > 10 * abs(w[0] - w1)
    doc = " ".join(table1_vertical.__doc__.split())
    assert f"{100 * w[0] / l1.length:.2f} % and {100 * w[1] / l2.length:.2f} %" in doc  # the docstring quotes the model


def test_arm_structure_describes_the_arm_model():
    """``model.structure.arm_structure`` (what ``flexopt validate`` estimates the compile time from, without
    numba) is the ArmModel's backend, structure key and traced size, for straight-line and generic arms."""
    from flexopt.model import layout, unrolled
    from flexopt.model.structure import arm_mode_shapes, arm_structure

    arms = (table1(), table1_vertical(), three_link(1), three_link(2), three_link(3))
    for arm in arms:
        model = ArmModel(arm)
        st = arm_structure(arm)
        assert (st.backend, st.key) == (model.backend, model.structure_key)
        assert st.operations == (unrolled.program_size(model.params) if model.backend == "unrolled" else 0)
        np.testing.assert_array_equal(layout.parameter_vector(arm, arm_mode_shapes(arm)), model.params)
    assert {arm_structure(a).backend for a in arms} == {"unrolled", "generic"}  # both kinds covered
