"""Backward recursion of the elastic dynamics along a prescribed joint motion (paper Eq. 11-12).

Given Theta_d(t) on [t0, tf], Eq. (11)

    (M_re^d)^T Theta_d'' + M_ee^d Q_d'' + h_ed + D_ee Q_d' + K_ee Q_d = 0

is integrated BACKWARD from the rest state Q_d(tf) = Q_d'(tf) = 0 (Eq. 12) to
t0.  The result gives the desired elastic motion Q_d(t), whose initial value
(Q_d(t0), Q_d'(t0)) is the initial elastic error |e|^2 of Sec. 4.2 (Fig. 3),
and, through Eq. (10), the feedforward torque.

The right-hand side (trajectory evaluation, generated ``elastic_rows`` kernel,
Cholesky solve on M_ee) is compiled with numba once per arm structure and
handed to the compiled DOP853 integrator of :mod:`flexopt.numerics.ode`.

Gravity: the paper's arm moves in a horizontal plane.  With gravity on,
Q_d(tf) = 0 is not an elastic equilibrium (the links sag), so the "rest" of
Eq. (12) and the rest state used outside [t0, tf] (Q = 0) are only
approximately at rest; the recursion is still well defined.

Damping (Remark 2): modal damping D_ee makes the backward problem
anti-damped.  Growth beyond ``max_norm`` (the integrator's blow-up status) or
beyond ``max_deflection_ratio`` link lengths of tip deflection is reported as
``status="diverged"``; nothing is raised and no NaN is returned.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numba
import numpy as np

from ..numerics import ode
from ..numerics.ode import OdeSolution, OdeStats
from ..trajectories.base import JointTrajectory, eval_ppoly
from .feedforward import _loops, _torque, elastic_acceleration

__all__ = ["DesiredMotion", "RecursionResult", "backward_recursion"]

_LOCK = threading.Lock()
_RHS: dict[str, SimpleNamespace] = {}

#: dense-output samples per accepted step used for ``peak_deflection_ratio``
_SAMPLES_PER_STEP = 8


def _compile_rhs(ff: SimpleNamespace, n: int, ne: int) -> SimpleNamespace:
    """The Eq. (11) first-order right-hand side for one arm structure (``ff``: the feedforward kernels)."""
    N = n + ne
    solve_elastic = ff.solve_elastic
    torque_at = ff.torque_at

    @numba.njit
    def elastic_rhs(t, y, args, out):
        """y = (Q, Q'); out = (Q', Q'') with Q'' from Eq. (11) along Theta_d(t)."""
        x, c, p, K_ee, D_ee, q, qd, th, dth, ddth, M_e, h_e, A, r, s = args
        eval_ppoly(x, c, t, th, dth, ddth)
        for j in range(n):
            q[j] = th[j]
            qd[j] = dth[j]
        for j in range(ne):
            q[n + j] = y[j]
            qd[n + j] = y[ne + j]
            out[j] = y[ne + j]
        if not solve_elastic(q, qd, ddth, y[:ne], y[ne:], p, K_ee, D_ee, M_e, h_e, A, r, s):
            for a in range(ne):  # non-finite derivative: the integrator stops with its non-finite status
                out[ne + a] = np.nan
            return
        for a in range(ne):
            out[ne + a] = s[a]

    dense_eval = ode.dense_eval

    @numba.njit
    def feedforward_at(t, x, c, t_nodes, dense, t0, tf, p, K_ee, D_ee, out):
        """Eq. (10) at one time from the dense recursion output (rest outside [t0, tf])."""
        th = np.empty(n)
        dth = np.empty(n)
        ddth = np.empty(n)
        eval_ppoly(x, c, t, th, dth, ddth)
        y = np.zeros(2 * ne)
        ddQ = np.zeros(ne)
        q = np.empty(N)
        qd = np.empty(N)
        inside = t >= t0 and t <= tf
        if inside:
            dense_eval(t_nodes, dense, t, y)
        for j in range(n):
            q[j] = th[j]
            qd[j] = dth[j]
        for j in range(ne):
            q[n + j] = y[j]
            qd[n + j] = y[ne + j]
        if inside:
            M_e = np.empty((ne, N))
            h_e = np.empty(ne)
            A = np.empty((ne, ne))
            r = np.empty(ne)
            if not solve_elastic(q, qd, ddth, y[:ne], y[ne:], p, K_ee, D_ee, M_e, h_e, A, r, ddQ):
                return False
        torque_at(q, qd, ddth, ddQ, p, np.empty((N, N)), np.empty(N), out)
        return True

    return SimpleNamespace(elastic_rhs=elastic_rhs, feedforward_at=feedforward_at)


_ODE_MESSAGES = (
    "The solver successfully reached the end of the integration interval.",
    "Maximum number of step attempts exceeded.",
    "Solution blew up: max|y| exceeded max_norm.",
    "Step size underflow or non-finite values in the solution or right-hand side.",
)


def _integrate(rhs, t0, t1, y0, args, rtol, atol, max_steps, max_norm) -> OdeSolution:
    """As numerics.ode.integrate, without the wrapper's checks (hot path of the planners)."""
    status, t_nodes, y_nodes, dense, n_steps, n_rhs, n_rej = ode.dop853_solve(
        rhs, float(t0), float(t1), y0, args, float(rtol), float(atol), int(max_steps), float(max_norm), 0.0)
    return OdeSolution(status=ode.STATUS_NAMES[status], message=_ODE_MESSAGES[status], t0=float(t0), t1=float(t1),
                       t_nodes=t_nodes, y_nodes=y_nodes, stats=OdeStats(int(n_steps), int(n_rhs), int(n_rej)),
                       dense_coeffs=dense)


