"""Clamped tip-loaded beam modes: roots, shapes, normalisation, integrals."""

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.linalg import eigh

from flexopt.model.links import Link, table1
from flexopt.model.modes import (
    ModeShapes,
    characteristic,
    clamped_modes,
    modal_damping,
    modes_for_link,
)

pytestmark = pytest.mark.numerics

LINK1 = dict(length=1.005, rho=2.032, EI=47.25, m_tip=7.66, J_tip=0.171)
LINK2 = dict(length=0.52, rho=0.706, EI=1.749, m_tip=0.51, J_tip=6.23e-5)

# (L, rho, EI, M_t, J_t) — paper links plus a spread of dimensionless loads
CASES = [
    tuple(LINK1.values()),
    tuple(LINK2.values()),
    (1.0, 1.0, 1.0, 1.0, 0.1),      # mu=1,  nu=0.1
    (2.0, 0.5, 3.0, 10.0, 4.0),     # mu=10, nu=0.5
    (1.0, 1.0, 1.0, 0.0, 5.0),      # pure rotary inertia
    (1.0, 1.0, 1.0, 100.0, 0.0),    # heavy point mass
    (1.0, 1.0, 1.0, 50.0, 50.0),    # two low tip-body modes
]


def fe_frequencies(L, rho, EI, Mt, Jt, n_el=40, k=3):
    """Independent check: cubic Hermite beam FE + lumped tip mass/inertia, eigh.

    Solved as M v = (1/omega^2) K v for the k largest 1/omega^2: eigh's rounding is ~eps relative to the largest
    eigenvalue, which is then the lowest mode's (eps (omega_k/omega_1)^2 relative for mode k), not the mesh's
    highest omega^2 (that made the heavy-tip modes' round-off 3e-5 at n_el = 60, and BLAS-dependent)."""
    h = L / n_el
    ke = EI / h**3 * np.array([[12, 6 * h, -12, 6 * h],
                               [6 * h, 4 * h**2, -6 * h, 2 * h**2],
                               [-12, -6 * h, 12, -6 * h],
                               [6 * h, 2 * h**2, -6 * h, 4 * h**2]])
    me = rho * h / 420 * np.array([[156, 22 * h, 54, -13 * h],
                                   [22 * h, 4 * h**2, 13 * h, -3 * h**2],
                                   [54, 13 * h, 156, -22 * h],
                                   [-13 * h, -3 * h**2, -22 * h, 4 * h**2]])
    nd = 2 * (n_el + 1)
    K, M = np.zeros((nd, nd)), np.zeros((nd, nd))
    for e in range(n_el):
        s = slice(2 * e, 2 * e + 4)
        K[s, s] += ke
        M[s, s] += me
    M[-2, -2] += Mt
    M[-1, -1] += Jt
    K, M = K[2:, 2:], M[2:, 2:]          # clamp w(0), w'(0)
    inv_w2 = eigh(M, K, eigvals_only=True, subset_by_index=[K.shape[0] - k, K.shape[0] - 1])
    return 1.0 / np.sqrt(inv_w2[::-1])


def tip_gram(ms):
    return (ms.mass + ms.m_tip * np.outer(ms.tip, ms.tip)
            + ms.J_tip * np.outer(ms.tip_slope, ms.tip_slope))


# ---------------------------------------------------------------- roots

def test_bare_clamped_free_roots_and_omega():
    L, rho, EI = 0.8, 1.3, 2.7
    ms = clamped_modes(L, rho, EI, n_modes=4)
    np.testing.assert_allclose(ms.lam, [1.87510407, 4.69409113, 7.85475744, 10.99554073], atol=1e-7)
    np.testing.assert_allclose(ms.lam[:3], [1.8751, 4.6941, 7.8548], atol=1e-4)
    np.testing.assert_allclose(ms.beta, ms.lam / L, rtol=1e-15)
    np.testing.assert_allclose(ms.omega, ms.lam**2 / L**2 * np.sqrt(EI / rho), rtol=1e-14)
    assert ms.n_modes == 4 and ms.coef.shape == (4, 2)
    # higher modes: asymptotically (2j-1) pi / 2; cos(lam) cosh(lam) = -1 puts lam at
    # (2j-1) pi / 2 +- arcsin(1/cosh lam)
    # exactly (1.4e-6 away at j = 5), to brentq's xtol + rtol |lam| (1e-15, 4 eps) on each side of the bracket
    ms8 = clamped_modes(1, 1, 1, n_modes=8)
    lam = ms8.lam[4:]
    np.testing.assert_allclose(np.abs(lam - (2 * np.arange(5, 9) - 1) * np.pi / 2), np.arcsin(1 / np.cosh(lam)), rtol=0,
                               atol=2 * (1e-15 + 4 * np.finfo(float).eps * lam.max()))


