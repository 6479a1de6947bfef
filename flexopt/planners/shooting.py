"""Optimal joint trajectories by shooting: the paper's formulation (Sec. 3.3, Eq. 14-16).

Each trial coefficient vector B of Eq. (15) is turned into a joint trajectory,
one backward recursion (Eq. 11-12) gives Q_d(t0), Q_d'(t0), and the cost is
Eq. (14) (plus, with ``torque_weight > 0``, Sec. 4.2's torque term, giving J~).
The minimiser only sees ``B -> J~(B)``.

Search coordinates
------------------
The powers s^7, s^8, ... of Eq. (15) are nearly collinear on [0, 1], so the
raw B is a badly scaled search space.  The optimisers work on ``beta`` with
``B[k] = beta[k] @ C`` where the rows of ``C`` combine the basis functions
psi_j of :meth:`PolynomialFamily.null_basis` into functions that are
orthonormal for int_0^1 phi_i''(s) phi_j''(s) ds (the joint acceleration
drives Eq. 11).  It is a linear change of variables: the optimum and J are
those of B.  ``initial_step`` (default 0.1) is the Nelder-Mead simplex edge in
units of the quintic's RMS normalised acceleration |Theta_f - Theta_0| sqrt(120/7).

Methods
-------
``"nelder-mead"`` (the paper's, adaptive simplex of Gao & Han, derivative
free); ``"l-bfgs-b"`` and ``"slsqp"`` (finite-difference gradients, ``n_free + 1``
recursions each); ``"least-squares"`` (beyond the paper: J~ is half a sum of
squares -- the weighted initial elastic state and the quadrature samples of
the torque term -- so a Gauss-Newton trust region with a finite-difference
Jacobian, :func:`scipy.optimize.least_squares`, applies); ``"gauss-newton"``
(minimum-norm Gauss-Newton steps from the start, run to convergence: on the
manifold of J = 0 plans it lands near the one closest to the quintic, a plan
that does not depend on the machine's arithmetic; the robust planner starts
from it).

Constraint penalties
--------------------
With ``constraints`` (:class:`~flexopt.planners.constraints.PathConstraints`)
the minimised cost is J~ + P with the exterior penalty

    P = penalty_weight * (1/T) int sum_{kinds, i} v_i(t)^2 dt,

v the relative violation of :func:`~flexopt.planners.constraints.constraint_violations`
(0 inside the limits), sampled on ``n_penalty_points`` uniform times
(trapezoid rule).  P is a sum of squares too, so least squares still
applies.  The penalty is soft: the returned plan carries the fine-grid
check (``PlanResult.constraints``) that says whether the limits hold.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
from ..numerics.values import short_numbers
import scipy.optimize as so

from ..control.recursion import backward_recursion
from ..trajectories import JointTrajectory, PolynomialFamily
from .constraints import ConstraintReport, PathConstraints, check_constraints, constraint_violations
from .options import METHODS
from .result import PlannerResult
from .cost import elastic_weights, initial_elastic_cost, torque_quadrature, torque_scale

__all__ = ["METHODS", "GN_RTOL", "GN_ATOL", "IterationInfo", "PlanResult", "OptimalPlanProblem", "plan_optimal",
           "compare_m", "search_basis"]


GN_RTOL, GN_ATOL = 1e-11, 1e-13
"""Recursion tolerances for a minimum-norm Gauss-Newton plan that does not depend on the machine: at them its
plan is known to ~1e-4 of the acceleration scale (at the default 1e-8 the noise floor moved it by ~1e-2)."""
GN_DIFF_STEP = 1e-6
"""Forward-difference step of the least-squares Jacobian, in units of accel_scale."""
GN_CENTRAL_STEP = 1e-4
"""Central-difference step of the Gauss-Newton Jacobian, in units of accel_scale."""
GN_XTOL = 1e-6
"""Gauss-Newton converges when a full step is below this many accel_scale ..."""
GN_NOISE_XTOL = 1e-3
"""... or below this many and no longer shrinking (the noise floor of the recursion's tolerance)."""


@dataclass(frozen=True)
class IterationInfo:
    """Passed to ``on_iteration`` after every optimiser iteration."""

    iteration: int
    B: np.ndarray
    J_tilde: float
    n_recursions: int
    seconds: float


@dataclass(frozen=True)
class PlanResult(PlannerResult):
    """Optimal Eq. (15) trajectory by shooting (the :class:`~flexopt.planners.result.PlannerResult` contract).

    ``J`` is Eq. (14) at the optimum, ``J_tilde`` = J + torque_weight x the
    Sec. 4.2 term (= J without a torque term); ``J_quintic``/``J_tilde_quintic``
    are the same costs for the quintic (B = 0).  ``status``: "converged"
    (the optimiser's own test), "target_reached" (J~ <= target),
    "max_iterations", or "failed".  ``history`` is (n_recursions, best J~) after
    every recursion.  With constraints, ``penalty`` is P of the module
    docstring at the optimum (the minimised cost is J~ + P) and
    ``constraints`` the fine-grid check of the returned trajectory.
    """

    B: np.ndarray
    J_quintic: float
    J_tilde_quintic: float
    recursion: object
    n_recursions: int
    method: str
    m: int
    torque_term: float
    history: np.ndarray = field(repr=False)
    penalty: float = 0.0
    constraints: ConstraintReport | None = None
    penalty_weight: float = 0.0

    @property
    def x(self) -> np.ndarray:
        """B flattened row-major (scipy's name for the solution)."""
        return self.B.ravel()

    @property
    def fun(self) -> float:
        """The minimised cost J~ (scipy's name)."""
        return self.J_tilde

    @property
    def ratio(self) -> float:
        """J / J_quintic."""
        return self.J / self.J_quintic if self.J_quintic > 0 else float("nan")


def search_basis(family: PolynomialFamily) -> np.ndarray:
    """C (m, m) with B[k] = beta[k] @ C: the Eq. (15) functions of the rows of C are orthonormal
    for int_0^1 phi_i''(s) phi_j''(s) ds (a linear change of the free coefficients)."""
    null = family.null_basis()  # (m, 7+m) power coefficients of psi_j
    P = null.shape[1]
    p = np.arange(P)
    d2 = null[:, 2:] * (p[2:] * (p[2:] - 1))[None, :]  # coefficients of s^(p-2) in psi_j''
    k = np.arange(P - 2)
    G = d2 @ (1.0 / (k[:, None] + k[None, :] + 1.0)) @ d2.T  # Gram matrix, int s^(a+b) ds = 1/(a+b+1)
    return np.linalg.inv(np.linalg.cholesky(G))  # phi = L^-1 psi


class _TargetReached(Exception):
    pass


class OptimalPlanProblem:
    """Eq. (16): min over B of J~(B) = J (Eq. 14) [+ torque_weight x Sec. 4.2 torque term].

    Parameters
    ----------
    model : ArmModel
        Planning model (Eq. 2-5).
    theta0, thetaf : array_like (n,)
        Rest positions (Eq. 6).
    tf : float
        Motion time, t0 = 0.
    m : int
        Free coefficients b_1..b_m per joint (Eq. 15, a_6 = 0 resolution).
    K1, K2 : None, scalar, (ne,) or (ne, ne)
        Eq. (14) weights; identity by default.
    torque_weight : float
        Weight of (1/tf) int sum (u_i/u_i,max)^2 dt (0: off).
    u_max : None, scalar or (n,)
        Maximal torques (needed when torque_weight > 0).
    rtol, atol : float
        Backward recursion tolerances (atol default rtol * 1e-2).
    n_torque_points : int
        Gauss-Legendre nodes of the torque quadrature.
    constraints : PathConstraints or None
        Path constraints, enforced by the exterior penalty of the module docstring.
    penalty_weight : float
        Weight of that penalty (> 0).
    n_penalty_points : int
        Uniform sample times of the penalty (>= 3).
    """

    def __repr__(self) -> str:
        f = self.family
        return (f"{type(self).__name__}(arm={self.model.arm.name!r}, theta0={short_numbers(f.theta0)}, "
                f"thetaf={short_numbers(f.thetaf)}, tf={f.tf:g}, m={f.m}, torque_weight={self.torque_weight:g})")

    def __init__(self, model, theta0, thetaf, tf: float, m: int, K1=None, K2=None,
                 torque_weight: float = 0.0, u_max=None, rtol: float = 1e-8, atol: float | None = None,
                 n_torque_points: int = 200, constraints: PathConstraints | None = None,
                 penalty_weight: float = 1e3, n_penalty_points: int = 201):
        self.model = model
        self.family = PolynomialFamily(theta0, thetaf, tf, m)
        if self.family.n != model.n:
            raise ValueError(f"theta0 has {self.family.n} joints, the arm has {model.n}")
        if self.family.m < 1:
            raise ValueError("m must be >= 1")
        if not (rtol > 0):
            raise ValueError(f"rtol must be > 0, got {rtol}")
        self.K1 = elastic_weights(K1, model.ne, "K1")
        self.K2 = elastic_weights(K2, model.ne, "K2")
        self.L1 = np.linalg.cholesky(self.K1)
        self.L2 = np.linalg.cholesky(self.K2)
        self.torque_weight = float(torque_weight)
        self.u_max = torque_scale(u_max, model.n, self.torque_weight)
        self.rtol = float(rtol)
        self.atol = float(rtol * 1e-2 if atol is None else atol)
        self._tq_t, w = torque_quadrature(self.family.t0, self.family.tf, n_torque_points)
        self._tq_w = w / self.family.T
        self.constraints = constraints if constraints is not None and constraints.kinds else None
        if not (np.isfinite(penalty_weight) and penalty_weight > 0):
            raise ValueError(f"penalty_weight must be > 0, got {penalty_weight!r}")
        if int(n_penalty_points) < 3:
            raise ValueError(f"n_penalty_points must be >= 3, got {n_penalty_points!r}")
        self.penalty_weight = float(penalty_weight)
        self._pen_t = np.linspace(self.family.t0, self.family.tf, int(n_penalty_points))
        pw = np.full(self._pen_t.size, 1.0 / (self._pen_t.size - 1))
        pw[[0, -1]] *= 0.5
        self._pen_w = pw  # trapezoid weights of (1/T) int dt
        if self.constraints is not None:
            self.constraints.bounds(model)  # shape errors now, not inside the optimiser
        self.C = self._search_basis()
        self.n_recursions = 0
        q = self.evaluate(np.zeros((self.family.n, self.family.m)))
        self.quintic = q
        self.penalty = 1e6 * max(1.0, q.J_tilde if np.isfinite(q.J_tilde) else 1.0)

    # -- evaluation ---------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """Shape (n, m) of B."""
        return (self.family.n, self.family.m)

    def trajectory(self, B) -> JointTrajectory:
        """Eq. (15) trajectory of B."""
        return self.family.trajectory(np.asarray(B, float).reshape(self.shape))

    def recursion(self, B):
        """One backward recursion (Eq. 11-12) along the trajectory of B (counted in ``n_recursions``)."""
        self.n_recursions += 1
        return backward_recursion(self.model, self.trajectory(B), rtol=self.rtol, atol=self.atol)

    def _torque_samples(self, rec) -> np.ndarray:
        u = np.asarray(rec.desired(self._tq_t).u_ff, float)
        return u / self.u_max[None, :]

    def residuals(self, B) -> np.ndarray:
        """r(B) with J~ = 1/2 |r|^2: (L1^T (Q0 - Q_rest0), L2^T Q0', sqrt(2 w omega_k) u(t_k)/u_max).

        Large but finite on failure.
        """
        rec = self.recursion(B)
        return self._residuals(rec)

    def _penalty_samples(self, rec) -> np.ndarray:
        """sqrt(2 w_P w_k) v(t_k) for every kind, joint and sample (P = 1/2 |.|^2); empty without constraints."""
        if self.constraints is None:
            return np.zeros(0)
        v = constraint_violations(self.model, rec.desired(self._pen_t), self.constraints)
        s = np.sqrt(2 * self.penalty_weight * self._pen_w)[:, None]
        return np.concatenate([(s * a).ravel() for a in v.values()])

    def _n_penalty(self) -> int:
        return 0 if self.constraints is None else self._pen_t.size * self.model.n * len(self.constraints.kinds)

    def _residuals(self, rec) -> np.ndarray:
        n_tq = self._tq_t.size * self.model.n if self.torque_weight > 0 else 0
        size = 2 * self.model.ne + n_tq + self._n_penalty()
        if not rec.ok:
            return np.full(size, np.sqrt(2 * self.penalty / size))
        eQ, edQ = rec.elastic_error
        r = [self.L1.T @ eQ, self.L2.T @ edQ]
        if n_tq:
            v = self._torque_samples(rec) * np.sqrt(2 * self.torque_weight * self._tq_w)[:, None]
            r.append(v.ravel())
        r.append(self._penalty_samples(rec))
        return np.concatenate(r)

    def evaluate(self, B) -> "_Evaluation":
        """J, the torque term and J~ of B with their recursion (failed recursion: J~ = penalty)."""
        rec = self.recursion(B)
        if not rec.ok:
            return _Evaluation(float("inf"), float("inf"), float("inf"), rec, float("inf"))
        J = initial_elastic_cost(*rec.elastic_error, self.K1, self.K2)
        tt = 0.0
        if self.torque_weight > 0:
            tt = float(np.sum(self._tq_w[:, None] * self._torque_samples(rec) ** 2))
        p = self._penalty_samples(rec)
        return _Evaluation(J, tt, J + self.torque_weight * tt, rec, 0.5 * float(p @ p))

    def cost(self, B) -> float:
        """J~(B) + P(B) by one backward recursion; a failed or diverged recursion gives a large finite penalty."""
        e = self.evaluate(B)
        v = e.J_tilde + e.penalty
        return v if np.isfinite(v) else self.penalty

    # -- search coordinates -------------------------------------------------
    def _search_basis(self) -> np.ndarray:
        return search_basis(self.family)

    def to_B(self, beta) -> np.ndarray:
        """B (n, m) from the search coordinates beta (flat or (n, m)): B[k] = beta[k] @ C."""
        return np.asarray(beta, float).reshape(self.shape) @ self.C

    def to_beta(self, B) -> np.ndarray:
        """Search coordinates beta (n, m) of B (inverse of :meth:`to_B`)."""
        return np.linalg.solve(self.C.T, np.asarray(B, float).reshape(self.shape).T).T

    @property
    def accel_scale(self) -> float:
        """RMS normalised acceleration of the quintic per joint, max over joints."""
        D = np.abs(self.family.thetaf - self.family.theta0)
        return float(max(D.max(), 1e-3) * np.sqrt(120.0 / 7.0))

    # -- solve ----------------------------------------------------------------
    def solve(self, method: str = "nelder-mead", B0=None, maxiter: int | None = None,
              fatol: float | None = None, xatol: float = 1e-10, target: float | None = None,
              initial_step: float = 0.1, on_iteration: Callable[[IterationInfo], None] | None = None,
              restarts: int = 0, penalty_rounds: int = 2) -> PlanResult:
        """Minimise J~ (+ P) from B0 (default: the quintic, B = 0) with ``method`` (see :data:`METHODS`).

        ``target``: stop as soon as J~ (+ P) <= target.  ``fatol``: Nelder-Mead
        function tolerance (default 1e-9 x J~ of the quintic).  ``restarts``:
        Nelder-Mead restarts from the best vertex with a fresh simplex, a
        classical cure of simplex collapse (Lagarias et al. 1998).
        ``penalty_rounds``: with constraints, while the fine-grid check fails,
        the penalty weight is multiplied by 10 and the search restarts from
        the last optimum, at most this many times (a quadratic penalty leaves
        a violation that shrinks with its weight); ``PlanResult.penalty_weight``
        is the weight of the returned plan.
        """
        w0 = self.penalty_weight
        try:
            res = self._solve_once(method, B0, maxiter, fatol, xatol, target, initial_step, on_iteration, restarts)
            rounds = 0
            while (self.constraints is not None and res.constraints is not None and not res.constraints.satisfied
                   and res.recursion.ok and rounds < int(penalty_rounds)):
                self.penalty_weight *= 10.0
                rounds += 1
                nxt = self._solve_once(method, res.B, maxiter, fatol, xatol, target, initial_step, on_iteration,
                                       restarts)
                res = replace(nxt, seconds=res.seconds + nxt.seconds, n_recursions=res.n_recursions + nxt.n_recursions,
                              iterations=res.iterations + nxt.iterations)
            return replace(res, penalty_weight=self.penalty_weight if self.constraints is not None else 0.0)
        finally:
            self.penalty_weight = w0

    def _solve_once(self, method, B0, maxiter, fatol, xatol, target, initial_step, on_iteration,
                    restarts) -> PlanResult:
        method = str(method).lower()
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if not (initial_step > 0):
            raise ValueError(f"initial_step must be > 0, got {initial_step}")
        if maxiter is not None and int(maxiter) < 1:
            raise ValueError(f"maxiter must be >= 1, got {maxiter}")
        if int(restarts) < 0:
            raise ValueError(f"restarts must be >= 0, got {restarts}")
        B0 = np.zeros(self.shape) if B0 is None else np.asarray(B0, float).reshape(self.shape)
        start = time.perf_counter()
        n0 = self.n_recursions
        state = _State(best_x=self.to_beta(B0).ravel(), target=target)
        fatol = 1e-9 * self.quintic.J_tilde if fatol is None else float(fatol)

        def f(x):
            v = self.cost(self.to_B(x))
            state.record(x, v, self.n_recursions - n0)
            if target is not None and v <= target:
                raise _TargetReached
            return v

        last: dict = {}

        def res(x):
            r = self.residuals(self.to_B(x))
            last["x"], last["r"] = np.array(x, float), r
            v = 0.5 * float(r @ r)
            state.record(x, v, self.n_recursions - n0)
            if target is not None and v <= target:
                raise _TargetReached
            return r

        history: list[float] = []

        def callback(*args, **kw):
            state.iterations += 1
            history.append(state.best_f)
            if on_iteration is not None:
                on_iteration(IterationInfo(state.iterations, self.to_B(state.best_x), state.best_f,
                                           self.n_recursions - n0, time.perf_counter() - start))

        x0 = state.best_x.copy()
        status, message = "failed", ""
        try:
            if method == "nelder-mead":
                status, message = self._nelder_mead(f, x0, maxiter, fatol, xatol, initial_step, callback,
                                                    restarts, state)
            elif method == "gauss-newton":
                status, message = self._gauss_newton(res, x0, maxiter, callback)
            elif method == "least-squares":
                fd = _forward_jacobian(res, GN_DIFF_STEP * self.accel_scale, last)

                def jac(x):  # one Jacobian per trust-region iteration
                    callback()
                    return fd(x)

                r = so.least_squares(res, x0, jac=jac, method="trf", x_scale=self.accel_scale, xtol=1e-12,
                                     ftol=1e-15, gtol=1e-15, max_nfev=None if maxiter is None else int(maxiter))
                status = "converged" if r.status > 0 else "max_iterations"
                message = str(r.message)
            else:
                opts = {"maxiter": int(maxiter or 1000)}
                if method == "l-bfgs-b":
                    opts.update(ftol=1e-15, gtol=1e-14, eps=1e-6 * self.accel_scale)
                else:
                    opts.update(ftol=1e-14 * self.quintic.J_tilde, eps=1e-6 * self.accel_scale)
                r = so.minimize(f, x0, method=method, options=opts, callback=callback)
                status = "converged" if r.success else ("max_iterations" if r.nit >= opts["maxiter"] else "failed")
                message = str(r.message)
                if status == "failed" and _stalled_at_noise(method, r, history):
                    status = "converged"
                    message += " (line search stalled at the recursion's accuracy: converged)"
        except _TargetReached:
            status, message = "target_reached", f"J~ <= target {target:g}"
        return self._result(state, method, status, message, time.perf_counter() - start, self.n_recursions - n0)

    def _gauss_newton(self, res, x0, maxiter, callback):
        """Minimum-norm Gauss-Newton from x0: the plan of least |beta - beta_0| among those of least J~.

        Each step solves the linearised problem r(x) + J (x' - x) = 0 for the x' closest to x0,
        x' = x0 + J^+ (J (x - x0) - r(x)), with a fresh central-difference J (step
        :data:`GN_CENTRAL_STEP` x accel_scale).  Its fixed points are the KKT points of
        min |x - x0|^2 s.t. J~ stationary: with more coefficients than residuals (m n > 2 n_e, no
        torque term) the J = 0 set is a manifold, and the answer is its point closest to the start (to
        the quintic by default) -- unique, a smooth function of the data, so the plan does not depend
        on the last bits of the arithmetic (a trust-region search stopped at a target lands anywhere on
        the manifold).  Converged when a step is below :data:`GN_XTOL` x accel_scale, or below
        :data:`GN_NOISE_XTOL` x accel_scale and no longer shrinking (quadratic convergence has reached the
        noise floor of the recursion's tolerance: the plan is then known to that step); ``maxiter``
        (default 50) steps at most, else "max_iterations".  A step that multiplies 1/2 |r|^2 by more
        than 100 is halved (never needed from the quintic on the Table-1 arm).
        """
        scale = self.accel_scale
        h = GN_CENTRAL_STEP * scale

        def fd(x):  # central differences: truncation O(h^2), noise O(noise / h)
            cols = []
            for i in range(x.size):
                e = np.zeros_like(x)
                e[i] = h
                cols.append((res(x + e) - res(x - e)) / (2 * h))
            return np.stack(cols, axis=1)

        x0 = np.array(x0, float)
        x = x0.copy()
        r = res(x)
        F = 0.5 * float(r @ r)
        budget = 50 if maxiter is None else int(maxiter)
        prev = np.inf
        for k in range(budget):
            jac = fd(x)
            callback()
            dx = x0 + np.linalg.lstsq(jac, jac @ (x - x0) - r, rcond=None)[0] - x
            for _ in range(8):
                rn = res(x + dx)
                Fn = 0.5 * float(rn @ rn)
                if Fn <= 100.0 * F + 1e-300:
                    break
                dx = 0.5 * dx
            step = float(np.linalg.norm(dx))
            x, r, F = x + dx, rn, Fn
            if step <= GN_XTOL * scale:
                return "converged", f"Gauss-Newton: step {step / scale:.1e} x accel_scale ({k + 1} steps)"
            if step <= GN_NOISE_XTOL * scale and step >= 0.5 * prev:
                return "converged", (f"Gauss-Newton: at the noise floor of the recursion (step {step / scale:.1e} x "
                                     f"accel_scale stopped shrinking, {k + 1} steps)")
            prev = step
        return "max_iterations", f"Gauss-Newton: {budget} steps without convergence"

    def _nelder_mead(self, f, x0, maxiter, fatol, xatol, step, callback, restarts, state):
        """Adaptive Nelder-Mead from the best point, restarted while a restart still improves J~."""
        dim = x0.size
        h = step * self.accel_scale
        budget = int(maxiter) if maxiter is not None else 1000 * dim
        used = 0
        r = None
        for attempt in range(int(restarts) + 1):
            x = state.best_x.copy()
            f_before = state.best_f
            simplex = np.vstack([x] + [x + h * e for e in np.eye(dim)])
            r = so.minimize(f, x, method="Nelder-Mead", callback=callback,
                            options={"adaptive": True, "initial_simplex": simplex, "xatol": xatol,
                                     "fatol": fatol, "maxiter": max(budget - used, 1), "maxfev": 10**9})
            used += int(r.nit)
            if used >= budget:
                return "max_iterations", str(r.message)
            if not r.success:
                return "failed", str(r.message)
            gain = f_before - state.best_f
            if attempt > 0 and gain <= max(fatol, 1e-3 * state.best_f):
                break
            # the next simplex is sized by how far this run moved
            h = max(float(np.max(np.abs(r.x - x))), 10 * xatol)
        return "converged", f"{r.message} ({attempt + 1} simplex run(s))"

    def _result(self, state, method, status, message, seconds, n_rec) -> PlanResult:
        B = self.to_B(state.best_x)
        e = self.evaluate(B)
        self.n_recursions -= 1  # the final re-evaluation is bookkeeping, not search
        q = self.quintic
        if not e.recursion.ok:
            status, message = "failed", f"recursion at the best B: {e.recursion.message}"
        check = check_constraints(self.model, e.recursion, self.constraints) if self.constraints is not None else None
        return PlanResult(
            status=status, message=message, B=B,
            J=e.J, J_tilde=e.J_tilde, J_quintic=q.J, J_tilde_quintic=q.J_tilde,
            trajectory=e.recursion.trajectory, recursion=e.recursion, iterations=state.iterations,
            n_recursions=n_rec, seconds=seconds, method=method, m=self.family.m, torque_term=e.torque_term,
            history=np.array(state.history, dtype=float).reshape(-1, 2), penalty=e.penalty, constraints=check,
        )


#: relative change of J~ between the last two iterations below which an L-BFGS-B line-search failure means
#: convergence: J~ comes from a recursion at rtol ~ 1e-8 and finite-difference gradients, so it is noisy
#: well above the method's own tolerances
_NOISE_FLOOR = 1e-8


def _stalled_at_noise(method: str, r, history: list[float]) -> bool:
    """L-BFGS-B's "ABNORMAL" line-search exit after iterations that no longer change J~ beyond its noise."""
    if method != "l-bfgs-b" or getattr(r, "status", None) != 2 or len(history) < 2:
        return False
    f1, f2 = history[-2], history[-1]
    return bool(np.isfinite(f2) and abs(f1 - f2) <= _NOISE_FLOOR * max(abs(f2), 1e-300))


def _forward_jacobian(fun, h: float, last: dict):
    """Forward-difference Jacobian with an absolute step h (scipy's relative ``diff_step`` is 0 at x = 0).

    ``last`` holds the most recent ``{"x": x, "r": fun(x)}`` so the base point is not recomputed.
    """

    def jac(x):
        x = np.asarray(x, float)
        r0 = last["r"] if "x" in last and np.array_equal(last["x"], x) else fun(x)
        cols = []
        for i in range(x.size):
            xi = x.copy()
            xi[i] += h
            cols.append((fun(xi) - r0) / h)
        return np.stack(cols, axis=1)

    return jac


@dataclass(frozen=True)
class _Evaluation:
    J: float
    torque_term: float
    J_tilde: float
    recursion: object
    penalty: float = 0.0


class _State:
    """Best point seen so far and the cost history of one solve."""

    def __init__(self, best_x, target):
        self.best_x = np.asarray(best_x, float)
        self.best_f = float("inf")
        self.target = target
        self.iterations = 0
        self.history: list[tuple[int, float]] = []

    def record(self, x, v, n_rec):
        if v < self.best_f:
            self.best_f = float(v)
            self.best_x = np.array(x, float)
        self.history.append((n_rec, self.best_f))


def plan_optimal(model, theta0, thetaf, tf: float, m: int = 5, method: str = "nelder-mead",
                 B0=None, target: float | None = None, **kw) -> PlanResult:
    """One-line Eq. (16) solve: ``OptimalPlanProblem(model, ..., **kw).solve(method, B0, target=...)``.

    Keywords of :class:`OptimalPlanProblem` (K1, K2, torque_weight, u_max,
    rtol, atol, n_torque_points, constraints, penalty_weight, n_penalty_points) go to the problem, the others to
    :meth:`OptimalPlanProblem.solve`.
    """
    pkeys = {"K1", "K2", "torque_weight", "u_max", "rtol", "atol", "n_torque_points", "constraints",
             "penalty_weight", "n_penalty_points"}
    prob = OptimalPlanProblem(model, theta0, thetaf, tf, m, **{k: v for k, v in kw.items() if k in pkeys})
    return prob.solve(method=method, B0=B0, target=target, **{k: v for k, v in kw.items() if k not in pkeys})


def compare_m(model, theta0, thetaf, tf: float, ms=(1, 3, 5, 7), warm_start: bool = True,
              **kw) -> list[PlanResult]:
    """Fig. 18: the optimal plan for each m in ``ms`` (ascending).

    With ``warm_start`` each solve starts from the previous optimum padded with
    zeros: the families are nested (b_j = 0 for j > m), so J*(m) is
    non-increasing along the sweep.
    """
    ms = sorted(int(v) for v in ms)
    out: list[PlanResult] = []
    for m in ms:
        B0 = None
        if warm_start and out:
            prev = out[-1].B
            B0 = np.zeros((prev.shape[0], m))
            B0[:, :prev.shape[1]] = prev
        out.append(plan_optimal(model, theta0, thetaf, tf, m=m, B0=B0, **kw))
    return out
