"""Compiled kernels of the control layer: Eq. (10)-(11) pointwise and on grids, the backward recursion.

A kernel module (:mod:`flexopt.numerics.specialise`): written once against
the model's kernels, compiled once and cached on disk; for an arm with
straight-line terms :meth:`ArmModel.specialised` gives its copy for that
structure.  Nothing here closes over a structure: ``n`` is read from the
parameter vector, ``N`` and ``ne`` from the arrays.

``solve_elastic`` and ``torque_at`` are the pointwise forms of Eq. (11) and
Eq. (10); they are inlined into the grid loops, the recursion's right-hand
side and the pointwise feedforward.
"""

from __future__ import annotations

import numpy as np

from ..model.kernels import elastic_solve, terms_both, terms_elastic  # specialise
from ..numerics.jitcache import njit, static
from ..numerics.ode import dense_eval, dop853_solve
from ..trajectories.base import eval_ppoly

__all__ = ["joint_state", "solve_elastic", "torque_at", "accel_loop", "torque_loop", "elastic_rhs", "backward_solve",
           "feedforward_at", "rhs_scratch"]


@njit(inline="always")
def joint_state(th, dth, y, q, qd):
    """q = (Theta, Q), q' = (Theta', Q') from the joint motion and the elastic state y = (Q, Q')."""
    n = th.shape[0]
    ne = y.shape[0] // 2
    for j in range(n):
        q[j] = th[j]
        qd[j] = dth[j]
    for j in range(ne):
        q[n + j] = y[j]
        qd[n + j] = y[ne + j]


@njit(inline="always")
def solve_elastic(q, qd, ddth, Q, dQ, p, K_ee, D_ee, M, h, w, A, r, ddQ):
    """Eq. (11) solved for Q'' at (q, q') with Theta'' = ddth; False if M_ee is not SPD.

    ``M`` (N, N), ``h`` (N,), ``w`` (6, N), ``A`` (ne, ne), ``r`` (ne,): scratch.
    """
    N = q.shape[0]
    ne = Q.shape[0]
    n = N - ne
    terms_elastic(q, qd, p, M, h, w)
    for a in range(ne):
        acc = -h[n + a]
        for j in range(n):
            acc -= M[n + a, j] * ddth[j]
        for b in range(ne):
            acc -= K_ee[a, b] * Q[b] + D_ee[a, b] * dQ[b]
            A[a, b] = M[n + a, n + b]
        r[a] = acc
    return elastic_solve(A, r, ddQ)


@njit(inline="always")
def torque_at(q, qd, ddth, ddQ, p, M, h, w, out):
    """Eq. (10): out = M_rr Theta'' + M_re Q'' + h_r at (q, q')."""
    n = ddth.shape[0]
    ne = ddQ.shape[0]
    terms_both(q, qd, p, M, h, w)
    for a in range(n):
        acc = h[a]
        for j in range(n):
            acc += M[a, j] * ddth[j]
        for b in range(ne):
            acc += M[a, n + b] * ddQ[b]
        out[a] = acc


@njit(inline="always")
def _fill(q, qd, theta, dtheta, Q, dQ):
    n = theta.shape[0]
    for j in range(n):
        q[j] = theta[j]
        qd[j] = dtheta[j]
    for j in range(Q.shape[0]):
        q[n + j] = Q[j]
        qd[n + j] = dQ[j]


@njit
def accel_loop(theta, dtheta, ddtheta, Q, dQ, p, K_ee, D_ee, out):
    """Eq. (11): out[i] = Q''(t_i); returns False if M_ee is not positive definite somewhere."""
    n = theta.shape[1]
    ne = Q.shape[1]
    N = n + ne
    q = np.empty(N)
    qd = np.empty(N)
    M = np.empty((N, N))
    h = np.empty(N)
    w = np.empty((6, N))
    A = np.empty((ne, ne))
    r = np.empty(ne)
    ok = True
    for i in range(theta.shape[0]):
        _fill(q, qd, theta[i], dtheta[i], Q[i], dQ[i])
        if not solve_elastic(q, qd, ddtheta[i], Q[i], dQ[i], p, K_ee, D_ee, M, h, w, A, r, out[i]):
            ok = False
            for a in range(ne):
                out[i, a] = np.nan
    return ok


