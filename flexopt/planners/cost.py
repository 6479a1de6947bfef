"""Costs of the optimal planning problem (paper Sec. 3.3, Eq. 14, and Sec. 4.2's J~).

* :func:`initial_elastic_cost` -- Eq. (14),
  ``J = 1/2 (Q_d(t0)^T K1 Q_d(t0) + Q_d'(t0)^T K2 Q_d'(t0))``.
* :func:`torque_cost` -- the torque penalty of Sec. 4.2,
  ``(1/t_f) int_0^tf sum_i (u_i / u_i,max)^2 dt`` with ``u = u_ff`` (Eq. 10)
  along the desired motion, so that ``J~ = J + torque_cost``.

Both planners (shooting and collocation) use :func:`elastic_weights` and
:func:`torque_scale` to read and check the weights, so they optimise the same
numbers.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "elastic_weights",
    "torque_scale",
    "initial_elastic_cost",
    "torque_quadrature",
    "torque_cost",
]


def elastic_weights(K, ne: int, name: str = "K") -> np.ndarray:
    """A symmetric positive definite (ne, ne) weight of Eq. (14) from None, a scalar, a diagonal or a matrix.

    ``None`` is the identity.  Raises ValueError for a wrong shape or a matrix
    that is not symmetric positive definite.
    """
    if K is None:
        return np.eye(ne)
    a = np.asarray(K, dtype=float)
    if a.ndim == 0:
        a = float(a) * np.eye(ne)
    elif a.ndim == 1:
        if a.size != ne:
            raise ValueError(f"{name} as a diagonal needs {ne} entries, got {a.size}")
        a = np.diag(a)
    if a.shape != (ne, ne):
        raise ValueError(f"{name} must be a scalar, a length-{ne} diagonal or a ({ne}, {ne}) matrix, "
                         f"got shape {a.shape}")
    if not np.all(np.isfinite(a)) or not np.allclose(a, a.T, rtol=1e-12, atol=0.0):
        raise ValueError(f"{name} must be finite and symmetric")
    try:
        np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be positive definite (Eq. 14)") from None
    return a


def torque_scale(u_max, n: int, torque_weight: float) -> np.ndarray | None:
    """Checked maximal torques u_i,max (n,) of Sec. 4.2, or None when the torque term is off.

    A positive ``torque_weight`` requires ``u_max`` (scalar or (n,) positive).
    """
    w = float(torque_weight)
    if not np.isfinite(w) or w < 0:
        raise ValueError(f"torque_weight must be a finite number >= 0, got {torque_weight!r}")
    if u_max is None:
        if w > 0:
            raise ValueError("torque_weight > 0 needs u_max (the maximal acceptable joint torques, N m)")
        return None
    u = (np.broadcast_to(np.asarray(u_max, dtype=float), (n,)).copy() if np.ndim(u_max) == 0
         else np.asarray(u_max, float))
    if u.shape != (n,) or not np.all(np.isfinite(u)) or not np.all(u > 0):
        raise ValueError(f"u_max must be a positive scalar or {n} positive torques, got {u_max!r}")
    return u


def initial_elastic_cost(Q0, dQ0, K1=None, K2=None) -> float:
    """Eq. (14): J = 1/2 (Q0^T K1 Q0 + Q0'^T K2 Q0'), identity weights by default."""
    Q0 = np.asarray(Q0, dtype=float).ravel()
    dQ0 = np.asarray(dQ0, dtype=float).ravel()
    if Q0.shape != dQ0.shape:
        raise ValueError(f"Q0 {Q0.shape} and dQ0 {dQ0.shape} must have the same length")
    ne = Q0.size
    W1 = elastic_weights(K1, ne, "K1")
    W2 = elastic_weights(K2, ne, "K2")
    return float(0.5 * (Q0 @ W1 @ Q0 + dQ0 @ W2 @ dQ0))


def torque_quadrature(t0: float, tf: float, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss-Legendre nodes and weights on [t0, tf] (4 nodes per panel), weights summing to tf - t0."""
    n_points = int(n_points)
    if n_points < 4:
        raise ValueError(f"n_points must be >= 4, got {n_points}")
    panels = n_points // 4
    x, w = np.polynomial.legendre.leggauss(4)
    edges = np.linspace(t0, tf, panels + 1)
    h = np.diff(edges)
    mid = 0.5 * (edges[:-1] + edges[1:])
    t = (mid[:, None] + 0.5 * h[:, None] * x[None, :]).ravel()
    wt = (0.5 * h[:, None] * w[None, :]).ravel()
    return t, wt


def torque_cost(model, trajectory, recursion, u_max, n_points: int = 400) -> float:
    """Sec. 4.2 torque penalty (1/t_f) int sum_i (u_i/u_i,max)^2 dt with u = u_ff (Eq. 10) of ``recursion``.

    ``recursion`` is the backward recursion (Eq. 11-12) along ``trajectory``; its
    ``desired(t).u_ff`` is integrated by composite Gauss-Legendre quadrature
    with ``n_points`` nodes (rounded down to a multiple of 4).
    """
    umax = torque_scale(u_max, model.n, 1.0)
    t, w = torque_quadrature(trajectory.t0, trajectory.tf, n_points)
    u = np.asarray(recursion.desired(t).u_ff, dtype=float)
    return float(np.sum(w[:, None] * (u / umax[None, :]) ** 2) / (trajectory.tf - trajectory.t0))
