"""Feedforward torque along a desired motion (paper Eq. 10) and Eq. (11) solved for Q''.

Both functions run a compiled loop over a time grid (:mod:`flexopt.control.compiled`,
compiled once and cached; for an arm with straight-line terms, its copy for
that structure, :meth:`~flexopt.model.dynamics.ArmModel.specialised`).
"""

from __future__ import annotations

import numpy as np

from . import compiled

__all__ = ["elastic_acceleration", "feedforward", "joint_torque", "rigid_computed_torque"]


def _loops(model):
    """The compiled control kernels for this model (:mod:`flexopt.control.compiled`)."""
    return model.specialised(compiled)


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


def joint_torque(model, th, dth, ddth, Q, dQ, ddQ) -> np.ndarray:
    """Eq. (10) on sampled arrays: u = M_rr Theta'' + M_re Q'' + h_r at each row (m, n) of the given motion."""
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
    return joint_torque(model, th, dth, ddth, Qa, dQa, ddQa)


def rigid_computed_torque(model, trajectory, t) -> np.ndarray:
    """Eq. (10) with Q_d = Q_d' = Q_d'' = 0: the rigid computed torque ``M_rr(Theta_d) Theta_d'' + h_r``.

    Returns
    -------
    ndarray, shape (len(t), n)
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64)).ravel()
    z = np.zeros((t.size, model.ne))
    return feedforward(model, trajectory, t, z, z, z)