@njit
def torque_loop(theta, dtheta, ddtheta, Q, dQ, ddQ, p, out):
    """Eq. (10): out[i] = M_rr Theta'' + M_re Q'' + h_r at (Theta, Q, Theta', Q')(t_i)."""
    n = theta.shape[1]
    N = n + Q.shape[1]
    q = np.empty(N)
    qd = np.empty(N)
    M = np.empty((N, N))
    h = np.empty(N)
    w = np.empty((6, N))
    for i in range(theta.shape[0]):
        _fill(q, qd, theta[i], dtheta[i], Q[i], dQ[i])
        torque_at(q, qd, ddtheta[i], ddQ[i], p, M, h, w, out[i])


def rhs_scratch(n: int, ne: int) -> tuple:
    """Scratch arrays of :func:`elastic_rhs` (after the data in its ``args``)."""
    N = n + ne
    return (np.zeros(N), np.zeros(N), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((N, N)), np.zeros(N),
            np.zeros((6, N)), np.zeros((ne, ne)), np.zeros(ne), np.zeros(ne))


@njit
def elastic_rhs(t, y, args, out):
    """y = (Q, Q'); out = (Q', Q'') with Q'' from Eq. (11) along Theta_d(t).

    ``args = (x, c, p, K_ee, D_ee) + rhs_scratch(n, ne)``: the trajectory's
    breakpoints and coefficients, the parameter vector, the elastic stiffness
    and damping.
    """
    x, c, p, K_ee, D_ee, q, qd, th, dth, ddth, M, h, w, A, r, s = args
    ne = y.shape[0] // 2
    eval_ppoly(x, c, t, th, dth, ddth)
    joint_state(th, dth, y, q, qd)
    for j in range(ne):
        out[j] = y[ne + j]
    if not solve_elastic(q, qd, ddth, y[:ne], y[ne:], p, K_ee, D_ee, M, h, w, A, r, s):
        for a in range(ne):  # non-finite derivative: the integrator stops with its non-finite status
            out[ne + a] = np.nan
        return
    for a in range(ne):
        out[ne + a] = s[a]


_ELASTIC_RHS = static(elastic_rhs)


@njit
def backward_solve(t0, t1, y0, args, rtol, atol, max_steps, max_norm):
    """DOP853 on :func:`elastic_rhs` from t0 to t1 (< t0): ``numerics.ode.dop853_solve``'s tuple."""
    return dop853_solve(_ELASTIC_RHS, t0, t1, y0, args, rtol, atol, max_steps, max_norm, 0.0)


@njit
def feedforward_at(t, x, c, t_nodes, dense, t0, tf, Q_rest0, Q_restf, p, K_ee, D_ee, out):
    """Eq. (10) at one time from the dense recursion output; at rest outside [t0, tf]
    (Q = Q_rest0 before t0, Q_restf after tf: the static equilibria), False if M_ee is not SPD."""
    n = out.shape[0]
    ne = Q_rest0.shape[0]
    N = n + ne
    th = np.empty(n)
    dth = np.empty(n)
    ddth = np.empty(n)
    eval_ppoly(x, c, t, th, dth, ddth)
    y = np.zeros(2 * ne)
    ddQ = np.zeros(ne)
    q = np.empty(N)
    qd = np.empty(N)
    M = np.empty((N, N))
    h = np.empty(N)
    w = np.empty((6, N))
    inside = t >= t0 and t <= tf
    if inside:
        dense_eval(t_nodes, dense, t, y)
    else:
        rest = Q_rest0 if t < t0 else Q_restf
        for j in range(ne):
            y[j] = rest[j]
    joint_state(th, dth, y, q, qd)
    if inside:
        A = np.empty((ne, ne))
        r = np.empty(ne)
        if not solve_elastic(q, qd, ddth, y[:ne], y[ne:], p, K_ee, D_ee, M, h, w, A, r, ddQ):
            return False
    torque_at(q, qd, ddth, ddQ, p, M, h, w, out)
    return True