def _rhs_for(model) -> SimpleNamespace:
    kern = model.kernels
    with _LOCK:
        if kern.key not in _RHS:
            _RHS[kern.key] = _compile_rhs(_loops(model), model.n, model.ne)
        return _RHS[kern.key]


def _rhs_args(model, trajectory: JointTrajectory) -> tuple:
    """Arrays handed to the compiled RHS: data, then scratch space (not re-entrant)."""
    n, ne, N = model.n, model.ne, model.N
    return (
        trajectory.breakpoints, trajectory.coefficients, model.params,
        np.ascontiguousarray(model.K[n:, n:]), np.ascontiguousarray(model.D[n:, n:]),
        np.zeros(N), np.zeros(N), np.zeros(n), np.zeros(n), np.zeros(n),
        np.zeros((ne, N)), np.zeros(ne), np.zeros((ne, ne)), np.zeros(ne), np.zeros(ne),
    )


@dataclass(frozen=True, eq=False)
class DesiredMotion:
    """The desired state and feedforward on a time grid (Eq. 9-11).

    For an array of times every field has one row per time: ``theta``,
    ``dtheta``, ``ddtheta``, ``u_ff`` of shape (len(t), n) and ``Q``, ``dQ``,
    ``ddQ`` of shape (len(t), ne).  For a scalar time the rows are dropped
    ((n,) and (ne,)), as in :class:`~flexopt.trajectories.TrajectorySample`.
    Outside [t0, tf] the motion is the rest state (Theta at its end value,
    Q = Q' = Q'' = 0) and ``u_ff = h_r`` at rest (0 without gravity, the
    static torque with gravity).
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
    e2 : float
        |Q_d(t0)|^2 + |Q_d'(t0)|^2 (the |e|^2 of Fig. 3).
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
    model: object = field(repr=False)
    _ff_data: tuple | None = field(default=None, init=False, repr=False)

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
        """Q_d(t), Q_d'(t) from the dense output as one array (..., 2 ne); zero outside [t0, tf]."""
        self._require_ok()
        t_arr = np.asarray(t, dtype=np.float64)
        flat = np.atleast_1d(t_arr).ravel()
        inside = (flat >= self.t0) & (flat <= self.tf)
        y = np.zeros((flat.size, 2 * self.model.ne))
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
        u = _torque(model, th, dth, ddth, Q, dQ, ddQ)
        if t_arr.ndim == 0:
            return DesiredMotion(t_arr.copy(), th[0], dth[0], ddth[0], Q[0], dQ[0], ddQ[0], u[0])
        return DesiredMotion(tt.copy(), th, dth, ddth, Q, dQ, ddQ, u)

    def feedforward_at(self, t: float) -> np.ndarray:
        """u_ff(t) of Eq. (10) at one time, shape (n,): one compiled call, for ODE callbacks."""
        self._require_ok()
        model = self.model
        n = model.n
        if self._ff_data is None:
            object.__setattr__(self, "_ff_data", (
                _rhs_for(model).feedforward_at, self.trajectory.breakpoints, self.trajectory.coefficients,
                self.solution.t_nodes, self.solution.dense_coeffs, model.params,
                np.ascontiguousarray(model.K[n:, n:]), np.ascontiguousarray(model.D[n:, n:])))
        fn, x, c, tn, dc, p, K_ee, D_ee = self._ff_data
        out = np.empty(n)
        if not fn(float(t), x, c, tn, dc, self.t0, self.tf, p, K_ee, D_ee, out):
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
                       max_norm: float = 1e6, max_steps: int = 100_000,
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
    rhs = _rhs_for(model).elastic_rhs
    sol = _integrate(rhs, tf, t0, np.zeros(2 * ne), _rhs_args(model, trajectory),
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
    return RecursionResult(
        status=status, message=message, trajectory=trajectory, t0=t0, tf=tf,
        Q0=Q0, dQ0=dQ0, e2=float(Q0 @ Q0 + dQ0 @ dQ0), t_stop=float(sol.t_nodes[k]),
        solution=sol, stats=sol.stats, seconds=time.perf_counter() - start,
        peak_deflection_ratio=peak, rtol=float(rtol), atol=float(atol), model=model,
    )