@pytest.mark.parametrize("lam", [0.3, 1.7, 4.0, 9.5])
@pytest.mark.parametrize("mu,nu", [(0.0, 0.0), (3.7, 0.08), (0.0, 2.0), (12.0, 0.7)])
def test_characteristic_is_scaled_2x2_determinant(lam, mu, nu):
    ch, c, sh, s = np.cosh(lam), np.cos(lam), np.sinh(lam), np.sin(lam)
    a = np.array([[ch + c - nu * lam**3 * (sh + s), sh + s - nu * lam**3 * (ch - c)],
                  [sh - s + mu * lam * (ch - c), ch + c + mu * lam * (sh - s)]])
    assert characteristic(lam, mu, nu) == pytest.approx(np.linalg.det(a) / (2 * ch), rel=1e-10, abs=1e-12)


@pytest.mark.parametrize("case", CASES)
def test_tip_loaded_roots_residual_and_fe(case):
    L, rho, EI, Mt, Jt = case
    ms = clamped_modes(L, rho, EI, Mt, Jt, n_modes=3)
    mu, nu = Mt / (rho * L), Jt / (rho * L**3)
    lam = ms.lam
    assert np.all(np.diff(lam) > 0) and lam[0] > 0
    scale = 1 + mu * lam + nu * lam**3 + mu * nu * lam**4
    assert np.all(np.abs(characteristic(lam, mu, nu)) < 1e-12 * scale)
    # no root missed: the FE frequencies (upper bounds, converged) match one to one
    np.testing.assert_allclose(ms.omega, fe_frequencies(L, rho, EI, Mt, Jt), rtol=1e-3)


def test_tip_loaded_roots_agree_with_fe_tightly_for_paper_links():
    for link in (LINK1, LINK2):
        ms = clamped_modes(**link, n_modes=3)
        fe = fe_frequencies(*link.values(), n_el=30)
        # FE discretisation error O((beta h)^4), 1.8e-6 at most here (16x less per halving of h); round-off ~1e-10
        np.testing.assert_allclose(ms.omega, fe, rtol=1e-5)
        assert np.all(fe >= ms.omega * (1 - 1e-6))   # FE (conforming) is an upper bound, up to round-off


def test_no_missed_roots_many_modes():
    case = (1.0, 1.0, 1.0, 50.0, 50.0)
    ms = clamped_modes(*case, n_modes=6)
    # FE discretisation O((beta h)^4): 2.1e-6 at mode 6 (beta h = 0.24); round-off eps (omega_6/omega_1)^2 ~ 6e-10
    np.testing.assert_allclose(ms.omega, fe_frequencies(*case, n_el=60, k=6), rtol=1e-4)


def test_large_tip_load_limits():
    # M_t -> oo (nu = 0): the tip-mass mode goes to 0, with lam^4 ~ 3/(mu + 33/140)
    # (Rayleigh, static shape); the next root tends to clamped-pinned 3.9266.
    mu = 1e6
    ms = clamped_modes(1.0, 1.0, 1.0, mu, 0.0, n_modes=3)
    assert ms.lam[0] ** 4 == pytest.approx(3 / (mu + 33 / 140), rel=1e-6)
    assert ms.lam[1] == pytest.approx(3.9266023, abs=1e-4)
    assert ms.lam[2] == pytest.approx(7.0685827, abs=1e-4)
    # J_t -> oo too: two tip-body modes go to 0, next root -> clamped-clamped 4.7300
    ms = clamped_modes(1.0, 1.0, 1.0, mu, mu, n_modes=3)
    assert ms.lam[1] < 0.1
    assert ms.lam[2] == pytest.approx(4.7300408, abs=1e-4)
    # J_t -> oo alone: clamped-sliding 2.3650
    ms = clamped_modes(1.0, 1.0, 1.0, 0.0, mu, n_modes=2)
    assert ms.lam[1] == pytest.approx(2.3650204, abs=1e-4)
    # monotone: more tip mass, lower frequencies
    lam_a = clamped_modes(1, 1, 1, 1.0, 0.1, n_modes=3).lam
    lam_b = clamped_modes(1, 1, 1, 2.0, 0.2, n_modes=3).lam
    assert np.all(lam_b < lam_a)


# ---------------------------------------------------------------- shapes

