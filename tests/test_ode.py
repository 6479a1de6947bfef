"""Tests of the compiled DOP853 integrator (flexopt.numerics.ode).

Real integrations only: exact solutions, scipy's DOP853 as the reference controller,
and invariants of the dense output and of the zero-order-hold stepping helper.
"""

from __future__ import annotations


import numpy as np
import pytest
from numba import njit
from scipy.integrate import solve_ivp

from flexopt.numerics import (
    OdeSolution,
    dense_eval,
    dop853_advance,
    dop853_hold,
    dop853_hold_many,
    dop853_solve,
    hold_many_workspace,
    hold_workspace,
    integrate,
)

pytestmark = pytest.mark.numerics

OMEGA = np.array([4.0, 8.0, 70.0, 100.0])
Y0 = np.array([1.0, -0.5, 0.01, 0.02, 0.0, 1.0, 0.5, -1.0])


@njit(cache=True)
def osc_rhs(t, y, args, out):
    """Bank of harmonic oscillators q_i'' = -w_i^2 q_i + u_i, state (q, q')."""
    w = args[0]
    u = args[1]
    m = w.shape[0]
    for i in range(m):
        out[i] = y[m + i]
        out[m + i] = -w[i] * w[i] * y[i] + u[i]


@njit(cache=True)
def vdp_rhs(t, y, args, out):
    mu = args[0]
    out[0] = y[1]
    out[1] = mu * (1.0 - y[0] * y[0]) * y[1] - y[0]


@njit(cache=True)
def lin_rhs(t, y, args, out):
    a = args[0]
    for i in range(y.shape[0]):
        out[i] = a * y[i]


@njit(cache=True)
def square_rhs(t, y, args, out):
    out[0] = y[0] * y[0]


@njit(cache=True)
def square_rhs_of(t, y, b, bundle, out):
    out[0] = y[0] * y[0]


OSC_ARGS = (OMEGA, np.zeros(4))


def osc_exact(t, t0=0.0, y0=Y0, w=OMEGA):
    """Exact free response of the oscillator bank, t scalar or array -> (..., 8)."""
    dt = np.asarray(t, dtype=float)[..., None] - t0
    q0, v0 = y0[:4], y0[4:]
    c, s = np.cos(w * dt), np.sin(w * dt)
    return np.concatenate([q0 * c + v0 / w * s, -q0 * w * s + v0 * c], axis=-1)


def osc_np(t, y):
    return np.concatenate([y[4:], -(OMEGA**2) * y[:4]])


AMPLITUDE = np.abs(osc_exact(np.linspace(0.0, 1.0, 4001))).max(axis=0)


def rel_err(y, y_ref):
    """Error per component relative to that component's amplitude, max over all."""
    return float(np.max(np.abs(np.asarray(y) - y_ref) / AMPLITUDE))


# ---------------------------------------------------------------------------
@pytest.mark.parametrize("t0,t1", [(0.0, 3.0), (3.0, 0.0)])
def test_harmonic_forward_backward_vs_exact(t0, t1):
    y0 = osc_exact(t0)
    sol = integrate(osc_rhs, t0, t1, y0, OSC_ARGS, rtol=1e-8, atol=1e-10)
    assert isinstance(sol, OdeSolution)
    assert sol.success and sol.status == "success"
    assert sol.t_nodes[0] == t0 and sol.t_nodes[-1] == t1
    assert np.all(np.sign(np.diff(sol.t_nodes)) == np.sign(t1 - t0))
    assert sol.y_nodes.shape == (sol.stats.n_steps + 1, 8)
    # nodal global error ~ tolerance (~48 periods of the 100 rad/s mode)
    node_err = rel_err(sol.y_nodes, osc_exact(sol.t_nodes))
    assert node_err < 3e-6
    assert rel_err(sol.y_final, osc_exact(t1)) < 3e-6
    # dense output at many points strictly between nodes
    ts = np.linspace(t0, t1, 3001)
    dense_err = rel_err(sol(ts), osc_exact(ts))
    assert dense_err < 3.0 * node_err + 1e-8
    mids = 0.5 * (sol.t_nodes[:-1] + sol.t_nodes[1:])
    assert rel_err(sol(mids), osc_exact(mids)) < 3.0 * node_err + 1e-8
    # at the nodes the interpolant reproduces the steps
    np.testing.assert_allclose(sol(sol.t_nodes), sol.y_nodes, rtol=0, atol=1e-12)


