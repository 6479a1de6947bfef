"""Compiled kernels of the arm equations, one compilation for every arm structure.

:mod:`flexopt.model.recursive` is compiled by numba as it stands; the arm's
structure travels in the parameter vector (:mod:`flexopt.model.layout`), so
these functions are compiled once and cached on disk (``cache=True``, see
:mod:`flexopt.numerics.jitcache`), whatever the number of links and modes.
This is a kernel module (:mod:`flexopt.numerics.specialise`): for a small
structure :class:`~flexopt.model.dynamics.ArmModel` uses a copy bound to the
straight-line terms of :mod:`flexopt.model.unrolled`.

Kernels (``q``, ``qd``: (N,); ``p``: parameter vector; results written in ``out``):

``mass_matrix(q, p, out)``                 out[N, N] = M(q)
``bias(q, qd, p, out)``                    out[N] = h(q, q') (Coriolis, centrifugal, gravity)
``elastic_rows(q, qd, p, M_e, h_e)``       rows n: of M (ne x N) and of h (ne)
``gravity_potential(q, p)``                gravity potential energy (J)
``tip_positions(q, p, out)``               out[n, 2] tip positions in the base frame
``joint_friction(qd, p, out)``             out[n] friction torques (plant only)
``forward_dynamics(q, qd, u, p, K, D, out)``  q'' = M^-1 (W u - h - D q' - K q - W tau_f); False if M not SPD
``dynamics_jacobian(x, u, p, K, D, rel_step, A)``  rows N: of d(q', q'')/dx by central differences
``plant_rhs(t, y, (u, p, K, D), out)``     first-order plant x' = (q', q'')
``held_rhs(t, y, (u, p, K, D) + held_workspace(N), out)``  the same on a workspace (sample loops)
``held_rhs_of(t, y, b, bundle, out)``     held_rhs for plant b of a bundle of B plants' arrays
"""

from __future__ import annotations

import math

import numpy as np

from ..numerics.jitcache import njit
from .layout import LINK_COULOMB, LINK_COULOMB_VELOCITY, LINK_VISCOUS
from .terms import forward_kinematics
from .terms import elastic_solve, mass_solve, terms_both, terms_elastic  # specialise

#: identifies the compiled structure (``"generic"`` here; a per-structure copy carries its structure key)
key = "generic"

__all__ = ["mass_matrix", "bias", "elastic_rows", "gravity_potential", "tip_positions", "joint_friction",
           "terms_both", "terms_elastic", "mass_solve", "elastic_solve", "forward_dynamics", "dynamics_jacobian",
           "plant_rhs", "held_rhs", "held_workspace", "held_rhs_of"]


@njit
def mass_matrix(q, p, out):
    """out[:, :] = M(q) (Eq. 2)."""
    N = q.shape[0]
    w = np.empty((7, N))
    terms_both(q, q, p, out, w[6], w)
    return 0


@njit
def bias(q, qd, p, out):
    """out[:] = h(q, q') (Eq. 2): Coriolis, centrifugal and gravity."""
    N = q.shape[0]
    terms_both(q, qd, p, np.empty((N, N)), out, np.empty((6, N)))
    return 0


@njit
def elastic_rows(q, qd, p, M_e, h_e):
    """Rows n: of M and h (the elastic equations, Eq. 5 / 11)."""
    N = q.shape[0]
    n = N - M_e.shape[0]
    M = np.empty((N, N))
    w = np.empty((7, N))
    h = w[6]
    terms_elastic(q, qd, p, M, h, w)
    for a in range(N - n):
        h_e[a] = h[n + a]
        for b in range(N):
            M_e[a, b] = M[n + a, b]
    return 0


@njit
def gravity_potential(q, p):
    """Gravity potential energy (J)."""
    n = int(p[0])
    return forward_kinematics(q, p, np.empty((n, 2)))


@njit
def tip_positions(q, p, out):
    """out[i, :] = position of tip i in the base frame (m)."""
    forward_kinematics(q, p, out)
    return 0


@njit
def joint_friction(qd, p, out):
    """out[j] = b_j theta_j' + tau_c,j tanh(theta_j' / v_c,j): the friction torque opposing joint j."""
    n = int(p[0])
    for j in range(n):
        o = int(p[2 + n + j])
        out[j] = p[o + LINK_VISCOUS] * qd[j] + p[o + LINK_COULOMB] * math.tanh(qd[j] / p[o + LINK_COULOMB_VELOCITY])
    return 0