@pytest.mark.parametrize("case", CASES + [(1.0, 1.0, 1.0, 0.0, 0.0)])
def test_shapes_satisfy_boundary_conditions_and_ode(case):
    L, rho, EI, Mt, Jt = case
    ms = clamped_modes(L, rho, EI, Mt, Jt, n_modes=8)
    w2 = ms.omega**2
    d = [ms.shape([0.0, L], k) for k in range(5)]
    np.testing.assert_allclose(d[0][0], 0, atol=1e-12)
    np.testing.assert_allclose(d[1][0] / ms.beta, 0, atol=1e-12)
    # moment EI phi''(L) = J w^2 phi'(L), shear EI phi'''(L) = -M w^2 phi(L)
    sc2 = EI * ms.beta**2 * (np.abs(ms.coef).sum(1) + 1)
    np.testing.assert_allclose((EI * d[2][1] - Jt * w2 * d[1][1]) / sc2, 0, atol=1e-9)
    sc3 = EI * ms.beta**3 * (np.abs(ms.coef).sum(1) + 1)
    np.testing.assert_allclose((EI * d[3][1] + Mt * w2 * d[0][1]) / sc3, 0, atol=1e-9)
    x = np.linspace(0, L, 37)
    np.testing.assert_allclose(ms.shape(x, 4), ms.beta**4 * ms.shape(x, 0),
                               atol=1e-10 * np.max(ms.beta**4))
    # tip values/slope and sign convention
    np.testing.assert_allclose(ms.shape([L])[0], ms.tip, atol=1e-14)
    np.testing.assert_allclose(ms.shape([L], 1)[0], ms.tip_slope, atol=1e-12)
    assert np.all((ms.tip > 0) | ((ms.tip == 0) & (ms.tip_slope > 0)))


def test_shape_derivatives_consistent_with_finite_differences():
    ms = clamped_modes(**LINK1, n_modes=4)
    x = np.linspace(0.05, 0.95, 11) * LINK1["length"]
    h = 1e-5
    for k in range(4):
        fd = (ms.shape(x + h, k) - ms.shape(x - h, k)) / (2 * h)
        np.testing.assert_allclose(fd, ms.shape(x, k + 1), rtol=1e-6, atol=1e-6 * ms.beta[-1] ** (k + 1))


def test_coef_matches_textbook_form():
    ms = clamped_modes(**LINK2, n_modes=3)
    x = np.linspace(0, LINK2["length"], 23)
    bx = np.outer(x, ms.beta)
    A, B = ms.coef[:, 0], ms.coef[:, 1]
    phi = A * (np.cosh(bx) - np.cos(bx)) + B * (np.sinh(bx) - np.sin(bx))
    np.testing.assert_allclose(phi, ms.shape(x), atol=1e-10)


def test_shape_rejects_bad_derivative():
    ms = clamped_modes(1, 1, 1)
    with pytest.raises(ValueError):
        ms.shape([0.5], 5)


# ---------------------------------------------------------------- normalisation, integrals

@pytest.mark.parametrize("case", CASES + [(1.0, 1.0, 1.0, 0.0, 0.0)])
def test_orthonormality_and_stiffness(case):
    ms = clamped_modes(*case, n_modes=8)
    np.testing.assert_allclose(tip_gram(ms), np.eye(8), atol=1e-10)
    np.testing.assert_allclose(ms.stiffness / np.outer(ms.omega, ms.omega), np.eye(8), atol=1e-8)
    np.testing.assert_allclose(np.diag(ms.stiffness), ms.omega**2, rtol=1e-8)
    assert np.allclose(ms.mass, ms.mass.T) and np.allclose(ms.stiffness, ms.stiffness.T)


@pytest.mark.parametrize("case", [tuple(LINK1.values()), tuple(LINK2.values()), (1.0, 1.0, 1.0, 0.0, 0.0)])
def test_integrals_against_quad(case):
    L, rho, EI, Mt, Jt = case
    ms = clamped_modes(*case, n_modes=3)
    f = lambda x, k=0: ms.shape([x], k)[0]  # noqa: E731
    for j in range(3):
        q = lambda g, ea=1e-12: quad(g, 0, L, epsabs=ea, epsrel=1e-11, limit=200)[0]  # noqa: E731
        assert ms.int_phi[j] == pytest.approx(q(lambda x: rho * f(x)[j]), rel=1e-9, abs=1e-12)
        assert ms.int_x_phi[j] == pytest.approx(q(lambda x: rho * x * f(x)[j]), rel=1e-9, abs=1e-12)
        for k in range(j, 3):
            assert ms.mass[j, k] == pytest.approx(q(lambda x: rho * f(x)[j] * f(x)[k]), rel=1e-9, abs=1e-12)
            assert ms.stiffness[j, k] == pytest.approx(
                q(lambda x: EI * f(x, 2)[j] * f(x, 2)[k], 1e-11 * ms.omega[k] ** 2),
                rel=1e-9, abs=1e-9 * ms.omega[k] ** 2)