def test_dense_output_shapes_and_span_checks():
    sol = integrate(osc_rhs, 1.0, 0.0, osc_exact(1.0), OSC_ARGS)
    assert sol(0.5).shape == (8,)
    assert sol(np.array([0.1, 0.2, 0.3])).shape == (3, 8)
    assert sol(np.zeros((2, 5))).shape == (2, 5, 8)
    for bad in (1.0 + 1e-6, -1e-6, np.array([0.5, 2.0]), np.nan):
        with pytest.raises(ValueError):
            sol(bad)
    # compiled dense_eval agrees with the wrapper
    out = np.empty(8)
    dense_eval(sol.t_nodes, sol.dense_coeffs, 0.3217, out)
    np.testing.assert_array_equal(out, sol(0.3217))


def test_zero_length_interval():
    sol = integrate(osc_rhs, 0.7, 0.7, Y0, OSC_ARGS)
    assert sol.success and sol.stats.n_steps == 0 and sol.stats.n_rhs == 0
    np.testing.assert_array_equal(sol.y_final, Y0)
    np.testing.assert_array_equal(sol(0.7), Y0)


def test_error_decreases_with_rtol():
    errs = []
    for rtol in (1e-6, 1e-8, 1e-10):
        sol = integrate(osc_rhs, 0.0, 1.0, Y0, OSC_ARGS, rtol=rtol, atol=rtol * 1e-2)
        assert sol.success
        errs.append(rel_err(sol.y_final, osc_exact(1.0)))
    errs = np.array(errs)
    assert np.all(np.diff(errs) < 0)
    # tolerance proportionality: 100x tighter rtol gives a >=20x smaller error
    assert np.all(errs[:-1] / errs[1:] > 20.0)
    # and the error is within a sane band around the requested tolerance
    assert np.all(errs / np.array([1e-6, 1e-8, 1e-10]) < 100.0)


@pytest.mark.parametrize("t0,t1", [(0.0, 8.0), (8.0, 0.0)])
def test_van_der_pol_vs_scipy(t0, t1):
    y0 = np.array([2.0, 0.0])
    mu = 1.5

    def f(t, y):
        return [y[1], mu * (1 - y[0] ** 2) * y[1] - y[0]]

    ref = solve_ivp(f, (t0, t1), y0, method="DOP853", rtol=1e-13, atol=1e-13)
    sol = integrate(vdp_rhs, t0, t1, y0, (mu,), rtol=1e-10, atol=1e-12)
    assert sol.success
    np.testing.assert_allclose(sol.y_final, ref.y[:, -1], rtol=0, atol=1e-7)
    ts = np.linspace(t0, t1, 101)[1:-1]
    ref_dense = solve_ivp(
        f, (t0, t1), y0, method="DOP853", rtol=1e-13, atol=1e-13, t_eval=ts
    )
    np.testing.assert_allclose(sol(ts), ref_dense.y.T, rtol=0, atol=1e-7)


