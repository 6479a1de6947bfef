"""Free joint trajectory by collocation (beyond the paper): a lower bound for the polynomial planners.

Eq. (15) restricts Theta_d(t) to polynomials of degree 6 + m.  Here Theta_d is
itself a collocated state driven by its jerk, so the minimum of J (Eq. 14) or
J~ (Sec. 4.2) over *all* smooth rest-to-rest joint motions is computed; every
polynomial planner's optimum lies above it (up to the regularisation below and
the discretisation error).

Transcription
-------------
Same mesh, scheme and elastic part as :mod:`flexopt.planners.collocation`
(Eq. 11 at the collocation points, Eq. 12 at s = 1).  Free vector, in order:
for every point of ``m.s``: ``th[k, s]``, ``dth[k, s]``, ``ddth[k, s]``
(Theta, Theta', Theta'' in physical time) with their s-derivatives
(chained ``DerivativeVar``), the jerk control ``jerk[k, s]`` = d^3 theta_k / ds^3
(the physical d^3 theta_k/dt^3 here, the normalised d^3 theta_k/ds^3 in the minimum-time problem;
solution snapshots always hold the normalised one), then the elastic
``Q, dQ, dQds, ddQds``, then (torque term or bounds) ``u[k, s]``, then the
quadrature states ``z`` (torque) and ``r`` (jerk).  Constraints, in order:
``dth_ds == T dth``, ``ddth_ds == T ddth``, ``dddth_ds == T jerk`` at the
collocation points; the Eq. (11) rows; Eq. (12); the boundary conditions
Eq. (6), (8): Theta(0) = Theta_0, Theta(t_f) = Theta_f, Theta' = Theta'' = 0
at both ends; Eq. (10) into ``u`` with optional bounds |u_k| <= u_bound_k; the
optional path constraints (:mod:`flexopt.planners.constraints`); the quadratures.

The joint part (:func:`add_joint_motion`, :func:`add_joint_kinematics`,
:func:`add_joint_rest`) takes the duration T as a float or as a Pyomo
variable: the minimum-time planner (:mod:`flexopt.planners.min_time`) uses it
with a free t_f.

Regularisation
--------------
Without it the problem is singular: J depends on the joint motion only
through the 2 ne initial elastic values, so for J alone a whole manifold of
motions has J = 0 (and the jerk is unobservable between collocation points).
The objective is therefore

    J~ + jerk_weight * J~_quintic * R,   R = int_0^1 sum_k (d^3 theta_k/ds^3)^2 ds / (720 sum_k D_k^2),

with D_k = theta_f,k - theta_0,k.  R = 1 for the quintic (its normalised jerk
60 - 360 s + 360 s^2 has square integral 720), so ``jerk_weight`` (default
1e-4) is the regulariser's size relative to the quintic's cost.  For any
polynomial plan P the free optimum therefore satisfies (global optimum,
discretisation error aside)

    J~_free + eps R_free <= J~_P + eps R_P,   eps = jerk_weight * J~_quintic,

which :meth:`FreeTrajectoryProblem.gap` reports.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from ..numerics.values import short_numbers

if TYPE_CHECKING:  # Pyomo is imported by the functions that build models
    import pyomo.environ as pyo
from scipy.interpolate import BPoly, PPoly

from ..control.recursion import backward_recursion
from ..trajectories import JointTrajectory, PolynomialFamily, quintic
from .constraints import PathConstraints, PointExpressions, add_path_constraints, \
    check_constraints, constraint_multipliers
from .collocation import (
    TranscriptionResult,
    add_elastic_dynamics,
    add_elastic_states,
    add_quadrature,
    add_quadrature_state,
    add_terminal_rest,
    add_torque_vars,
    collocation_options,
    discretize,
    elastic_cost_expr,
    fix_unused_derivatives,
    grid_values,
    initialise_elastic,
    initialise_quadrature,
    plan_status,
    recursion_atol,
    solve_with_retry,
    torque_integrand,
)
from .cost import elastic_weights, initial_elastic_cost, torque_cost, torque_quadrature, torque_scale
from .warm import consistent_derivatives, load_snapshot, matching_snapshot, same_model, scaled_snapshot, \
    solution_snapshot

__all__ = ["BoundGap", "FreeTrajectoryResult", "FreeTrajectoryProblem", "hermite_trajectory", "add_joint_motion",
           "add_joint_kinematics", "add_joint_rest", "joint_point", "initialise_joint_motion", "joint_values",
           "element_boundaries"]


@dataclass(frozen=True)
class BoundGap:
    """A plan against the free-trajectory bound: ``gap = (J~_plan + eps R_plan) - (J~_free + eps R_free)``.

    ``gap >= 0`` (up to discretisation error) when the free optimum is global;
    ``relative_gap = gap / (J~_plan + eps R_plan)``.  ``J_tilde_free`` is the
    recursion's value along the free trajectory (not the collocation's).
    """

    J_tilde_plan: float
    J_tilde_free: float
    regularisation_plan: float
    regularisation_free: float
    epsilon: float
    gap: float
    relative_gap: float


@dataclass(frozen=True)
class FreeTrajectoryResult(TranscriptionResult):
    """Outcome of a free-trajectory solve (a failure is a status, never raised; the PlannerResult contract).

    The fields of :class:`~flexopt.planners.collocation.TranscriptionResult`; ``status``, ``solver_exit``,
    ``termination_condition`` as for :class:`~flexopt.planners.collocation.CollocationResult` ("optimal" or
    "solver_failed").

    ``J``, ``J_tilde`` are the collocation's values; ``J_recursion``,
    ``J_tilde_recursion`` come from a backward recursion along the returned
    ``trajectory`` (a C2 piecewise quintic Hermite interpolant of the collocated
    Theta, Theta', Theta'' at the finite-element boundaries).  ``regularisation`` is R of the
    module docstring, ``objective`` = J~ + epsilon R (collocation values).
    ``constraints`` is the fine-grid check of the path constraints (None
    without constraints), ``recursion`` the backward recursion along ``trajectory``.
    """

    regularisation: float
    epsilon: float
    objective: float
    max_torque: np.ndarray
    gap: BoundGap | None
    theta: np.ndarray = field(repr=False)
    dtheta: np.ndarray = field(repr=False)
    ddtheta: np.ndarray = field(repr=False)
    method: str = "free-collocation"
    solution: dict | None = field(default=None, repr=False)


def hermite_trajectory(t, theta, dtheta, ddtheta, name: str = "free") -> JointTrajectory:
    """C2 piecewise quintic through (theta, theta', theta'') at the times t (rows), one PPoly for all joints."""
    t = np.asarray(t, float)
    cs = []
    for k in range(theta.shape[1]):
        y = np.stack([theta[:, k], dtheta[:, k], ddtheta[:, k]], axis=1)
        cs.append(PPoly.from_bernstein_basis(BPoly.from_derivatives(t, y)).c)
    return JointTrajectory(PPoly(np.stack(cs, axis=-1), t), name=name)


# ----------------------------------------------------------------------------- joint motion (shared)
def add_joint_motion(m, n: int) -> None:
    """Theta, Theta', Theta'' (physical time) on ``m.s`` with chained s-derivatives, and the jerk control
    ``jerk`` = d^3 theta / ds^3 (declare before discretising)."""
    import pyomo.dae as dae
    import pyomo.environ as pyo

    m.Kq = pyo.RangeSet(0, n - 1)
    m.th = pyo.Var(m.Kq, m.s, initialize=0.0)
    m.dth = pyo.Var(m.Kq, m.s, initialize=0.0)
    m.ddth = pyo.Var(m.Kq, m.s, initialize=0.0)
    m.jerk = pyo.Var(m.Kq, m.s, initialize=0.0)
    m.dth_ds = dae.DerivativeVar(m.th, wrt=m.s, initialize=0.0)
    m.ddth_ds = dae.DerivativeVar(m.dth, wrt=m.s, initialize=0.0)
    m.dddth_ds = dae.DerivativeVar(m.ddth, wrt=m.s, initialize=0.0)


def add_joint_kinematics(m, T, normalised: bool = True) -> None:
    """d/ds = T d/dt at the collocation points: dth_ds = T dth, ddth_ds = T ddth, and for the jerk control
    ``T^2 dddth_ds = jerk`` (``normalised``: jerk = d^3 theta/ds^3) or ``dddth_ds = T jerk`` (jerk = d^3 theta/dt^3).

    ``T`` is a float or a Pyomo variable (free t_f: use the normalised jerk, whose regulariser does not
    depend on t_f).  At a fixed T the physical jerk is the better scaled variable for Ipopt (measured on the
    Table-1 arm at t_f = 3 s, 10 elements, torque term: 20 iterations against > 500 with the normalised one,
    27 x larger).  The derivative and jerk values at non-collocation points are fixed (unused by the
    discretisation).
    """
    import pyomo.environ as pyo

    fix_unused_derivatives(m, m.dth_ds, m.ddth_ds, m.dddth_ds)
    colloc = set(m.colloc)
    for idx in m.jerk:
        if idx[1] not in colloc:
            m.jerk[idx].fix(0.0)
    T2 = T * T
    m.kin_th = pyo.Constraint(m.Kq, m.colloc, rule=lambda m, k, s: m.dth_ds[k, s] == T * m.dth[k, s])
    m.kin_dth = pyo.Constraint(m.Kq, m.colloc, rule=lambda m, k, s: m.ddth_ds[k, s] == T * m.ddth[k, s])
    if normalised:
        m.kin_ddth = pyo.Constraint(m.Kq, m.colloc, rule=lambda m, k, s: T2 * m.dddth_ds[k, s] == m.jerk[k, s])
    else:
        m.kin_ddth = pyo.Constraint(m.Kq, m.colloc, rule=lambda m, k, s: m.dddth_ds[k, s] == T * m.jerk[k, s])


def add_joint_rest(m, theta0, thetaf) -> None:
    """Eq. (6), (8): Theta(0) = Theta_0, Theta(t_f) = Theta_f, Theta' = Theta'' = 0 at both ends."""
    import pyomo.environ as pyo

    m.bc = pyo.ConstraintList()
    for k in range(len(theta0)):
        m.bc.add(m.th[k, m.s_first] == float(theta0[k]))
        m.bc.add(m.th[k, m.s_last] == float(thetaf[k]))
        for v in (m.dth, m.ddth):
            m.bc.add(v[k, m.s_first] == 0.0)
            m.bc.add(v[k, m.s_last] == 0.0)


def joint_point(m, n: int, ne: int, with_u: bool):
    """``point(s)`` for :func:`~flexopt.planners.constraints.add_path_constraints` on the joint states."""
    def point(s):
        return PointExpressions([m.th[k, s] for k in range(n)], [m.dth[k, s] for k in range(n)],
                                [m.Q[i, s] for i in range(ne)], [m.u[k, s] for k in range(n)] if with_u else None)

    return point


def initialise_joint_motion(m, traj, T: float) -> np.ndarray:
    """Joint states, their s-derivatives and the jerk from a trajectory's path, run in duration T.

    The path is sampled at its own normalised times (``traj.t0 + s traj.duration``)
    and its time derivatives rescaled to the duration T; returns d^3 theta/ds^3 (pts, n).
    """
    import pyomo.environ as pyo

    pts = np.array(sorted(m.s))
    Tp = traj.duration
    t = traj.t0 + Tp * pts
    smp = traj.evaluate(t)
    jerk_s = np.asarray(traj.jerk(t)) * Tp**3
    c = Tp / T
    for r, s in enumerate(pts):
        for k in m.Kq:
            vals = (smp.theta[r, k], c * smp.dtheta[r, k], c * c * smp.ddtheta[r, k])
            for v, x in zip((m.th, m.dth, m.ddth), vals):
                v[k, s].set_value(float(x))
    # derivatives from the collocation polynomials of the sampled states (module warm), jerk = T^2 d(ddth)/ds
    consistent_derivatives(m, m.dth_ds, m.ddth_ds, m.dddth_ds)
    for r, s in enumerate(pts):
        for k in m.Kq:
            if not m.jerk[k, s].fixed:
                jerk_s[r, k] = T * T * float(pyo.value(m.dddth_ds[k, s]))
                m.jerk[k, s].set_value(jerk_s[r, k])
    return jerk_s


def element_boundaries(m, pts) -> np.ndarray:
    """Mask of the finite-element boundaries among the points ``pts`` of ``m.s``."""
    return np.isin(pts, np.array(sorted(m.s.get_finite_elements())))


def joint_values(m, n: int):
    """(pts, theta, theta', theta'') at the points of the discretised set."""
    import pyomo.environ as pyo

    pts = np.array(sorted(m.s))
    th = np.array([[pyo.value(m.th[k, s]) for k in range(n)] for s in pts])
    dth = np.array([[pyo.value(m.dth[k, s]) for k in range(n)] for s in pts])
    ddth = np.array([[pyo.value(m.ddth[k, s]) for k in range(n)] for s in pts])
    return pts, th, dth, ddth


class FreeTrajectoryProblem:
    """min over smooth rest-to-rest Theta_d of J~ + eps R (see the module docstring), by collocation.

    Parameters
    ----------
    model : ArmModel
        The arm.
    theta0, thetaf : array_like (n,)
        Rest positions (Eq. 6).
    tf : float
        Motion time (t0 = 0).
    K1, K2 : None, scalar, (ne,) or (ne, ne)
        Eq. (14) weights.
    torque_weight, u_max :
        Sec. 4.2 torque term, as in :class:`~flexopt.planners.CollocationPlanProblem`.
    u_bound : None, scalar or (n,)
        Optional hard torque bounds |u_k(t)| <= u_bound_k at the collocation points.
    jerk_weight : float
        Regularisation relative to the quintic's J~ (> 0, default 1e-4).
    **options
        :func:`~flexopt.planners.collocation_options` (nfe, ncp, scheme, solver, tol, ...).
    constraints : PathConstraints or None
        Hard path constraints in the transcription, checked on a fine grid after the solve.
    """

    def __repr__(self) -> str:
        return (f"FreeTrajectoryProblem(arm={self.model.arm.name!r}, theta0={short_numbers(self.theta0)}, "
                f"thetaf={short_numbers(self.thetaf)}, tf={self.tf:g}, torque_weight={self.torque_weight:g})")

    def __init__(self, model, theta0, thetaf, tf: float, K1=None, K2=None, torque_weight: float = 0.0,
                 u_max=None, u_bound=None, jerk_weight: float = 1e-4, constraints: PathConstraints | None = None,
                 **options):
        self.model = model
        self.constraints = constraints
        self.theta0 = np.atleast_1d(np.asarray(theta0, float))
        self.thetaf = np.atleast_1d(np.asarray(thetaf, float))
        if self.theta0.shape != (model.n,) or self.thetaf.shape != (model.n,):
            raise ValueError(f"theta0 and thetaf need {model.n} joint angles")
        self.tf = float(tf)
        if not (np.isfinite(self.tf) and self.tf > 0):
            raise ValueError(f"tf must be > 0, got {tf!r}")
        self.K1 = elastic_weights(K1, model.ne, "K1")
        self.K2 = elastic_weights(K2, model.ne, "K2")
        self.torque_weight = float(torque_weight)
        self.u_max = torque_scale(u_max, model.n, self.torque_weight)
        self.u_bound = None if u_bound is None else torque_scale(u_bound, model.n, 0.0)
        self.jerk_weight = float(jerk_weight)
        if not (np.isfinite(self.jerk_weight) and self.jerk_weight > 0):
            raise ValueError(f"jerk_weight must be > 0 (the problem is singular without it), got {jerk_weight!r}")
        self.options = collocation_options()(options)
        D = self.thetaf - self.theta0
        self._jerk_norm = 720.0 * max(float(D @ D), 1e-12)
        self._quintic_traj = quintic(self.theta0, self.thetaf, self.tf)
        self._quintic_rec = self.recursion(self._quintic_traj)
        J, Jt = self._costs(self._quintic_rec)
        self.J_tilde_quintic = Jt if np.isfinite(Jt) else 1.0
        self.epsilon = self.jerk_weight * self.J_tilde_quintic

    @property
    def with_u(self) -> bool:
        """True when the torques are variables (torque term, torque bounds, torque or torque-rate limits)."""
        return (self.torque_weight > 0 or self.u_bound is not None
                or (self.constraints is not None and self.constraints.needs_torque))

    # -- evaluation of a trajectory ---------------------------------------------
    def recursion(self, trajectory):
        """Backward recursion (Eq. 11-12) along a joint trajectory, at the problem's tolerance."""
        return backward_recursion(self.model, trajectory, rtol=self.options.rtol, atol=recursion_atol(self.options))

    def _costs(self, rec) -> tuple[float, float]:
        if not rec.ok:
            return float("inf"), float("inf")
        J = initial_elastic_cost(*rec.elastic_error, self.K1, self.K2)
        if self.torque_weight == 0:
            return J, J
        return J, J + self.torque_weight * torque_cost(self.model, rec.trajectory, rec, self.u_max)

    def regularisation(self, trajectory, n_points: int = 400) -> float:
        """R of a joint trajectory: int_0^1 sum_k (d^3 theta_k/ds^3)^2 ds / (720 sum D_k^2), by Gauss quadrature."""
        t, w = torque_quadrature(trajectory.t0, trajectory.tf, n_points)
        T = trajectory.tf - trajectory.t0
        j = np.asarray(trajectory.jerk(t)) * T**3
        return float(np.sum(w[:, None] * j**2) / T / self._jerk_norm)

    def gap(self, result: FreeTrajectoryResult, plan) -> BoundGap:
        """The bound inequality of the module docstring for a plan with a ``trajectory`` (and ``J_tilde``)."""
        rp = self.regularisation(plan.trajectory)
        Jp = float(getattr(plan, "J_tilde_recursion", getattr(plan, "J_tilde", np.nan)))
        lhs = result.J_tilde_recursion + self.epsilon * result.regularisation
        rhs = Jp + self.epsilon * rp
        return BoundGap(Jp, result.J_tilde_recursion, rp, result.regularisation, self.epsilon,
                        rhs - lhs, (rhs - lhs) / rhs if rhs > 0 else float("nan"))

    # -- model ----------------------------------------------------------------------
    def _guess(self, init):
        """(trajectory, recursion) of an initial guess: a result with ``trajectory`` or None (the quintic)."""
        if init is None:
            return self._quintic_traj, self._quintic_rec
        traj = getattr(init, "trajectory", None)
        if not isinstance(traj, JointTrajectory):
            raise ValueError("init must be None or a result with a JointTrajectory 'trajectory'")
        if abs(traj.t0) > 1e-12 or abs(traj.tf - self.tf) > 1e-12 * self.tf:
            traj = traj.time_scaled(0.0, self.tf)  # e.g. a plan of another duration: the same path, rescaled
        rec = getattr(init, "recursion", None)
        if (rec is None or not getattr(rec, "ok", False) or rec.trajectory is not traj
                or not same_model(getattr(rec, "model", None), self.model)):
            rec = self.recursion(traj)
        return traj, rec

    def build(self, init=None) -> pyo.ConcreteModel:
        """The discretised Pyomo model (module docstring), initialised from ``init`` (default: the quintic)."""
        import pyomo.dae as dae
        import pyomo.environ as pyo

        traj, rec = self._guess(init)
        o = self.options
        model = self.model
        n, ne, T = model.n, model.ne, self.tf
        m = pyo.ConcreteModel(name="flexopt_free_trajectory")
        m.s = dae.ContinuousSet(bounds=(0.0, 1.0))
        add_joint_motion(m, n)
        add_elastic_states(m, ne)
        if self.with_u:
            add_torque_vars(m, n, self.u_bound)
        if self.torque_weight > 0:
            add_quadrature_state(m, "z")
        add_quadrature_state(m, "r")
        discretize(m, o.nfe, o.ncp, o.scheme)
        fix_unused_derivatives(m, m.dQds, m.ddQds, m.drds, *([m.dzds] if self.torque_weight > 0 else []))
        add_joint_kinematics(m, T, normalised=False)  # jerk = d^3 theta/dt^3 here (see add_joint_kinematics)
        add_elastic_dynamics(m, model, T, lambda s: ([m.th[k, s] for k in range(n)], [m.dth[k, s] for k in range(n)],
                                                     [m.ddth[k, s] for k in range(n)]), self.with_u)
        rest0, restf = self.model.static_equilibrium(self.theta0), self.model.static_equilibrium(self.thetaf)
        add_terminal_rest(m, restf)
        add_joint_rest(m, self.theta0, self.thetaf)
        if self.constraints is not None:
            add_path_constraints(m, model, self.constraints, T, joint_point(m, n, ne, self.with_u))
        inv = 1.0 / self._jerk_norm
        T3 = T**3
        add_quadrature(m, "r", lambda m, s: inv * sum((T3 * m.jerk[k, s]) ** 2 for k in m.Kq))
        cost = elastic_cost_expr(m, self.K1, self.K2, rest0)
        if self.torque_weight > 0:
            add_quadrature(m, "z", torque_integrand(self.u_max))
            cost = cost + self.torque_weight * m.z[m.s_last]
        cost = cost + self.epsilon * m.r[m.s_last]
        self._initialise(m, traj, rec)
        # snapshots hold the normalised jerk d^3 theta/ds^3 (shared with the min-time problem): to d^3 theta/dt^3
        load_snapshot(m, scaled_snapshot(matching_snapshot(init, o, self.tf, model), "jerk", T**-3))
        m.scale = max(self.J_tilde_quintic, 1e-12)
        m.cost = pyo.Objective(expr=cost * (1.0 / m.scale))
        return m

    def _initialise(self, m, traj, rec) -> None:
        pts = np.array(sorted(m.s))
        jerk_s = initialise_joint_motion(m, traj, self.tf)
        for idx in m.jerk:  # the normalised jerk set above -> d^3 theta/dt^3 (this problem's variable)
            if not m.jerk[idx].fixed:
                m.jerk[idx].set_value(float(m.jerk[idx].value) / self.tf**3)
        initialise_elastic(m, rec, 0.0, self.tf, self.u_max if self.torque_weight > 0 else None)
        initialise_quadrature(m, "r", pts, np.sum(jerk_s**2, axis=1) / self._jerk_norm)

    # -- solve ------------------------------------------------------------------------
    def _retry_guess(self, init):
        if init is not None:
            return None  # back to the quintic
        # a different smooth rest-to-rest motion: the quintic plus 0.1 D psi_7 / max|psi_7| (Eq. 15, m = 1)
        fam = PolynomialFamily(self.theta0, self.thetaf, self.tf, 1)
        return _Guess(fam.trajectory((2.0 * (self.thetaf - self.theta0))[:, None]))

    def solve(self, init=None, reference=None) -> FreeTrajectoryResult:
        """Solve from ``init`` (default the quintic), retrying once from another motion on failure;
        with a ``reference`` plan the result carries :meth:`gap` to it."""
        m, out, tb, ts, attempts = solve_with_retry(self.build, self.options, init, self._retry_guess)
        return self._result(m, out, tb, ts, attempts, reference)

    def _result(self, m, out, tb, ts, attempts, reference) -> FreeTrajectoryResult:
        import pyomo.environ as pyo

        n, ne = self.model.n, self.model.ne
        pts, Q, dQ = grid_values(m, ne)
        _, th, dth, ddth = joint_values(m, n)
        t = self.tf * pts
        finite = all(np.all(np.isfinite(a)) for a in (th, dth, ddth))
        fe = element_boundaries(m, pts)  # C2 quintic between element ends: no wiggle between collocation points
        traj = hermite_trajectory(t[fe], th[fe], dth[fe], ddth[fe]) if finite else self._quintic_traj
        J = initial_elastic_cost(Q[0] - self.model.static_equilibrium(self.theta0), dQ[0], self.K1, self.K2)
        tt = float(pyo.value(m.z[m.s_last])) if self.torque_weight > 0 else 0.0
        R = float(pyo.value(m.r[m.s_last]))
        rec = self.recursion(traj)
        Jr, Jtr = self._costs(rec)
        umax = (np.array([max(abs(pyo.value(m.u[k, s])) for s in m.colloc) for k in range(n)])
                if self.with_u else np.full(n, np.nan))
        check = None
        if self.constraints is not None:
            check = check_constraints(self.model, rec, self.constraints)
            if check is not None:
                check = check.with_multipliers(constraint_multipliers(m, m.scale))
        o = self.options
        res = FreeTrajectoryResult(
            **plan_status(out), message=out.message, J=J, J_tilde=J + self.torque_weight * tt, torque_term=tt,
            regularisation=R, epsilon=self.epsilon, objective=J + self.torque_weight * tt + self.epsilon * R,
            trajectory=traj, iterations=out.iterations, seconds=tb + ts, build_seconds=tb, solve_seconds=ts,
            outcome=out, nfe=o.nfe, ncp=o.ncp, scheme=o.scheme, attempts=attempts, Q0=Q[0].copy(), dQ0=dQ[0].copy(),
            J_recursion=Jr, J_tilde_recursion=Jtr, max_torque=umax, gap=None, t=t, theta=th, dtheta=dth,
            ddtheta=ddth, Q=Q, dQ=dQ, constraints=check, recursion=rec,
            solution=scaled_snapshot(solution_snapshot(m), "jerk", self.tf**3),
        )
        if reference is not None:
            res = replace(res, gap=self.gap(res, reference))
        return res


@dataclass(frozen=True)
class _Guess:
    """A trajectory used as an initial guess."""

    trajectory: JointTrajectory
    recursion: object = None
