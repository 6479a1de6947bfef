"""Backward recursion of the elastic dynamics along a prescribed joint motion (paper Eq. 11-12).

Given Theta_d(t) on [t0, tf], Eq. (11)

    (M_re^d)^T Theta_d'' + M_ee^d Q_d'' + h_ed + D_ee Q_d' + K_ee Q_d = 0

is integrated BACKWARD from the rest state Q_d(tf) = Q_eq(Theta_f), Q_d'(tf) = 0
(Eq. 12) to t0.  The result gives the desired elastic motion Q_d(t), whose
initial deviation from rest (Q_d(t0) - Q_eq(Theta_0), Q_d'(t0)) is the initial
elastic error |e|^2 of Sec. 4.2 (Fig. 3), and, through Eq. (10), the
feedforward torque.

The right-hand side (trajectory evaluation, the model's elastic rows, SPD
solve on M_ee) and the DOP853 loop around it are compiled once and cached on
disk (:mod:`flexopt.control.compiled`).

Gravity: the paper's arm moves in a horizontal plane, where the rest state of
Eq. (12) is Q = 0.  Under gravity the links sag: the rest state is the static
equilibrium ``Q_eq(Theta)`` (``K_ee Q + dV/dQ = 0``,
:meth:`~flexopt.model.dynamics.ArmModel.static_equilibrium`), computed at
Theta_0 and Theta_f.  The recursion ends there, the desired motion outside
[t0, tf] rests there, and the feedforward at rest is the gravity torque.

Damping (Remark 2): modal damping D_ee makes the backward problem
anti-damped.  Growth beyond ``max_norm`` (the integrator's blow-up status) or
beyond ``max_deflection_ratio`` link lengths of tip deflection is reported as
``status="diverged"``; nothing is raised and no NaN is returned.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..model.dynamics import ArmModel
from ..numerics import ode
from ..numerics.ode import OdeSolution, OdeStats
from ..trajectories.base import JointTrajectory
from . import compiled
from .defaults import RECURSION_MAX_STEPS
from .feedforward import elastic_acceleration, joint_torque

__all__ = ["DesiredMotion", "RecursionResult", "backward_recursion"]

#: dense-output samples per accepted step used for ``peak_deflection_ratio``
_SAMPLES_PER_STEP = 8

_ODE_MESSAGES = (
    "The solver successfully reached the end of the integration interval.",
    "Maximum number of step attempts exceeded.",
    "Solution blew up: max|y| exceeded max_norm.",
    "Step size underflow or non-finite values in the solution or right-hand side.",
)


def _integrate(kern, t0, t1, y0, args, rtol, atol, max_steps, max_norm) -> OdeSolution:
    """The compiled backward DOP853 solve (hot path of the planners), as an OdeSolution."""
    status, t_nodes, y_nodes, dense, n_steps, n_rhs, n_rej = kern.backward_solve(
        float(t0), float(t1), y0, args, float(rtol), float(atol), int(max_steps), float(max_norm))
    return OdeSolution(status=ode.STATUS_NAMES[status], message=_ODE_MESSAGES[status], t0=float(t0), t1=float(t1),
                       t_nodes=t_nodes, y_nodes=y_nodes, stats=OdeStats(int(n_steps), int(n_rhs), int(n_rej)),
                       dense_coeffs=dense)


def _rhs_args(model, trajectory: JointTrajectory) -> tuple:
    """Arrays handed to the compiled RHS: data, then scratch space (not re-entrant)."""
    n = model.n
    return (trajectory.breakpoints, trajectory.coefficients, model.params,
            np.ascontiguousarray(model.K[n:, n:]), np.ascontiguousarray(model.D[n:, n:])
            ) + compiled.rhs_scratch(n, model.ne)


@dataclass(frozen=True, eq=False)
class DesiredMotion:
    """The desired state and feedforward on a time grid (Eq. 9-11).

    For an array of times every field has one row per time: ``theta``,
    ``dtheta``, ``ddtheta``, ``u_ff`` of shape (len(t), n) and ``Q``, ``dQ``,
    ``ddQ`` of shape (len(t), ne).  For a scalar time the rows are dropped
    ((n,) and (ne,)), as in :class:`~flexopt.trajectories.TrajectorySample`.
    Outside [t0, tf] the motion is the rest state (Theta at its end value,
    Q at the static equilibrium Q_eq(Theta) (0 without gravity), Q' = Q'' = 0)
    and ``u_ff = h_r`` at rest (0 without gravity, the gravity torque with it).
    """

    t: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    Q: np.ndarray
    dQ: np.ndarray
    ddQ: np.ndarray
    u_ff: np.ndarray

    @property
    def state(self) -> np.ndarray:
        """The desired plant state x_d = (Theta, Q, Theta', Q'), shape (len(t), 2N) or (2N,)."""
        return np.concatenate([self.theta, self.Q, self.dtheta, self.dQ], axis=-1)


@dataclass(frozen=True, eq=False)
class RecursionResult:
    """Outcome of :func:`backward_recursion` (Eq. 11-12).

    Attributes
    ----------
    status : {"success", "diverged", "failed"}
        ``"diverged"``: the backward solution grew beyond ``max_norm`` (typically
        large modal damping, Remark 2).  ``"failed"``: step limit, step-size
        underflow, or M_ee not positive definite.
    message : str
        Human-readable explanation.
    trajectory : JointTrajectory
        The joint motion Theta_d(t) the recursion followed.
    t0, tf : float
        Motion interval.
    Q0, dQ0 : ndarray, shape (ne,)
        Q_d(t0), Q_d'(t0).  When the integration stopped early, the last state
        reached (at ``t_stop``); always finite.
    Q_rest0, Q_restf : ndarray, shape (ne,)
        The rest states Q_eq(Theta_0), Q_eq(Theta_f) (static equilibria under
        gravity; zero without).  The recursion starts from (Q_restf, 0).
    e2 : float
        |Q_d(t0) - Q_rest0|^2 + |Q_d'(t0)|^2 (the |e|^2 of Fig. 3): the initial
        elastic error against the state the plant starts from.
    t_stop : float
        Where the backward integration ended (``t0`` on success).
    solution : OdeSolution
        Dense solution of y = (Q_d, Q_d'), nodes running from tf down to t_stop.
    stats : OdeStats
        Steps, RHS evaluations, rejections.
    seconds : float
        Wall time of the call.
    peak_deflection_ratio : float
        max over t and links of |w_i(L_i, t)| / L_i along the desired motion
        (integrated part only when the recursion did not succeed).
    rtol, atol : float
        Tolerances used.
    """

    status: str
    message: str
    trajectory: JointTrajectory
    t0: float
    tf: float
    Q0: np.ndarray
    dQ0: np.ndarray
    e2: float
    t_stop: float
    solution: OdeSolution
    stats: OdeStats
    seconds: float
    peak_deflection_ratio: float
    rtol: float
    atol: float
    model: ArmModel = field(repr=False)
    Q_rest0: np.ndarray | None = None
    Q_restf: np.ndarray | None = None
    _ff_data: tuple | None = field(default=None, init=False, repr=False)

    def __repr__(self) -> str:
        return (f"RecursionResult(status={self.status!r}, t0={self.t0:g}, tf={self.tf:g}, e2={self.e2:.4g}, "
                f"t_stop={self.t_stop:g})")

    def __post_init__(self) -> None:
        ne = self.Q0.shape[0]
        for name in ("Q_rest0", "Q_restf"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.zeros(ne))

    @property
    def elastic_error(self) -> tuple[np.ndarray, np.ndarray]:
        """(Q_d(t0) - Q_rest0, Q_d'(t0)): the initial elastic error the joint feedback must absorb (Eq. 14)."""
        return self.Q0 - self.Q_rest0, self.dQ0

    @property
    def ok(self) -> bool:
        """True when the recursion reached t0."""
        return self.status == "success"

    @property
    def initial_state(self) -> np.ndarray:
        """x_d(t0) = (Theta_d(t0), Q_d(t0), Theta_d'(t0), Q_d'(t0)), shape (2N,)."""
        s = self.trajectory.evaluate(self.t0)
        return np.concatenate([s.theta, self.Q0, s.dtheta, self.dQ0])

    def elastic(self, t):
        """Q_d(t), Q_d'(t) from the dense output as one array (..., 2 ne); at rest outside [t0, tf]
        (Q_rest0 before t0, Q_restf after tf, zero velocity)."""
        self._require_ok()
        ne = self.model.ne
        t_arr = np.asarray(t, dtype=np.float64)
        flat = np.atleast_1d(t_arr).ravel()
        inside = (flat >= self.t0) & (flat <= self.tf)
        y = np.zeros((flat.size, 2 * ne))
        y[flat < self.t0, :ne] = self.Q_rest0
        y[flat > self.tf, :ne] = self.Q_restf
        if inside.any():
            y[inside] = self.solution(flat[inside])
        return y[0] if t_arr.ndim == 0 else y.reshape(t_arr.shape + (2 * self.model.ne,))

    def desired(self, t) -> DesiredMotion:
        """The desired motion and feedforward (Eq. 10) at the times ``t`` (scalar or 1-D).

        Raises
        ------
        ValueError
            If the recursion did not succeed (there is no desired motion on all of [t0, tf]).
        """
        self._require_ok()
        model = self.model
        t_arr = np.asarray(t, dtype=np.float64)
        if t_arr.ndim > 1:
            raise ValueError(f"t must be a scalar or 1-D, got shape {t_arr.shape}")
        tt = np.atleast_1d(t_arr)
        inside = (tt >= self.t0) & (tt <= self.tf)
        s = self.trajectory.evaluate(tt)
        th, dth, ddth = (np.ascontiguousarray(a) for a in (s.theta, s.dtheta, s.ddtheta))
        y = self.elastic(tt)
        Q = np.ascontiguousarray(y[:, :model.ne])
        dQ = np.ascontiguousarray(y[:, model.ne:])
        ddQ = np.zeros_like(Q)
        if inside.any():
            ddQ[inside] = elastic_acceleration(model, th[inside], dth[inside], ddth[inside], Q[inside], dQ[inside])
        u = joint_torque(model, th, dth, ddth, Q, dQ, ddQ)
        if t_arr.ndim == 0:
            return DesiredMotion(t_arr.copy(), th[0], dth[0], ddth[0], Q[0], dQ[0], ddQ[0], u[0])
        return DesiredMotion(tt.copy(), th, dth, ddth, Q, dQ, ddQ, u)

    def feedforward_at(self, t: float) -> np.ndarray:
        """u_ff(t) of Eq. (10) at one time, shape (n,): one compiled call, for ODE callbacks."""
        self._require_ok()
        model = self.model
        n = model.n
        data = self._ff_data
        if data is None:
            data = (model.specialised(compiled).feedforward_at, self.trajectory.breakpoints,
                    self.trajectory.coefficients, self.solution.t_nodes, self.solution.dense_coeffs,
                    np.ascontiguousarray(self.Q_rest0), np.ascontiguousarray(self.Q_restf), model.params,
                    np.ascontiguousarray(model.K[n:, n:]), np.ascontiguousarray(model.D[n:, n:]))
            object.__setattr__(self, "_ff_data", data)
        fn, x, c, tn, dc, r0, rf, p, K_ee, D_ee = data
        out = np.empty(n)
        if not fn(float(t), x, c, tn, dc, self.t0, self.tf, r0, rf, p, K_ee, D_ee, out):
            raise FloatingPointError(f"M_ee is not positive definite at t = {t}")
        return out

    def _require_ok(self) -> None:
        if not self.ok:
            raise ValueError(f"backward recursion status is {self.status!r}: {self.message}")


def _peak_deflection_ratio(model, sol: OdeSolution) -> float:
    """max_t max_i |w_i(L_i)| / L_i over the integrated span, sampled finely from the dense output."""
    if sol.dense_coeffs.shape[0] == 0:
        Q = sol.y_nodes[:, :model.ne]
    else:
        tn = sol.t_nodes
        frac = np.linspace(0.0, 1.0, _SAMPLES_PER_STEP + 1)[:-1]
        ts = (tn[:-1, None] + frac[None, :] * np.diff(tn)[:, None]).ravel()
        Q = np.vstack([sol(ts)[:, :model.ne], sol.y_nodes[-1:, :model.ne]])
    lengths = np.array([link.length for link in model.arm.links])
    r = np.abs(model.tip_deflection(Q)) / lengths
    r = r[np.isfinite(r)]
    return float(r.max()) if r.size else 0.0


def _classify(sol: OdeSolution, max_norm: float, damped: bool) -> tuple[str, str]:
    if sol.status == "success":
        return "success", "backward integration of Eq. (11) reached t0"
    where = f"stopped at t = {sol.t_final:.6g} s (from tf = {sol.t0:.6g} s towards t0 = {sol.t1:.6g} s)"
    if sol.status == "blow_up":
        cause = ("modal damping makes the backward elastic dynamics anti-damped (Remark 2); "
                 "lower the damping ratio or shorten/slow the motion" if damped else
                 "the elastic motion is too large for this joint trajectory")
        return "diverged", f"backward solution exceeded max|y| = {max_norm:g}, {where}: {cause}"
    if sol.status == "max_steps":
        return "failed", f"step limit reached, {where}; raise max_steps or loosen rtol/atol"
    return "failed", f"step-size underflow or non-finite values (M_ee not positive definite?), {where}"


def backward_recursion(model, trajectory: JointTrajectory, rtol: float = 1e-8, atol: float = 1e-10,
                       max_norm: float = 1e6, max_steps: int = RECURSION_MAX_STEPS,
                       max_deflection_ratio: float = 10.0) -> RecursionResult:
    """Eq. (11)-(12): integrate the elastic dynamics backward from rest at tf along Theta_d(t).

    Parameters
    ----------
    model : ArmModel
        The planning model (its modal damping enters Eq. 11, Remark 2).
    trajectory : JointTrajectory
        Desired joint motion Theta_d(t) on [t0, tf] (Eq. 9), with ``n`` joints.
    rtol, atol : float
        DOP853 tolerances on y = (Q_d, Q_d').
    max_norm : float
        Blow-up threshold on max|y|; exceeding it gives ``status="diverged"``.
    max_steps : int
        Step-attempt limit of the integrator.
    max_deflection_ratio : float
        Growth bound in physical units: a backward solution whose tip deflection
        exceeds this many link lengths (|w_i(L_i)| / L_i) is reported as
        ``"diverged"`` even if it stayed below ``max_norm``.  The default 10 is far
        beyond any small-deflection motion (undamped quintics on the Table-1 arm
        stay below 2 even at t_f = 0.5 s) and catches the anti-damped growth of
        Remark 2 early.

    Returns
    -------
    RecursionResult
        Never raises on integration trouble; see ``status`` and ``message``.
    """
    start = time.perf_counter()
    if not isinstance(trajectory, JointTrajectory):
        raise TypeError(f"trajectory must be a JointTrajectory, got {type(trajectory).__name__}")
    if trajectory.n != model.n:
        raise ValueError(f"trajectory has {trajectory.n} joints, model has {model.n}")
    if not (rtol > 0 and atol >= 0):
        raise ValueError(f"need rtol > 0 and atol >= 0, got rtol={rtol}, atol={atol}")
    if not (max_norm > 0 and max_steps >= 1):
        raise ValueError(f"need max_norm > 0 and max_steps >= 1, got {max_norm}, {max_steps}")
    if not max_deflection_ratio > 0:
        raise ValueError(f"max_deflection_ratio must be > 0, got {max_deflection_ratio!r}")
    ne = model.ne
    t0, tf = trajectory.t0, trajectory.tf
    Q_rest0, Q_restf = _rest_states(model, trajectory)
    y_end = np.zeros(2 * ne)
    y_end[:ne] = Q_restf
    sol = _integrate(model.specialised(compiled), tf, t0, y_end, _rhs_args(model, trajectory),
                     rtol=rtol, atol=atol, max_steps=max_steps, max_norm=max_norm)
    damped = bool(np.any(model.D != 0.0))
    status, message = _classify(sol, max_norm, damped)
    # the last finite node (the integrator stops at the first non-finite one)
    k = len(sol.t_nodes) - 1
    while k > 0 and not np.all(np.isfinite(sol.y_nodes[k])):
        k -= 1
    y_end = sol.y_nodes[k]
    Q0 = y_end[:ne].copy()
    dQ0 = y_end[ne:].copy()
    peak = _peak_deflection_ratio(model, sol)
    if status == "success" and peak > max_deflection_ratio:
        status = "diverged"
        message = (f"backward solution grew to a tip deflection of {peak:.3g} link lengths "
                   f"(bound max_deflection_ratio = {max_deflection_ratio:g})"
                   + (": modal damping makes the backward elastic dynamics anti-damped (Remark 2)" if damped else ""))
    e = Q0 - Q_rest0
    return RecursionResult(
        status=status, message=message, trajectory=trajectory, t0=t0, tf=tf,
        Q0=Q0, dQ0=dQ0, e2=float(e @ e + dQ0 @ dQ0), t_stop=float(sol.t_nodes[k]),
        solution=sol, stats=sol.stats, seconds=time.perf_counter() - start,
        peak_deflection_ratio=peak, rtol=float(rtol), atol=float(atol), model=model,
        Q_rest0=Q_rest0, Q_restf=Q_restf,
    )


def _rest_states(model, trajectory: JointTrajectory) -> tuple[np.ndarray, np.ndarray]:
    """Q_eq(Theta_d(t0)), Q_eq(Theta_d(tf)): the rest states of Eq. (12) (zero without gravity)."""
    if not model.gravity_on:
        z = np.zeros(model.ne)
        return z, z.copy()
    return (model.static_equilibrium(trajectory(trajectory.t0)),
            model.static_equilibrium(trajectory(trajectory.tf)))