@pytest.mark.parametrize(
    "problem", ["osc_backward", "osc_forward_loose", "vdp_forward"]
)
def test_same_work_as_scipy_dop853(problem):
    """Same controller as scipy: equal step counts and RHS evaluations (dense output on)."""
    if problem == "osc_backward":
        rhs, np_rhs, span, y0, args, rtol, atol = (
            osc_rhs, osc_np, (3.0, 0.0), Y0, OSC_ARGS, 1e-8, 1e-10
        )
    elif problem == "osc_forward_loose":
        rhs, np_rhs, span, y0, args, rtol, atol = (
            osc_rhs, osc_np, (0.0, 3.0), Y0, OSC_ARGS, 1e-4, 1e-7
        )
    else:
        mu = 3.0
        rhs, span, y0, args, rtol, atol = vdp_rhs, (0.0, 10.0), np.array([2.0, 0.0]), (mu,), 1e-7, 1e-9

        def np_rhs(t, y):
            return [y[1], mu * (1 - y[0] ** 2) * y[1] - y[0]]

    ref = solve_ivp(np_rhs, span, y0, method="DOP853", rtol=rtol, atol=atol, dense_output=True)
    sol = integrate(rhs, span[0], span[1], y0, args, rtol=rtol, atol=atol)
    assert sol.success and ref.success
    n_ref_steps = len(ref.t) - 1
    assert abs(sol.stats.n_steps - n_ref_steps) <= max(1, 0.02 * n_ref_steps)
    assert abs(sol.stats.n_rhs - ref.nfev) <= 0.02 * ref.nfev
    # accounting: 2 (f0 + initial-step probe) + 12 per attempt + 3 per accepted step
    attempts = sol.stats.n_steps + sol.stats.n_rejected
    assert sol.stats.n_rhs == 2 + 12 * attempts + 3 * sol.stats.n_steps


def test_blow_up_detected_without_nan():
    sol = integrate(lin_rhs, 0.0, 1.0, np.array([1.0, -2.0]), (50.0,), max_norm=1e6)
    assert sol.status == "blow_up" and not sol.success
    assert np.all(np.isfinite(sol.y_nodes))
    assert np.max(np.abs(sol.y_final)) > 1e6
    assert sol.t_final < 1.0
    # blow-up happens near t = ln(5e5)/50 (the -2 component crosses 1e6 first)
    assert abs(sol.t_final - np.log(5e5) / 50.0) < 0.05
    # the partial solution is still usable and accurate inside its span
    t = 0.5 * sol.t_final
    np.testing.assert_allclose(sol(t), [np.exp(50 * t), -2 * np.exp(50 * t)], rtol=1e-6)
    with pytest.raises(ValueError):
        sol(0.9)


def test_backward_integration_of_damped_decay_blows_up():
    # y' = -50 y is benign forward; integrating it backward from t=1 grows like e^{50}
    sol = integrate(lin_rhs, 1.0, 0.0, np.array([1.0]), (-50.0,), max_norm=1e8)
    assert sol.status == "blow_up"
    assert np.all(np.isfinite(sol.y_nodes))
    assert 0.5 < sol.t_final < 1.0


def test_max_steps():
    sol = integrate(osc_rhs, 0.0, 3.0, Y0, OSC_ARGS, max_steps=10)
    assert sol.status == "max_steps" and not sol.success
    assert sol.stats.n_steps + sol.stats.n_rejected == 10
    assert 0.0 < sol.t_final < 3.0
    assert len(sol.t_nodes) == sol.stats.n_steps + 1


def test_finite_time_singularity_reports_step_underflow():
    # y' = y^2, y(0) = 1 has y = 1/(1-t): the step size collapses at t = 1
    sol = integrate(square_rhs, 0.0, 2.0, np.array([1.0]), (), max_norm=np.inf)
    assert sol.status == "step_underflow"
    assert abs(sol.t_final - 1.0) < 1e-6
    assert "step" in sol.message.lower()


def test_nonfinite_initial_state():
    sol = integrate(lin_rhs, 0.0, 1.0, np.array([np.nan]), (1.0,))
    assert sol.status == "step_underflow"


