"""Feedforward torque along a desired motion (paper Eq. 10) and Eq. (11) solved for Q''.

Both functions run a compiled loop over a time grid.  The loops call the
structure-specific generated kernels (``elastic_rows``, ``mass_matrix``,
``bias``) through closures compiled once per arm structure per process and
memoised by ``model.kernels.key``.
"""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numba
import numpy as np

from ..numerics.linalg import cholesky_solve

__all__ = ["elastic_acceleration", "feedforward", "rigid_computed_torque"]

_LOCK = threading.Lock()
_LOOPS: dict[str, SimpleNamespace] = {}


def _compile_loops(kern: SimpleNamespace, n: int, ne: int) -> SimpleNamespace:
    """Compiled Eq. (10)/(11) kernels and grid loops for one arm structure (closures over its kernels).

    ``solve_elastic`` and ``torque_at`` are the pointwise forms, inlined into the
    grid loops here and into the backward recursion's right-hand side.
    """
    N = n + ne
    elastic_rows = kern.elastic_rows
    mass_matrix = kern.mass_matrix
    bias = kern.bias

    @numba.njit(inline="always")
    def solve_elastic(q, qd, ddth, Q, dQ, p, K_ee, D_ee, M_e, h_e, A, r, ddQ):
        """Eq. (11) solved for Q'' at (q, q') with Theta'' = ddth; False if M_ee is not SPD."""
        elastic_rows(q, qd, p, M_e, h_e)
        for a in range(ne):
            acc = -h_e[a]
            for j in range(n):
                acc -= M_e[a, j] * ddth[j]
            for b in range(ne):
                acc -= K_ee[a, b] * Q[b] + D_ee[a, b] * dQ[b]
                A[a, b] = M_e[a, n + b]
            r[a] = acc
        return cholesky_solve(A, r, ddQ)

    @numba.njit(inline="always")
    def torque_at(q, qd, ddth, ddQ, p, M, h, out):
        """Eq. (10): out = M_rr Theta'' + M_re Q'' + h_r at (q, q')."""
        mass_matrix(q, p, M)
        bias(q, qd, p, h)
        for a in range(n):
            acc = h[a]
            for j in range(n):
                acc += M[a, j] * ddth[j]
            for b in range(ne):
                acc += M[a, n + b] * ddQ[b]
            out[a] = acc

    @numba.njit
    def _fill(q, qd, theta, dtheta, Q, dQ):
        for j in range(n):
            q[j] = theta[j]
            qd[j] = dtheta[j]
        for j in range(ne):
            q[n + j] = Q[j]
            qd[n + j] = dQ[j]

    @numba.njit
    def accel_loop(theta, dtheta, ddtheta, Q, dQ, p, K_ee, D_ee, out):
        """Eq. (11): out[i] = Q''(t_i); returns False if M_ee is not positive definite somewhere."""
        q = np.empty(N)
        qd = np.empty(N)
        M_e = np.empty((ne, N))
        h_e = np.empty(ne)
        A = np.empty((ne, ne))
        r = np.empty(ne)
        ok = True
        for i in range(theta.shape[0]):
            _fill(q, qd, theta[i], dtheta[i], Q[i], dQ[i])
            if not solve_elastic(q, qd, ddtheta[i], Q[i], dQ[i], p, K_ee, D_ee, M_e, h_e, A, r, out[i]):
                ok = False
                for a in range(ne):
                    out[i, a] = np.nan
        return ok

    @numba.njit
    def torque_loop(theta, dtheta, ddtheta, Q, dQ, ddQ, p, out):
        """Eq. (10): out[i] = M_rr Theta'' + M_re Q'' + h_r at (Theta, Q, Theta', Q')(t_i)."""
        q = np.empty(N)
        qd = np.empty(N)
        M = np.empty((N, N))
        h = np.empty(N)
        for i in range(theta.shape[0]):
            _fill(q, qd, theta[i], dtheta[i], Q[i], dQ[i])
            torque_at(q, qd, ddtheta[i], ddQ[i], p, M, h, out[i])

    return SimpleNamespace(accel_loop=accel_loop, torque_loop=torque_loop,
                           solve_elastic=solve_elastic, torque_at=torque_at)


def _loops(model) -> SimpleNamespace:
    kern = model.kernels
    with _LOCK:
        if kern.key not in _LOOPS:
            _LOOPS[kern.key] = _compile_loops(kern, model.n, model.ne)
        return _LOOPS[kern.key]