def test_bare_beam_closed_form_integrals():
    # uniform cantilever (rho = L = 1), unit-mass modes: (∫phi_j)^2 = 4 sigma_j^2 / lam_j^2 with
    # sigma_j = (sinh - sin)/(cosh + cos) (lam_j); effective mass fractions 0.6131, 0.1883, 0.0647
    ms = clamped_modes(1.0, 1.0, 1.0, n_modes=8)
    lam = ms.lam
    sigma = (np.sinh(lam) - np.sin(lam)) / (np.cosh(lam) + np.cos(lam))
    np.testing.assert_allclose(ms.int_phi**2, 4 * sigma**2 / lam**2, rtol=1e-10)
    np.testing.assert_allclose(ms.int_phi[:3] ** 2, [0.6131, 0.1883, 0.0647], atol=2e-4)
    # bare tip value of a unit-mass cantilever mode is 2 (all modes)
    np.testing.assert_allclose(ms.tip, 2.0, rtol=1e-10)


# ---------------------------------------------------------------- helpers

def test_modes_for_link_and_override():
    link = table1(modes=3).links[0]
    ms = modes_for_link(link)
    assert isinstance(ms, ModeShapes) and ms.n_modes == 3
    ref = clamped_modes(link.length, link.rho, link.EI, link.m_tip, link.J_tip, 3)
    np.testing.assert_array_equal(ms.lam, ref.lam)
    heavy = modes_for_link(link, m_tip=20.0, J_tip=0.5)
    assert heavy.m_tip == 20.0 and heavy.J_tip == 0.5
    assert np.all(heavy.omega < ms.omega)
    assert modes_for_link(Link(1.0, 1.0, 1.0, n_modes=1)).lam[0] == pytest.approx(1.8751041, abs=1e-7)


def test_modal_damping():
    ms = clamped_modes(**LINK2, n_modes=3)
    D = modal_damping(ms, 0.02)
    np.testing.assert_allclose(D, np.diag(0.04 * ms.omega))
    assert np.all(modal_damping(ms, 0.0) == 0)
    with pytest.raises(ValueError):
        modal_damping(ms, -0.1)


def test_input_validation():
    with pytest.raises(ValueError):
        clamped_modes(0.0, 1.0, 1.0)
    with pytest.raises(ValueError):
        clamped_modes(1.0, 1.0, 1.0, m_tip=-1.0)
    with pytest.raises(ValueError):
        clamped_modes(1.0, 1.0, 1.0, n_modes=0)


def test_brentq_is_scipys_iteration_bit_for_bit():
    """numerics.roots.brentq (the mode shapes' root polish, without importing scipy.optimize) is scipy's
    brentq step for step: the same root, to the last bit, on brackets of the characteristic function and of
    functions with multiple roots; the same failures."""
    import math

    from scipy.optimize import brentq as scipy_brentq

    from flexopt.model.modes import characteristic
    from flexopt.numerics.roots import brentq

    rng = np.random.default_rng(7)
    checked = 0
    for k in range(300):
        mu, nu = rng.uniform(0, 5) * (k % 3 > 0), rng.uniform(0, 0.5) * (k % 2)
        grid = np.linspace(0.5, 12.0, 200)
        v = characteristic(grid, mu, nu)
        for i in np.nonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0)[0][:3]:
            a, b = (grid[i], grid[i + 1]) if k % 4 else (grid[i + 1], grid[i])
            f = lambda x: characteristic(x, mu, nu)  # noqa: E731
            kw = dict(xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200)
            assert brentq(f, a, b, **kw) == scipy_brentq(f, a, b, **kw)
            checked += 1
    for p in (1, 3, 5):
        c = 0.3 * p
        f = lambda x: (x - c) ** p * (1 + 0.1 * math.sin(5 * x))  # noqa: E731
        assert brentq(f, c - 1.3, c + 0.7, maxiter=500) == scipy_brentq(f, c - 1.3, c + 0.7, maxiter=500)
    assert checked > 300
    with pytest.raises(ValueError, match="different signs"):
        brentq(lambda x: x * x + 1, -1.0, 1.0)
    with pytest.raises(ValueError, match="did not converge"):
        brentq(lambda x: x ** 5, -1.0, 3.0, maxiter=3)
