"""Tests for flexopt.trajectories: quintic (Sec. 3.2), Eq. (15) family, eval_ppoly, input shapers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import PPoly

from flexopt.trajectories import (
    JointTrajectory,
    PolynomialFamily,
    Shaper,
    eval_ppoly,
    optimal_polynomial,
    quintic,
    design_shaper,
    ei_shaper,
    insensitivity_band,
    insensitivity_width,
    shape_trajectory,
    shaped,
    shaped_quintic,
    zv_shaper,
    zvd_shaper,
)

pytestmark = pytest.mark.numerics

TH0 = np.array([0.3, -0.2])
THF = np.array([1.2, 0.9])


def _ends(traj):
    return traj.evaluate(traj.t0), traj.evaluate(traj.tf)


# ---------------------------------------------------------------- quintic

def test_quintic_boundary_conditions_exact():
    t0, tf = 0.5, 3.5
    q = quintic(TH0, THF, tf, t0=t0)
    assert q.n == 2 and q.t0 == t0 and q.tf == tf
    a, b = _ends(q)
    np.testing.assert_allclose(a.theta, TH0, atol=1e-14)
    np.testing.assert_allclose(b.theta, THF, atol=1e-14)
    for s in (a, b):
        np.testing.assert_allclose(s.dtheta, 0.0, atol=1e-13)
        np.testing.assert_allclose(s.ddtheta, 0.0, atol=1e-12)


def test_quintic_matches_paper_form_and_rest_outside():
    tf = 2.0
    q = quintic(0.0, 1.7, tf)
    t = np.linspace(0, tf, 41)
    s = t / tf
    np.testing.assert_allclose(q(t)[:, 0], 1.7 * (10 * s**3 - 15 * s**4 + 6 * s**5), atol=1e-14)
    out = q.evaluate(np.array([-1.0, tf + 1.0]))
    np.testing.assert_allclose(out.theta[:, 0], [0.0, 1.7])
    assert np.all(out.dtheta == 0) and np.all(out.ddtheta == 0)
    assert q.evaluate(0.7).theta.shape == (1,)
    assert q.evaluate(t).theta.shape == (41, 1)


def test_quintic_symmetry_and_peak_velocity():
    t0, tf = 1.0, 4.0
    q = quintic(TH0, THF, tf, t0=t0)
    t = np.linspace(t0, tf, 301)
    np.testing.assert_allclose(q(t0 + tf - t), TH0 + THF - q(t), atol=1e-13)
    v = q.evaluate(t).dtheta
    T = tf - t0
    np.testing.assert_allclose(np.abs(v).max(axis=0), 1.875 * np.abs(THF - TH0) / T, rtol=1e-12)
    np.testing.assert_allclose(q.evaluate(0.5 * (t0 + tf)).dtheta, 1.875 * (THF - TH0) / T, rtol=1e-12)


def test_quintic_jerk_and_bad_times():
    q = quintic(0.0, 1.0, 2.0)
    # theta''' = D/T^3 (60 - 360 s + 360 s^2): 60/8 at s=0
    np.testing.assert_allclose(q.jerk(0.0), [60.0 / 8.0])
    assert q.jerk(-1.0)[0] == 0.0
    with pytest.raises(ValueError):
        quintic(0.0, 1.0, 0.0)


# ---------------------------------------------------------------- Eq. (15) family

@pytest.mark.parametrize("m", [1, 2, 5, 8])
@pytest.mark.parametrize("free_a6", [False, True])
def test_eq15_boundary_conditions_random_B(m, free_a6):
    rng = np.random.default_rng(10 * m + free_a6)
    t0, tf = 0.2, 3.2
    fam = PolynomialFamily(TH0, THF, tf, m, t0=t0, free_a6=free_a6)
    assert fam.n_free == 2 * (m + free_a6)
    for _ in range(3):
        B = rng.normal(scale=2.0, size=(2, fam.n_basis))
        c = fam.coefficients(B)
        assert c.shape == (2, 7 + m)
        if not free_a6:
            np.testing.assert_array_equal(c[:, 6], 0.0)  # resolution a_6 = 0
        # rounding only: the 6x6 solve is backward stable, forward error <= cond(A_6) eps |c|; the residual of a
        # K-term dot product is <= gamma_K |c| |A|^T ~ K eps |c| |A|^T (Higham), plus eps |c| |A|^T from c's rounding
        A, eps = fam.boundary_matrix(7 + m), np.finfo(float).eps
        np.testing.assert_allclose(c, fam.solve_coefficients(B), rtol=0,
                                   atol=np.linalg.cond(A[:, :6]) * eps * np.abs(c).max())
        np.testing.assert_allclose(c @ A.T, fam.boundary_values(), rtol=0,
                                   atol=(A.shape[1] + 1) * eps * (np.abs(c) @ np.abs(A).T).max())
        traj = fam.trajectory(B)
        a, b = _ends(traj)
        np.testing.assert_allclose(a.theta, TH0, atol=1e-12)
        np.testing.assert_allclose(b.theta, THF, atol=1e-12)
        for smp in (a, b):
            np.testing.assert_allclose(smp.dtheta, 0.0, atol=1e-12)
            np.testing.assert_allclose(smp.ddtheta, 0.0, atol=1e-11)
        # flat B (row-major) is the same trajectory
        np.testing.assert_allclose(fam.coefficients(B.ravel()), c)


def test_eq15_zero_B_is_quintic_and_optimal_polynomial():
    fam = PolynomialFamily(TH0, THF, 3.0, 5)
    t = np.linspace(-0.5, 3.5, 57)
    q = quintic(TH0, THF, 3.0)
    for tr in (fam.trajectory(np.zeros((2, 5))), fam.trajectory(None), optimal_polynomial(TH0, THF, 3.0, np.zeros(10))):
        e1, e2 = tr.evaluate(t), q.evaluate(t)
        np.testing.assert_allclose(e1.theta, e2.theta, atol=1e-13)
        np.testing.assert_allclose(e1.dtheta, e2.dtheta, atol=1e-13)
        np.testing.assert_allclose(e1.ddtheta, e2.ddtheta, atol=1e-12)
    B = np.arange(10.0).reshape(2, 5) / 10
    np.testing.assert_allclose(optimal_polynomial(TH0, THF, 3.0, B)(t), fam.trajectory(B)(t), atol=1e-14)
    with pytest.raises(ValueError):
        fam.coefficients(np.zeros((2, 4)))


@pytest.mark.parametrize("free_a6", [False, True])
def test_null_basis_vanishes_at_both_ends(free_a6):
    m = 6
    fam = PolynomialFamily(TH0, THF, 2.0, m, free_a6=free_a6)
    N = fam.null_basis()
    assert N.shape == (m + free_a6, 7 + m)
    assert np.allclose(fam.basis_matrix, N)
    np.testing.assert_allclose(N @ fam.boundary_matrix(7 + m).T, 0.0, atol=1e-12)
    for row, p in zip(N, fam.free_powers):
        poly = np.polynomial.Polynomial(row)
        assert row[p] == 1.0
        for d in range(3):
            pd = poly.deriv(d) if d else poly
            assert abs(pd(0.0)) < 1e-12 and abs(pd(1.0)) < 1e-12
        # psi = s^3 (1 - s)^3 R(s): nonzero inside
        assert abs(poly(0.5)) > 1e-6


def test_theta_expr_matches_evaluate_and_is_linear():
    rng = np.random.default_rng(3)
    t0, tf = 0.5, 2.5
    fam = PolynomialFamily(TH0, THF, tf, 4, t0=t0)
    B1 = rng.normal(size=(2, 4))
    B2 = rng.normal(size=(2, 4))
    t = np.linspace(t0, tf, 33)
    s = fam.s_of(t)
    ev = fam.trajectory(B1).evaluate(t)
    th, d1, d2 = fam.theta_expr(s, B1)
    np.testing.assert_allclose(np.column_stack(th), ev.theta, atol=1e-12)
    np.testing.assert_allclose(np.column_stack(d1), ev.dtheta, atol=1e-11)
    np.testing.assert_allclose(np.column_stack(d2), ev.ddtheta, atol=1e-10)
    # nested list input, scalar s
    th_l, _, _ = fam.theta_expr(float(s[7]), B1.tolist())
    np.testing.assert_allclose(th_l, ev.theta[7], atol=1e-12)
    # linearity in B: theta(B1 + 2 B2) - theta(0) = (theta(B1) - theta(0)) + 2 (theta(B2) - theta(0))
    def f(B):
        return fam.trajectory(B).evaluate(t)

    e0, ea, eb, ec = f(np.zeros((2, 4))), f(B1), f(B2), f(B1 + 2 * B2)
    for name in ("theta", "dtheta", "ddtheta"):
        lhs = getattr(ec, name) - getattr(e0, name)
        rhs = (getattr(ea, name) - getattr(e0, name)) + 2 * (getattr(eb, name) - getattr(e0, name))
        np.testing.assert_allclose(lhs, rhs, atol=1e-10)


def test_theta_expr_symbolic_objects():
    sympy = pytest.importorskip("sympy")
    fam = PolynomialFamily([0.0], [1.0], 2.0, 2)
    s = sympy.Symbol("s")
    b = sympy.symbols("b0:2")
    th, d1, d2 = fam.theta_expr(s, [list(b)])
    vals = {s: 0.3, b[0]: 0.7, b[1]: -1.1}
    ev = fam.trajectory(np.array([[0.7, -1.1]])).evaluate(0.6)
    assert abs(float(th[0].subs(vals)) - ev.theta[0]) < 1e-12
    assert abs(float(d1[0].subs(vals)) - ev.dtheta[0]) < 1e-12
    assert abs(float(d2[0].subs(vals)) - ev.ddtheta[0]) < 1e-11
    assert sympy.expand(sympy.diff(th[0], s) / 2 - d1[0]) == 0


def test_theta_expr_pyomo():
    pyo = pytest.importorskip("pyomo.environ")
    fam = PolynomialFamily(TH0, THF, 3.0, 3)
    mdl = pyo.ConcreteModel()
    mdl.b = pyo.Var(range(2), range(3), initialize=0.0)
    mdl.s = pyo.Var(initialize=0.4)
    B = np.array([[0.1, -0.2, 0.3], [0.5, 0.0, -0.4]])
    for k in range(2):
        for j in range(3):
            mdl.b[k, j].value = B[k, j]
    th, d1, d2 = fam.theta_expr(mdl.s, mdl.b)
    ev = fam.trajectory(B).evaluate(1.2)
    np.testing.assert_allclose([pyo.value(e) for e in th], ev.theta, atol=1e-12)
    np.testing.assert_allclose([pyo.value(e) for e in d1], ev.dtheta, atol=1e-12)
    np.testing.assert_allclose([pyo.value(e) for e in d2], ev.ddtheta, atol=1e-11)


# ---------------------------------------------------------------- eval_ppoly (numba)

def _numba_eval(traj, t):
    x, c = traj.breakpoints, traj.coefficients
    assert x.flags.c_contiguous and c.flags.c_contiguous and c.dtype == np.float64
    out = np.empty((len(t), 3, traj.n))
    for i, ti in enumerate(t):
        eval_ppoly(x, c, float(ti), out[i, 0], out[i, 1], out[i, 2])
    return out


@pytest.mark.parametrize("which", ["eq15", "shaped", "random"])
def test_eval_ppoly_matches_python(which):
    rng = np.random.default_rng(5)
    if which == "eq15":
        traj = PolynomialFamily(TH0, THF, 3.0, 5, t0=0.5).trajectory(rng.normal(size=(2, 5)))
    elif which == "shaped":
        traj = shaped_quintic(TH0, THF, 3.0, zvd_shaper(2 * np.pi * 0.9))
        assert traj.n_intervals >= 4
    else:
        x = np.cumsum(rng.uniform(0.1, 1.0, size=8)) - 1.0
        traj = JointTrajectory(PPoly(rng.normal(size=(6, 7, 3)), x))
    t = np.concatenate([np.linspace(traj.t0 - 1.0, traj.tf + 1.0, 401), traj.breakpoints,
                        [traj.t0 - 1e-9, traj.tf + 1e-9]])
    got = _numba_eval(traj, t)
    ev = traj.evaluate(t)
    np.testing.assert_allclose(got[:, 0], ev.theta, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[:, 1], ev.dtheta, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(got[:, 2], ev.ddtheta, rtol=1e-10, atol=1e-10)
    # inside: same as raw scipy PPoly
    inside = (t >= traj.t0) & (t <= traj.tf)
    np.testing.assert_allclose(got[inside, 0], traj.ppoly(t[inside]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[inside, 2], traj.ppoly.derivative(2)(t[inside]), rtol=1e-10, atol=1e-10)
    # outside: rest at end values
    lo, hi = t < traj.t0, t > traj.tf
    np.testing.assert_allclose(got[lo, 0], np.broadcast_to(traj.ppoly(traj.t0), got[lo, 0].shape))
    np.testing.assert_allclose(got[hi, 0], np.broadcast_to(traj.ppoly(traj.tf), got[hi, 0].shape))
    assert np.all(got[lo | hi, 1:] == 0.0)


# ---------------------------------------------------------------- input shapers

def _residual(traj, omega, tend=None):
    """Residual amplitude of x'' + w^2 x = w^2 theta(t) (joint 0) after the command, from rest."""
    tend = traj.tf if tend is None else tend

    def f(t, y):
        return [y[1], -omega * omega * (y[0] - traj(t)[0])]

    y = np.array([traj(traj.t0)[0], 0.0])
    tb = traj.breakpoints
    for a, b in zip(tb[:-1], tb[1:]):  # integrate interval by interval (smooth pieces)
        y = solve_ivp(f, (a, b), y, method="DOP853", rtol=1e-11, atol=1e-13).y[:, -1]
    thf = traj(tend)[0]
    return float(np.hypot(y[0] - thf, y[1] / omega))


def test_shaper_definitions():
    zv, zvd = zv_shaper(3.0, 0.1), zvd_shaper(3.0, 0.1)
    K = np.exp(-0.1 * np.pi / np.sqrt(1 - 0.01))
    Td = 2 * np.pi / (3.0 * np.sqrt(1 - 0.01))
    np.testing.assert_allclose(zv.amplitudes, np.array([1, K]) / (1 + K))
    np.testing.assert_allclose(zv.times, [0, Td / 2])
    np.testing.assert_allclose(zvd.amplitudes, np.array([1, 2 * K, K * K]) / (1 + K) ** 2)
    np.testing.assert_allclose(zvd.times, [0, Td / 2, Td])
    assert zvd.duration == pytest.approx(Td)
    assert zv.transfer(3.0, 0.1) < 1e-14 and zvd.transfer(3.0, 0.1) < 1e-14
    assert zvd.transfer(3.3) < zv.transfer(3.3)
    with pytest.raises(ValueError):
        zv_shaper(-1.0)
    with pytest.raises(ValueError):
        Shaper([0.5, 0.6], [0.0, 1.0])


def test_shaped_rest_to_rest_exactly_at_tf():
    t0, tf = 0.25, 2.25
    sh = zvd_shaper(2 * np.pi)
    traj = shaped_quintic(TH0, THF, tf, sh, t0=t0)
    assert traj.t0 == t0 and traj.tf == tf
    a, b = _ends(traj)
    np.testing.assert_allclose(a.theta, TH0, atol=1e-14)
    np.testing.assert_allclose(b.theta, THF, atol=1e-13)
    for smp in (a, b):
        np.testing.assert_allclose(smp.dtheta, 0.0, atol=1e-12)
        np.testing.assert_allclose(smp.ddtheta, 0.0, atol=1e-10)
    # exact convolution: compare with the defining sum at random times
    base = quintic(TH0, THF, tf - sh.duration, t0=t0)
    t = np.random.default_rng(0).uniform(t0 - 0.5, tf + 0.5, 200)
    ref = sum(A * base(t - ti) for A, ti in zip(sh.amplitudes, sh.times))
    np.testing.assert_allclose(traj(t), ref, atol=1e-13)
    dref = sum(A * base.evaluate(t - ti).ddtheta for A, ti in zip(sh.amplitudes, sh.times))
    np.testing.assert_allclose(traj.evaluate(t).ddtheta, dref, atol=1e-10)
    # breakpoints at t0 + t_i and base end + t_i
    expected = np.unique(np.concatenate([[t0 + ti, base.tf + ti] for ti in sh.times]))
    np.testing.assert_allclose(traj.breakpoints, expected, atol=1e-12)
    # generic factory form
    tr2 = shaped(quintic, sh, TH0, THF, tf, t0=t0)
    np.testing.assert_allclose(tr2(t), traj(t), atol=1e-15)


def test_shaped_duration_too_long_raises():
    with pytest.raises(ValueError, match="duration"):
        shaped_quintic(0.0, 1.0, 1.0, zvd_shaper(2 * np.pi))  # ZVD lasts T_d = 1 s
    with pytest.raises(ValueError, match="duration"):
        shaped_quintic(0.0, 1.0, 0.4, zv_shaper(2 * np.pi))


def test_shape_trajectory_extends_by_duration():
    base = quintic(0.0, 1.0, 1.0)
    sh = zv_shaper(2 * np.pi)
    tr = shape_trajectory(base, sh)
    assert tr.tf == pytest.approx(1.5)
    assert tr(2.0)[0] == pytest.approx(1.0)


def test_shaped_command_cancels_residual_vibration():
    omega, tf = 2 * np.pi, 1.5  # T_d = 1 s
    unshaped = _residual(quintic(0.0, 1.0, tf), omega)
    assert unshaped > 0.05  # a 1.5 s quintic visibly excites a 1 Hz mode
    for sh in (zv_shaper(omega), zvd_shaper(omega)):
        r = _residual(shaped_quintic(0.0, 1.0, tf, sh), omega)
        assert r < 1e-8, (sh.name, r)
        assert r < 1e-5 * unshaped


def test_zvd_more_robust_than_zv():
    omega, tf = 2 * np.pi, 1.5
    zv = shaped_quintic(0.0, 1.0, tf, zv_shaper(omega))
    zvd = shaped_quintic(0.0, 1.0, tf, zvd_shaper(omega))
    unshaped = quintic(0.0, 1.0, tf)
    worst_zv = worst_zvd = 0.0
    for f in (0.9, 0.95, 1.05, 1.1):
        r_zv, r_zvd = _residual(zv, f * omega), _residual(zvd, f * omega)
        assert r_zvd < r_zv, (f, r_zv, r_zvd)
        worst_zv, worst_zvd = max(worst_zv, r_zv), max(worst_zvd, r_zvd)
    assert worst_zvd < 0.5 * worst_zv
    assert worst_zvd < 0.25 * _residual(unshaped, omega)


# ---------------------------------------------------------------- shaper sensitivity (one linear mode)
def _simulated_residual(shaper, ratio, zeta=0.0, grid=2000):
    """Singer-Seering V measured on x'' + 2 zeta w x' + w^2 x = w^2 u for the shaped unit step u.

    Undamped shapers (impulses at multiples of T/2): scipy.signal.lsim with a zero-order hold on a grid
    that holds every impulse time (exact).  Otherwise: solve_ivp between the impulses (tight tolerances).
    Residual amplitude after the last impulse, relative to a unit step started at t_n.
    """
    from scipy.signal import lsim

    w = ratio * shaper.omega
    wd = w * np.sqrt(1 - zeta**2)
    t_end = shaper.duration + 2.0 * np.pi / shaper.omega
    A = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    B = np.array([[0.0], [w * w]])
    half = np.pi / shaper.omega
    if zeta == 0.0 and np.allclose(shaper.times / half, np.round(shaper.times / half)):
        dt = (np.pi / shaper.omega) / grid
        T = dt * np.arange(int(round(t_end / dt)) + 1)
        U = np.zeros(T.size)
        for a, ti in zip(shaper.amplitudes, shaper.times):
            U[int(round(ti / dt)):] += a
        _, _, X = lsim((A, B, np.eye(2), np.zeros((2, 1))), U, T, interp=False)
        x, v = X[-1]
    else:
        y, u = np.zeros(2), 0.0
        edges = list(shaper.times) + [t_end]
        for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
            u += shaper.amplitudes[k]
            y = solve_ivp(lambda t, s: A @ s + B[:, 0] * u, (a, b), y, method="DOP853", rtol=1e-12,
                          atol=1e-14).y[:, -1]
        x, v = y
    e = x - 1.0
    amp = np.hypot(e, (v + zeta * w * e) / wd)
    unit = np.exp(-zeta * w * (t_end - shaper.duration)) / np.sqrt(1 - zeta**2)  # unit step started at t_n
    return amp / unit


def test_insensitivity_widths_on_one_undamped_mode():
    """5 % widths: ZV 0.064 (+-3.2 %), ZVD 0.287, EI 0.40, from the formula, its closed forms and a simulation."""
    v = 0.05
    closed = {"zv": 2 - 4 / np.pi * np.arccos(v), "zvd": 2 - 4 / np.pi * np.arccos(np.sqrt(v)),
              "ei": 2 * (1 - np.arccos((3 * v - 1) / (1 + v)) / np.pi)}
    quoted = {"zv": (0.064, 3), "zvd": (0.287, 3), "ei": (0.40, 2)}
    for kind, (value, digits) in quoted.items():
        sh = design_shaper(kind, 7.0)
        lo, hi = insensitivity_band(sh, 0.05)
        assert round(hi - lo, digits) == value, kind
        assert hi - lo == pytest.approx(closed[kind], abs=1e-8), kind
        assert 1 - lo == pytest.approx(hi - 1, abs=1e-9)  # symmetric for an undamped mode
        # a linear mass-spring driven by the shaped step agrees with the formula, edges included
        for r in (0.7, 0.9, lo, 1.0, hi, 1.15):
            assert _simulated_residual(sh, r) == pytest.approx(sh.residual_vibration(r), abs=1e-9), (kind, r)
        assert _simulated_residual(sh, lo) == pytest.approx(0.05, abs=1e-8)
    assert round(1 - insensitivity_band(zv_shaper(7.0))[0], 3) == 0.032
    widths = [insensitivity_width(design_shaper(k, 1.0)) for k in ("zv", "zvd", "ei")]
    assert widths == sorted(widths)
    assert insensitivity_width(design_shaper("ei", 1.0), tol=0.02) == 0.0  # V(1) = 5 % > 2 %


@pytest.mark.parametrize("zeta", [0.0, 0.1])
@pytest.mark.parametrize("v_tol", [0.05, 0.1])
def test_ei_shaper(zeta, v_tol):
    """EI: impulses sum to 1, V = v_tol at the design frequency (its hump), V = 0 at two zeros either side."""
    from scipy.optimize import minimize_scalar

    sh = ei_shaper(3.0, zeta, v_tol=v_tol)
    assert sh.amplitudes.sum() == pytest.approx(1.0, abs=1e-14) and np.all(sh.amplitudes > 0)
    assert sh.residual_vibration(1.0) == pytest.approx(v_tol, abs=1e-12)
    h = 1e-5
    assert abs(sh.residual_vibration(1 + h) - sh.residual_vibration(1 - h)) < 1e-8  # dV/dr = 0 at 1
    if zeta == 0.0:
        d = np.arccos((1 - v_tol) / (1 + v_tol)) / np.pi
        np.testing.assert_allclose(sh.residual_vibration(np.array([1 - d, 1 + d])), 0.0, atol=1e-14)
        np.testing.assert_allclose(sh.amplitudes, np.array([1 + v_tol, 2 * (1 - v_tol), 1 + v_tol]) / 4)
    for lo, hi in ((0.6, 1.0), (1.0, 1.5)):
        z = minimize_scalar(sh.residual_vibration, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
        assert z.fun < 1e-7 and abs(z.x - 1.0) > 0.05
    assert _simulated_residual(sh, 1.0, zeta) == pytest.approx(v_tol, abs=1e-8)
    assert _simulated_residual(sh, 1.2, zeta) == pytest.approx(sh.residual_vibration(1.2), abs=1e-8)
    assert insensitivity_width(sh, v_tol) > insensitivity_width(zvd_shaper(3.0, zeta), v_tol)


def test_shaper_options_are_checked():
    with pytest.raises(ValueError, match="v_tol"):
        ei_shaper(3.0, v_tol=0.0)
    with pytest.raises(ValueError, match="has no option 'v_tol'"):
        design_shaper("zvd", 3.0, v_tol=0.1)
    with pytest.raises(ValueError, match="must be one of"):
        design_shaper("zvdd", 3.0)
    with pytest.raises(ValueError, match="design frequency"):
        Shaper([0.5, 0.5], [0.0, 1.0]).residual_vibration(1.0)
    assert design_shaper("EI", 3.0, v_tol=0.1).residual_vibration(1.0) == pytest.approx(0.1)