def _grid(a, cols: int, name: str) -> np.ndarray:
    arr = np.ascontiguousarray(np.atleast_2d(np.asarray(a, dtype=np.float64)))
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise ValueError(f"{name} must have shape (len(t), {cols}), got {np.shape(a)}")
    return arr


def elastic_acceleration(model, theta, dtheta, ddtheta, Q, dQ) -> np.ndarray:
    """Eq. (11) solved for Q'': ``M_ee Q'' = -(M_re^T Theta'' + h_e + D_ee Q' + K_ee Q)``.

    Parameters
    ----------
    model : ArmModel
        The arm (its modal damping ``D`` enters, Remark 2).
    theta, dtheta, ddtheta : array_like, shape (len(t), n)
        Joint positions, velocities and accelerations.
    Q, dQ : array_like, shape (len(t), ne)
        Elastic coordinates and velocities.

    Returns
    -------
    ndarray, shape (len(t), ne)
        Q'' at each row.

    Raises
    ------
    FloatingPointError
        If M_ee is not positive definite at some row.
    """
    n, ne = model.n, model.ne
    th, dth, ddth = (_grid(a, n, nm) for a, nm in ((theta, "theta"), (dtheta, "dtheta"), (ddtheta, "ddtheta")))
    Qa, dQa = _grid(Q, ne, "Q"), _grid(dQ, ne, "dQ")
    m = th.shape[0]
    if not all(a.shape[0] == m for a in (dth, ddth, Qa, dQa)):
        raise ValueError("theta, dtheta, ddtheta, Q and dQ must have the same number of rows")
    out = np.empty((m, ne))
    K_ee = np.ascontiguousarray(model.K[n:, n:])
    D_ee = np.ascontiguousarray(model.D[n:, n:])
    if not _loops(model).accel_loop(th, dth, ddth, Qa, dQa, model.params, K_ee, D_ee, out):
        raise FloatingPointError("M_ee is not positive definite along the given motion")
    return out


def _torque(model, th, dth, ddth, Q, dQ, ddQ) -> np.ndarray:
    out = np.empty((th.shape[0], model.n))
    _loops(model).torque_loop(th, dth, ddth, Q, dQ, ddQ, model.params, out)
    return out


def feedforward(model, trajectory, t, Q, dQ, ddQ=None) -> np.ndarray:
    """Eq. (10): ``u_ff = M_rr^d Theta_d'' + M_re^d Q_d'' + h_rd`` (K_rr = 0, no joint damping).

    Parameters
    ----------
    model : ArmModel
        The planning model.
    trajectory : JointTrajectory
        Theta_d(t) (Eq. 9), evaluated at ``t`` (rest outside [t0, tf]).
    t : array_like, shape (m,)
        Times.
    Q, dQ : array_like, shape (m, ne)
        Desired elastic coordinates and velocities Q_d, Q_d' at ``t``.
    ddQ : array_like, shape (m, ne), optional
        Q_d''; computed from Eq. (11) when omitted.

    Returns
    -------
    ndarray, shape (m, n)
        Joint torques.
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64)).ravel()
    if trajectory.n != model.n:
        raise ValueError(f"trajectory has {trajectory.n} joints, model has {model.n}")
    s = trajectory.evaluate(t)
    th, dth, ddth = (np.ascontiguousarray(a) for a in (s.theta, s.dtheta, s.ddtheta))
    Qa, dQa = _grid(Q, model.ne, "Q"), _grid(dQ, model.ne, "dQ")
    if Qa.shape[0] != t.size or dQa.shape[0] != t.size:
        raise ValueError(f"Q and dQ must have {t.size} rows (one per time)")
    if ddQ is None:
        ddQa = elastic_acceleration(model, th, dth, ddth, Qa, dQa)
    else:
        ddQa = _grid(ddQ, model.ne, "ddQ")
        if ddQa.shape[0] != t.size:
            raise ValueError(f"ddQ must have {t.size} rows (one per time)")
    return _torque(model, th, dth, ddth, Qa, dQa, ddQa)


def rigid_computed_torque(model, trajectory, t) -> np.ndarray:
    """Eq. (10) with Q_d = Q_d' = Q_d'' = 0: the rigid computed torque ``M_rr(Theta_d) Theta_d'' + h_r``.

    Returns
    -------
    ndarray, shape (len(t), n)
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64)).ravel()
    z = np.zeros((t.size, model.ne))
    return feedforward(model, trajectory, t, z, z, z)