@njit(cache=True)
def _zoh_loop(rhs, y0, w, u_seq, t0, dt, rtol, atol):
    """Compiled sample-and-hold loop over len(u_seq) periods (backward if dt < 0)."""
    n_per = u_seq.shape[0]
    y = y0.copy()
    u = np.zeros(w.shape[0])
    h = 0.0
    total_steps = 0
    total_rhs = 0
    worst = 0
    for k in range(n_per):
        for i in range(u.shape[0]):
            u[i] = u_seq[k, i]
        status, y, h, nr, ns = dop853_advance(
            rhs, t0 + k * dt, t0 + (k + 1) * dt, y, (w, u), rtol, atol, h
        )
        total_steps += ns
        total_rhs += nr
        if status > worst:
            worst = status
    return worst, y, total_steps, total_rhs


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_advance_repeated_equals_single_integrate(direction):
    n_per = 100
    dt = direction * 0.03
    t0 = 0.0 if direction > 0 else 3.0
    y0 = osc_exact(t0)
    u_seq = np.zeros((n_per, 4))
    status, y_end, steps, nrhs = _zoh_loop(osc_rhs, y0, OMEGA, u_seq, t0, dt, 1e-8, 1e-10)
    assert status == 0
    sol = integrate(osc_rhs, t0, t0 + n_per * dt, y0, OSC_ARGS, rtol=1e-8, atol=1e-10)
    t_end = t0 + n_per * dt
    assert rel_err(y_end, sol.y_final) < 3e-6
    assert rel_err(y_end, osc_exact(t_end)) < 3e-6
    # h_next reuse: the sampled run needs few extra steps, not a restart per period
    assert steps <= 1.3 * sol.stats.n_steps + n_per
    assert nrhs <= 12 * (1.3 * sol.stats.n_steps + 2 * n_per) + 2 * n_per


def test_advance_held_input_matches_exact_forced_response():
    # constant input u held over each period: q'' = -w^2 q + u has an exact solution
    n_per = 20
    rng = np.random.default_rng(0)
    u_seq = rng.normal(size=(n_per, 4)) * OMEGA**2 * 0.01
    dt = 0.05
    status, y_end, _, _ = _zoh_loop(osc_rhs, Y0, OMEGA, u_seq, 0.0, dt, 1e-10, 1e-12)
    assert status == 0
    y = Y0.copy()
    for k in range(n_per):
        qs = u_seq[k] / OMEGA**2  # static deflection
        shifted = y.copy()
        shifted[:4] -= qs
        y = osc_exact(dt, 0.0, shifted)
        y[:4] += qs
    np.testing.assert_allclose(y_end, y, rtol=0, atol=1e-7)


def test_advance_reuses_step_size():
    y = Y0.copy()
    st, y1, h1, nr1, ns1 = dop853_advance(osc_rhs, 0.0, 0.5, y, OSC_ARGS, 1e-8, 1e-10, 0.0)
    assert st == 0 and h1 > 0.0
    np.testing.assert_array_equal(y, Y0)  # input state is not modified
    # a tiny interval does not destroy the step-size estimate
    st, y2, h2, _, ns2 = dop853_advance(osc_rhs, 0.5, 0.5 + 1e-6, y1, OSC_ARGS, 1e-8, 1e-10, h1)
    assert st == 0 and ns2 == 1 and h2 >= h1
    # zero-length interval: no work, h passed through
    st, y3, h3, nr3, ns3 = dop853_advance(osc_rhs, 1.0, 1.0, y1, OSC_ARGS, 1e-8, 1e-10, h1)
    assert st == 0 and nr3 == 0 and ns3 == 0 and h3 == h1


@njit(cache=True)
def _solve_and_sample(rhs, y0, args, ts):
    status, t_nodes, y_nodes, dc, n_steps, n_rhs, n_rej = dop853_solve(
        rhs, 3.0, 0.0, y0, args, 1e-8, 1e-10, 200000, 1e8, 0.0
    )
    out = np.empty((ts.shape[0], y0.shape[0]))
    for j in range(ts.shape[0]):
        dense_eval(t_nodes, dc, ts[j], out[j])
    return status, out


def test_callable_from_nopython():
    ts = np.linspace(0.0, 3.0, 7)
    y0 = osc_exact(3.0)
    status, out = _solve_and_sample(osc_rhs, y0, OSC_ARGS, ts)
    assert status == 0
    assert rel_err(out, osc_exact(ts)) < 3e-6