@njit(inline="always")
def _accelerations(q, qd, u, p, K, D, M, w, out):
    """q'' into ``out`` (M, w: (N, N) and (8, N) scratch); False if M is not positive definite."""
    N = q.shape[0]
    n = int(p[0])
    h = w[6]
    r = w[7]
    terms_both(q, qd, p, M, h, w)
    for i in range(N):
        s = -h[i]
        for j in range(N):
            s -= K[i, j] * q[j] + D[i, j] * qd[j]
        r[i] = s
    for j in range(n):
        o = int(p[2 + n + j])
        r[j] += u[j] - p[o + LINK_VISCOUS] * qd[j]
        c = p[o + LINK_COULOMB]
        if c != 0.0:
            r[j] -= c * math.tanh(qd[j] / p[o + LINK_COULOMB_VELOCITY])
    return mass_solve(M, r, out)


@njit
def forward_dynamics(q, qd, u, p, K, D, out):
    """q'' = M^-1 (W (u - tau_f) - h - D q' - K q); returns False if M is not positive definite."""
    N = q.shape[0]
    return _accelerations(q, qd, u, p, K, D, np.empty((N, N)), np.empty((8, N)), out)


@njit
def dynamics_jacobian(x, u, p, K, D, rel_step, A):
    """A[N + i, j] = d q''_i / d x_j at x = (q, q') by central differences, step rel_step max(1, |x_j|).

    Writes rows N: of A (2N, 2N) only; False if M is not positive definite at a perturbed point.
    """
    N = x.shape[0] // 2
    out_p = np.empty(N)
    out_m = np.empty(N)
    xp = np.empty(2 * N)
    xm = np.empty(2 * N)
    M = np.empty((N, N))
    w = np.empty((8, N))
    for j in range(2 * N):
        h = rel_step * max(1.0, abs(x[j]))
        for i in range(2 * N):
            xp[i] = x[i]
            xm[i] = x[i]
        xp[j] += h
        xm[j] -= h
        if not _accelerations(xp[:N], xp[N:], u, p, K, D, M, w, out_p):
            return False
        if not _accelerations(xm[:N], xm[N:], u, p, K, D, M, w, out_m):
            return False
        for i in range(N):
            A[N + i, j] = (out_p[i] - out_m[i]) / (2 * h)
    return True


@njit
def plant_rhs(t, y, args, out):
    """x' = (q', q'') of the plant for x = y = (q, q'), args = (u, p, K, D); NaN if M is not SPD."""
    u, p, K, D = args
    N = y.shape[0] // 2
    for i in range(N):
        out[i] = y[N + i]
    if not forward_dynamics(y[:N], y[N:], u, p, K, D, out[N:]):
        for i in range(N, 2 * N):
            out[i] = np.nan  # M not positive definite: let the integrator stop on non-finite values


def held_workspace(N: int) -> tuple:
    """Scratch of :func:`held_rhs` after (u, p, K, D): q, q' (N,), M (N, N), w (8, N)."""
    return (np.empty(N), np.empty(N), np.empty((N, N)), np.empty((8, N)))


@njit
def held_rhs(t, y, args, out):
    """:func:`plant_rhs` on a preallocated workspace (the sample loop's: no allocation per evaluation).

    ``args = (u, p, K, D) + held_workspace(N)``; the same arithmetic as
    :func:`forward_dynamics`, bit for bit.
    """
    u, p, K, D, q, qd, M, w = args
    _held(y, u, p, K, D, q, qd, M, w, out)


@njit(inline="always")
def _held(y, u, p, K, D, q, qd, M, w, out):
    """x' = (q', q'') into ``out`` from the state y on the workspace (q, qd, M, w); NaN if M is not SPD."""
    N = y.shape[0] // 2
    for i in range(N):
        q[i] = y[i]
        qd[i] = y[N + i]
        out[i] = y[N + i]
    if not _accelerations(q, qd, u, p, K, D, M, w, out[N:]):
        for i in range(N, 2 * N):
            out[i] = np.nan


@njit
def held_rhs_of(t, y, b, bundle, out):
    """:func:`held_rhs` for plant b of a bundle of B plants (the lockstep loop's):
    ``bundle = (U (B, n), P (B, len(p)), K (B, N, N), D (B, N, N)) + held_workspace(N)`` (one workspace for
    all: the plants are evaluated one after the other).  The same arithmetic, bit for bit."""
    u, p, K, D, q, qd, M, w = bundle
    _held(y, u[b], p[b], K[b], D[b], q, qd, M, w, out)