@njit(cache=True)
def _hold_loops(rhs, y0, w, u_seq, t0, dt, rtol, atol, work):
    """The same sample-and-hold loop stepped by dop853_advance and by dop853_hold: both trajectories and work."""
    n_per = u_seq.shape[0]
    m = y0.shape[0]
    Ya = np.empty((n_per + 1, m))
    Yh = np.empty((n_per + 1, m))
    ya = y0.copy()
    yh = y0.copy()
    u = np.zeros(w.shape[0])
    ha = 0.0
    hh = 0.0
    counts = np.zeros(6, dtype=np.int64)  # steps, rhs, worst status: advance then hold
    Ya[0] = ya
    Yh[0] = yh
    for k in range(n_per):
        for i in range(u.shape[0]):
            u[i] = u_seq[k, i]
        sa, ya, ha, nra, nsa = dop853_advance(rhs, t0 + k * dt, t0 + (k + 1) * dt, ya, (w, u), rtol, atol, ha)
        sh, hh, nrh, nsh = dop853_hold(rhs, t0 + k * dt, t0 + (k + 1) * dt, yh, (w, u), rtol, atol, hh, work)
        counts[0] += nsa
        counts[1] += nra
        counts[2] = max(counts[2], sa)
        counts[3] += nsh
        counts[4] += nrh
        counts[5] = max(counts[5], sh)
        Ya[k + 1] = ya
        Yh[k + 1] = yh
    return Ya, Yh, counts


@pytest.mark.parametrize("dt, rtol", [(0.002, 1e-8), (0.05, 1e-10)])
def test_hold_takes_the_same_steps_as_advance_without_the_fsal_evaluation(dt, rtol):
    """dop853_hold is dop853_advance in place: identical states and steps, one RHS evaluation
    fewer per interval (the FSAL at the interval end); multi-step intervals keep their FSAL."""
    n_per = 60
    rng = np.random.default_rng(3)
    u_seq = rng.normal(size=(n_per, 4)) * OMEGA**2 * 0.01
    Ya, Yh, c = _hold_loops(osc_rhs, Y0, OMEGA, u_seq, 0.0, dt, rtol, rtol * 1e-2, hold_workspace(8))
    assert c[2] == 0 and c[5] == 0
    np.testing.assert_array_equal(Yh, Ya)
    assert c[3] == c[0]  # same accepted steps
    assert c[4] == c[1] - n_per  # no f(t_end, y_end) with the old input
    if dt == 0.05:
        assert c[0] > 2 * n_per  # several steps per interval: the in-interval FSAL path is exercised


def test_hold_reports_non_finite_state():
    y = np.array([np.nan])
    st, h, nr, ns = dop853_hold(square_rhs, 0.0, 1.0, y, (), 1e-8, 1e-10, 0.0, hold_workspace(1))
    assert st == 3 and ns == 0
    y = np.array([1.0])  # y' = y^2 blows up at t = 1
    st, h, nr, ns = dop853_hold(square_rhs, 0.0, 2.0, y, (), 1e-8, 1e-10, 0.0, hold_workspace(1))
    assert st in (1, 3) and np.isfinite(y[0]) and y[0] > 1e3


@njit(cache=True)
def osc_rhs_of(t, y, b, bundle, out):
    """osc_rhs for state b of a bundle (W (B, m), U (B, m)): the lockstep integrator's form."""
    W, U = bundle
    m = W.shape[1]
    for i in range(m):
        out[i] = y[m + i]
        out[m + i] = -W[b, i] * W[b, i] * y[i] + U[b, i]


@njit  # not cached: it passes osc_rhs_of to dop853_hold_many (a function argument, see numerics.ode)
def _many_against_one(Y0s, W, u_seqs, t0, dt, rtol, atol, live0):
    """dop853_hold_many on B oscillator banks against dop853_hold on each: (states many, states one, counters
    many, counters one), per period; a state not live at the start is never touched."""
    B, n = Y0s.shape
    n_per = u_seqs.shape[1]
    Ym = np.zeros((n_per + 1, B, n))
    Yo = np.zeros((n_per + 1, B, n))
    cm = np.zeros((B, 3), np.int64)  # rhs, steps, worst status
    co = np.zeros((B, 3), np.int64)
    ym = Y0s.copy()
    yo = Y0s.copy()
    U = np.zeros((B, W.shape[1]))
    H = np.zeros(B)
    ho = np.zeros(B)
    live = live0.copy()
    st = np.zeros(B, np.int64)
    nr = np.zeros(B, np.int64)
    nst = np.zeros(B, np.int64)
    work = hold_many_workspace(B, n)
    one = (np.empty((12, n)), np.empty(n), np.empty(n))  # hold_workspace(n)
    Ym[0] = ym
    Yo[0] = yo
    for k in range(n_per):
        for b in range(B):
            for i in range(W.shape[1]):
                U[b, i] = u_seqs[b, k, i]
        dop853_hold_many(osc_rhs_of, (W, U), t0 + k * dt, t0 + (k + 1) * dt, ym, rtol, atol, H, work, live, st,
                         nr, nst)
        for b in range(B):
            if not live0[b]:
                continue
            s1, ho[b], r1, n1 = dop853_hold(osc_rhs, t0 + k * dt, t0 + (k + 1) * dt, yo[b], (W[b], U[b].copy()),
                                            rtol, atol, ho[b], one)
            cm[b, 0] += nr[b]
            cm[b, 1] += nst[b]
            cm[b, 2] = max(cm[b, 2], st[b])
            co[b, 0] += r1
            co[b, 1] += n1
            co[b, 2] = max(co[b, 2], s1)
        Ym[k + 1] = ym
        Yo[k + 1] = yo
    return Ym, Yo, cm, co, H, ho


@pytest.mark.parametrize("dt, rtol", [(0.002, 1e-8), (0.05, 1e-10), (-0.03, 1e-9)])
def test_hold_many_is_hold_on_each_state_bit_for_bit(dt, rtol):
    """dop853_hold_many (the lockstep closed loops' integrator) on banks of oscillators with different
    frequencies: every state, step count, evaluation count and next step size equal dop853_hold's on that
    state alone, bit for bit -- with the first-step selection, rejections (stiff banks at the long period),
    several steps per interval, backward time and a state left out (``live`` False)."""
    rng = np.random.default_rng(11)
    B, n_per = 5, 40
    W = OMEGA[None, :] * rng.uniform(0.5, 3.0, size=(B, 1))
    u_seqs = rng.normal(size=(B, n_per, 4)) * W[:, None, :] ** 2 * 0.01
    Y0s = Y0[None, :] * rng.uniform(0.5, 1.5, size=(B, 1))
    live = np.array([True, True, False, True, True])
    t0 = 0.0 if dt > 0 else 2.0
    Ym, Yo, cm, co, H, ho = _many_against_one(Y0s, W, u_seqs, t0, dt, rtol, rtol * 1e-2, live)
    np.testing.assert_array_equal(Ym[:, live], Yo[:, live])
    np.testing.assert_array_equal(cm[live], co[live])
    np.testing.assert_array_equal(H[live], ho[live])
    np.testing.assert_array_equal(Ym[:, 2], np.repeat(Y0s[None, 2], n_per + 1, 0))  # untouched
    assert np.all(co[live, 2] == 0)
    if dt == 0.05:
        assert np.all(co[live, 1] > 2 * n_per)  # several steps per interval
        assert np.any(co[live, 0] > 11 * co[live, 1] + n_per)  # and rejected attempts among them


def test_hold_many_reports_each_states_failure():
    """A state that blows up (y' = y^2 past t = 1) stops with dop853_hold's status; its neighbour runs on."""
    Y = np.array([[1.0], [0.1]])
    H = np.zeros(2)
    st = np.zeros(2, np.int64)
    nr = np.zeros(2, np.int64)
    ns = np.zeros(2, np.int64)
    dop853_hold_many(square_rhs_of, (), 0.0, 2.0, Y, 1e-8, 1e-10, H, hold_many_workspace(2, 1),
                     np.ones(2, np.bool_), st, nr, ns)
    y1 = np.array([1.0])
    s1, _, _, _ = dop853_hold(square_rhs, 0.0, 2.0, y1, (), 1e-8, 1e-10, 0.0, hold_workspace(1))
    assert st[0] == s1 and st[0] in (1, 3) and Y[0, 0] == y1[0]
    assert st[1] == 0 and abs(Y[1, 0] - 0.1 / (1 - 0.2)) < 1e-8  # y = y0 / (1 - y0 t)
