"""Minimum-time rest-to-rest motion within path constraints (beyond the paper).

The paper fixes t_f and minimises the initial elastic error J (Eq. 14).  Here
the question is turned around: the shortest t_f for which a rest-to-rest
motion exists, elastic rest at BOTH ends (Eq. 7: Q = Q' = 0 at t0 and at
t_f, so J = 0 exactly, not just small), within the limits of a
:class:`~flexopt.planners.constraints.PathConstraints` (motor torques, the
10 % small-deflection validity limit, joint angles and velocities, torque
rate).  Two answers, which must agree in the right direction:

* :class:`MinTimeProblem` -- direct collocation over scaled time (pyomo.dae,
  Ipopt) with t_f a bounded variable, the change-of-variables pattern of
  pyomo's ``examples/dae/car_example.py``: the ContinuousSet is s in [0, 1],
  t = t_f s, and every d/dt is (1/t_f) d/ds.  The joint motion is free (the
  jerk-driven states of :mod:`flexopt.planners.free_trajectory`).
* :func:`polynomial_min_time` -- bisection over t_f with the paper's Eq. (15)
  polynomial planner (shooting, least squares on J plus the constraint
  penalty).  A t_f is feasible when the fine-grid check passes: J by
  recursion <= ``J_tol`` and every constraint met.  Eq. (15) trajectories are
  free joint motions, so the collocation's t_f,min must be <= the
  polynomial's (up to discretisation error).

Transcription of :class:`MinTimeProblem`
---------------------------------------
Free vector: ``tf`` (bounds ``tf_bounds``), then the free-trajectory vector
(``th, dth, ddth, jerk`` with ``jerk`` = d^3 theta/ds^3, their s-derivatives,
``Q, dQ, dQds, ddQds``, ``u`` when a torque limit is declared, the
quadrature ``r``).  Constraints: the joint kinematics with ``T = tf``;
Eq. (11) at the collocation points with d/dt = d/ds / tf; elastic rest at
s = 0 (``Q = dQ = 0``) and at s = 1 (Eq. 12); Eq. (6), (8) for the joints;
the path constraints (:func:`~flexopt.planners.constraints.add_path_constraints`,
the torque rate with ``ds tf``); the quadrature.  Objective

    tf / tf_ref + smoothness_weight * R,   R = int_0^1 sum_k (d^3 theta_k/ds^3)^2 ds / (720 sum_k D_k^2),

with ``tf_ref`` the problem's ``tf_guess`` (a constant of the problem, not of the start: every start
then minimises the same objective, and :func:`multistart_min_time` can compare their optima).  R is measured
in normalised time
(R = 1 for the quintic whatever t_f), so a time-scaled copy of a motion has
the same R.  The smoothness term still trades against time: near t_f,min
the limits force jerkier motions (R of a few hundred), and a smaller weight
buys a shorter t_f.  Measured on the Table-1 arm (one mode per link, torque,
torque-rate and 10 % deflection limits, 48 elements): t_f,min = 2.635,
2.500, 2.42, 2.39 s for a weight of 1e-3, 1e-4, 1e-5, 1e-6 (R = 43, 212,
1.5e3, 1.3e4).  Without a rate (bandwidth) limit the decrease does not
settle: bang-bang jerk, which no mesh resolves.  The default 1e-4 keeps
eps R ~ 2 % of the time term; the weight is part of the answer and every
result reports it (``smoothness_weight``, ``regularisation``).

Warm start and retry strategy
-----------------------------
1. The start: ``init`` when given (a plan with a ``trajectory``, e.g. the
   polynomial planner's plan at its t_f,min -- a fixed-t_f solution -- or a
   previous min-time result: tf starts at its duration).  Otherwise the
   fixed-t_f free-trajectory problem with the same constraints is solved at
   ``tf_guess`` (default ``min(tf_bounds[1], 1.5 x tf_bounds[0] + 1)``);
   when that is infeasible (Ipopt's status) the guess is moved up by
   ``guess_growth`` (x1.3) until the upper bound: at too short a t_f the
   limits cannot be met, which is a finding, not an error.
2. Modal continuation (``modal_continuation``, on by default, for arms with
   more than one mode on a link, unless ``init`` is already a min-time
   result): the same minimum-time problem is first solved for the arm with
   ONE mode per link, from the start above, and the full arm starts from
   that solution.  Measured on the Table-1 arm with two modes: straight
   from a fixed-t_f plan, Ipopt crawls (t_f moves by a few ms per
   iteration: the locked modes at 32 and 93 rad/s make the time scaling very
   nonlinear) and stops hundreds of iterations later, or at a local optimum
   near the start; through the one-mode problem (28 iterations) the two-mode
   problem needs ~25.  The first modes carry the physics of t_f,min (the
   one-mode t_f,min is within a few per cent of the two-mode one).
3. Retry: if the full solve is not optimal and ``retry`` is on, it is solved
   once more from a fresh fixed-t_f optimum at ``guess_growth`` x the
   duration it started from (a slower, easier start).  The better of the
   two outcomes is kept (optimal first); ``attempts`` counts the solves of
   the full problem.

Defaults that differ from the fixed-t_f planners: ``tol = 1e-6`` (the time
objective is O(1); below 1e-6 Ipopt only polishes multipliers) and Ipopt's
``mu_strategy = adaptive`` (the monotone strategy needs 2-3x more iterations
here).  Both can be overridden (``tol=...``, ``ipopt_options={...}``).

A failure is never raised: ``status`` is the Ipopt outcome
(:func:`flexopt.solvers.solve`: optimal, infeasible, restoration_failure,
max_iterations, error) with Ipopt's termination condition and EXIT message,
and ``verified`` says whether the independent re-run vouches for the plan.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from ..numerics.values import short_numbers

if TYPE_CHECKING:  # Pyomo is imported by the functions that build models
    import pyomo.environ as pyo

from ..control.recursion import backward_recursion
from ..solvers import SolveOutcome, solve
from ..trajectories import JointTrajectory
from .collocation import (
    add_elastic_dynamics,
    add_elastic_states,
    add_quadrature,
    add_quadrature_state,
    add_terminal_rest,
    add_torque_vars,
    collocation_options,
    discretize,
    fix_unused_derivatives,
    grid_values,
    initialise_elastic,
    initialise_quadrature,
    ipopt_options,
    recursion_atol,
)
from .constraints import (
    ConstraintReport,
    ConstraintRow,
    PathConstraints,
    add_path_constraints,
    check_constraints,
    constraint_multipliers,
)
from .cost import initial_elastic_cost
from .mesh import refine_mesh
from .free_trajectory import (
    FreeTrajectoryProblem,
    add_joint_kinematics,
    add_joint_motion,
    add_joint_rest,
    element_boundaries,
    hermite_trajectory,
    initialise_joint_motion,
    joint_point,
    joint_values,
)
from .options import DEFAULT_STARTS
from .result import PlannerResult
from .shooting import GN_ATOL, GN_RTOL, OptimalPlanProblem, PlanResult
from .warm import load_snapshot, matching_snapshot, same_model, solution_snapshot

__all__ = [
    "DEFAULT_J_TOL",
    "MinTimeResult",
    "MinTimeProblem",
    "plan_min_time",
    "BisectionStep",
    "PolynomialMinTimeResult",
    "BISECTION_OUTCOMES",
    "polynomial_min_time",
    "StartOutcome",
    "TfLowerBound",
    "DEFAULT_STARTS",
    "start_plan",
    "multistart_min_time",
    "tf_lower_bound",
    "rest_to_rest_error",
]

#: J (Eq. 14) by recursion below which a plan counts as rest-to-rest (the paper's optimal plan at 3 s: 6.5e-7)
DEFAULT_J_TOL = 1e-6


def rest_to_rest_error(recursion) -> float:
    """J of Eq. (14) (identity weights) at t0 of a backward recursion: the rest-to-rest error of a plan."""
    if recursion is None or not recursion.ok:
        return float("inf")
    return initial_elastic_cost(*recursion.elastic_error)


@dataclass(frozen=True)
class MinTimeResult(PlannerResult):
    """Outcome of a minimum-time solve (a failure is a status, never raised).

    ``tf`` is the collocation's t_f,min; ``trajectory`` the C2 Hermite
    interpolant of the collocated joint motion at the element boundaries, on [0, tf];
    ``J_recursion`` the rest-to-rest error of the independent re-run (Eq. 14
    by backward recursion along ``trajectory``; the collocation's own J is 0
    by construction); ``constraints`` the fine-grid check with the Ipopt
    multipliers (sensitivity of tf to each limit, s per unit of the
    quantity); ``binding`` the constraint that limits tf (largest
    multiplier).  ``verified``: the solve is optimal, J_recursion <= J_tol and
    the fine-grid check passes.  ``warm_start`` is the plan the solve started
    from; ``seconds`` includes the warm start.  ``J`` and ``J_tilde`` (the
    :class:`~flexopt.planners.result.PlannerResult` contract) are the re-run's J.
    """

    tf: float
    objective: float
    regularisation: float
    smoothness_weight: float
    J_recursion: float
    J_tol: float
    constraints: ConstraintReport | None
    binding: ConstraintRow | None
    tf_at_bound: bool
    build_seconds: float
    solve_seconds: float
    outcome: SolveOutcome
    nfe: int
    ncp: int
    scheme: str
    attempts: int
    warm_start: object = field(repr=False)
    recursion: object = field(repr=False)
    t: np.ndarray = field(repr=False)
    theta: np.ndarray = field(repr=False)
    Q: np.ndarray = field(repr=False)
    method: str = "min-time-collocation"
    solution: dict | None = field(default=None, repr=False)
    starts: tuple = ()
    """:class:`StartOutcome` of every start of :func:`multistart_min_time` (empty for a single solve)."""
    lower_bound: "TfLowerBound | None" = None
    """The free-trajectory lower bound of :func:`tf_lower_bound` (None when not computed)."""

    @property
    def tf_min_lower_bound(self) -> float:
        """The lower bound on t_f,min (s; NaN when none was established)."""
        lb = self.lower_bound
        return float(lb.tf) if lb is not None and lb.bounded else float("nan")

    @property
    def start_spread(self) -> float:
        """(largest - least) verified t_f over the starts, relative to the least (NaN with < 2 verified starts)."""
        v = [st.tf for st in self.starts if st.verified]
        return (max(v) - min(v)) / min(v) if len(v) >= 2 else float("nan")

    @property
    def verified(self) -> bool:
        """Optimal, rest-to-rest by the re-run (J_recursion <= J_tol) and inside the limits on the fine grid."""
        return (self.success and self.J_recursion <= self.J_tol
                and (self.constraints is None or self.constraints.satisfied))

    def record(self) -> dict:
        """Scalars for the study tables: t_f,min, the verdict, the mesh, the fine-grid check's summary."""
        out = {"tf_min": self.tf, "verified": self.verified, "mesh": f"{self.nfe} x {self.ncp} {self.scheme}",
               "tf_min_lower_bound": self.tf_min_lower_bound, "n_starts": len(self.starts),
               "start_spread": self.start_spread,
               "starts": "; ".join(f"{st.label} {st.tf:.4f} s {st.status}{' verified' if st.verified else ''}"
                                   for st in self.starts)}
        out.update(super().record())
        return out

    @property
    def warnings(self):
        """``not_converged`` (Ipopt), ``not_rest_to_rest`` (the re-run's J above J_tol), ``limits_violated``
        (the fine-grid check), ``tf_at_bound`` (t_f on a bound of ``tf_bounds``): values, not prose."""
        from ..diagnostics import LIMITS_VIOLATED, NOT_REST_TO_REST, TF_AT_BOUND, WarningRecord

        w = list(super().warnings)
        if not self.J_recursion <= self.J_tol:
            w.append(WarningRecord(NOT_REST_TO_REST, self.J_recursion if np.isfinite(self.J_recursion) else None,
                                   self.J_tol, f"re-run J = {self.J_recursion:.3g} > {self.J_tol:g}"))
        c = self.constraints
        if c is not None and not c.satisfied:
            w.append(WarningRecord(LIMITS_VIOLATED, c.worst_violation, c.rtol,
                                   f"fine-grid check: {c.binding.name if c.binding else '?'} violated by "
                                   f"{100 * c.worst_violation:.2g} % of its limit"))
        if self.tf_at_bound:
            w.append(WarningRecord(TF_AT_BOUND, self.tf, None, f"t_f = {self.tf:g} s is on a bound of tf_bounds"))
        return tuple(w)

    @property
    def termination_condition(self) -> str:
        """Ipopt's termination condition as Pyomo reports it."""
        return self.outcome.termination_condition


class MinTimeProblem:
    """min t_f + eps R over free rest-to-rest joint motions within path constraints (module docstring).

    Parameters
    ----------
    model : ArmModel
        The planning model.
    theta0, thetaf : array_like (n,)
        Rest positions (Eq. 6).
    constraints : PathConstraints or None
        The limits (default: ``PathConstraints()``, the 10 % deflection limit alone).
    tf_bounds : (float, float)
        Bounds of the t_f variable (s).
    tf_guess : float or None
        Duration of the fixed-t_f warm start (see the module docstring).
    smoothness_weight : float
        eps of the objective (> 0).
    J_tol : float
        Rest-to-rest tolerance of the re-run (``verified``).
    guess_growth : float
        Factor (> 1) by which an infeasible warm-start guess is moved up.
    modal_continuation : bool
        Solve the one-mode-per-link problem first (module docstring).
    continuation_nfe : int or None
        Finite elements of that first solve (default nfe // 2, at least 4: the
        first modes need fewer elements than the locked high modes).
    **options
        :func:`~flexopt.planners.collocation_options` (nfe, ncp, scheme, solver, tol, max_iter,
        ipopt_options, retry, rtol, tee).
    """

    def __repr__(self) -> str:
        lo, hi = self.tf_bounds
        return (f"MinTimeProblem(arm={self.model.arm.name!r}, theta0={short_numbers(self.theta0)}, "
                f"thetaf={short_numbers(self.thetaf)}, tf_bounds=({lo:g}, {hi:g}), tf_guess={self.tf_guess:g})")

    def __init__(self, model, theta0, thetaf, constraints: PathConstraints | None = None,
                 tf_bounds=(0.5, 20.0), tf_guess: float | None = None, smoothness_weight: float = 1e-4,
                 J_tol: float = DEFAULT_J_TOL, guess_growth: float = 1.3, modal_continuation: bool = True,
                 continuation_nfe: int | None = None, **options):
        self.model = model
        self.theta0 = np.atleast_1d(np.asarray(theta0, float))
        self.thetaf = np.atleast_1d(np.asarray(thetaf, float))
        if self.theta0.shape != (model.n,) or self.thetaf.shape != (model.n,):
            raise ValueError(f"theta0 and thetaf need {model.n} joint angles")
        lo, hi = (float(v) for v in tf_bounds)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
            raise ValueError(f"tf_bounds must be 0 < lower < upper, got {tf_bounds!r}")
        self.tf_bounds = (lo, hi)
        self.tf_guess = float(tf_guess) if tf_guess is not None else min(hi, 1.5 * lo + 1.0)
        if not (lo <= self.tf_guess <= hi):
            raise ValueError(f"tf_guess {self.tf_guess} must lie within tf_bounds {tf_bounds}")
        self.constraints = PathConstraints() if constraints is None else constraints
        self.constraints.bounds(model)  # shape errors now
        self.smoothness_weight = float(smoothness_weight)
        if not (np.isfinite(self.smoothness_weight) and self.smoothness_weight > 0):
            raise ValueError(f"smoothness_weight must be > 0, got {smoothness_weight!r}")
        self.J_tol = float(J_tol)
        if not self.J_tol > 0:
            raise ValueError(f"J_tol must be > 0, got {J_tol!r}")
        if not guess_growth > 1:
            raise ValueError(f"guess_growth must be > 1, got {guess_growth!r}")
        self.guess_growth = float(guess_growth)
        self.modal_continuation = bool(modal_continuation)
        self.continuation_nfe = None if continuation_nfe is None else int(continuation_nfe)
        if self.continuation_nfe is not None and self.continuation_nfe < 1:
            raise ValueError(f"continuation_nfe must be >= 1, got {continuation_nfe!r}")
        options = dict(options)
        options.setdefault("tol", 1e-6)
        options["ipopt_options"] = {"mu_strategy": "adaptive", **(options.get("ipopt_options") or {})}
        self.options = collocation_options()(options)

        D = self.thetaf - self.theta0
        self._jerk_norm = 720.0 * max(float(D @ D), 1e-12)

    @property
    def tf_ref(self) -> float:
        """t_ref of the objective t_f / t_ref + eps R (s): ``tf_guess``, whatever the start."""
        return self.tf_guess

    @property
    def with_u(self) -> bool:
        """True when the Eq. (10) torques are variables (a torque or torque-rate limit)."""
        return self.constraints.needs_torque

    def recursion(self, trajectory):
        """Backward recursion (Eq. 11-12) along a joint trajectory, at the problem's tolerance."""
        return backward_recursion(self.model, trajectory, rtol=self.options.rtol, atol=recursion_atol(self.options))

    # -- warm start -------------------------------------------------------------
    def fixed_tf_problem(self, tf: float) -> FreeTrajectoryProblem:
        """The fixed-t_f warm-start problem: min J + eps R over free motions within the same constraints."""
        o = dict(self.options)
        return FreeTrajectoryProblem(self.model, self.theta0, self.thetaf, tf, constraints=self.constraints, **o)

    def warm_start(self, tf: float | None = None):
        """Solve :meth:`fixed_tf_problem` from ``tf`` (default ``tf_guess``) upward until it is optimal.

        Returns (result, tried) with ``tried`` the list of (tf, status); the
        result is the last one tried when none is optimal.
        """
        tf = self.tf_guess if tf is None else float(tf)
        tried = []
        res = None
        while True:
            res = self.fixed_tf_problem(tf).solve()
            tried.append((tf, res.status))
            if res.success or tf >= self.tf_bounds[1]:
                return res, tried
            tf = min(tf * self.guess_growth, self.tf_bounds[1])

    # -- model ------------------------------------------------------------------
    def _guess(self, init):
        traj = getattr(init, "trajectory", None)
        if not isinstance(traj, JointTrajectory):
            raise ValueError("init must be a result with a JointTrajectory 'trajectory'")
        rec = getattr(init, "recursion", None)
        if (rec is None or not getattr(rec, "ok", False) or rec.trajectory is not traj
                or not same_model(getattr(rec, "model", None), self.model)):
            rec = self.recursion(traj)
        return traj, rec

    def build(self, init) -> pyo.ConcreteModel:
        """The discretised Pyomo model (module docstring), initialised from a plan ``init`` (tf = its duration)."""
        import pyomo.dae as dae
        import pyomo.environ as pyo

        traj, rec = self._guess(init)
        o = self.options
        model = self.model
        n, ne = model.n, model.ne
        lo, hi = self.tf_bounds
        T0 = float(np.clip(traj.duration, lo, hi))
        m = pyo.ConcreteModel(name="flexopt_min_time")
        m.s = dae.ContinuousSet(bounds=(0.0, 1.0))
        m.tf = pyo.Var(bounds=(lo, hi), initialize=T0)
        add_joint_motion(m, n)
        add_elastic_states(m, ne)
        if self.with_u:
            add_torque_vars(m, n)
        add_quadrature_state(m, "r")
        discretize(m, o.nfe, o.ncp, o.scheme)
        fix_unused_derivatives(m, m.dQds, m.ddQds, m.drds)
        add_joint_kinematics(m, m.tf)
        add_elastic_dynamics(m, model, m.tf, lambda s: ([m.th[k, s] for k in range(n)],
                                                        [m.dth[k, s] for k in range(n)],
                                                        [m.ddth[k, s] for k in range(n)]), self.with_u)
        rest0 = model.static_equilibrium(self.theta0)
        add_terminal_rest(m, model.static_equilibrium(self.thetaf))
        m.rest0 = pyo.ConstraintList()  # elastic rest at t0 (Eq. 7, at the static equilibrium): J = 0 exactly
        for i in m.I:
            m.rest0.add(m.Q[i, m.s_first] == float(rest0[i]))
            m.rest0.add(m.dQ[i, m.s_first] == 0.0)
        add_joint_rest(m, self.theta0, self.thetaf)
        add_path_constraints(m, model, self.constraints, m.tf, joint_point(m, n, ne, self.with_u))
        inv = 1.0 / self._jerk_norm
        add_quadrature(m, "r", lambda m, s: inv * sum(m.jerk[k, s] ** 2 for k in m.Kq))
        pts = np.array(sorted(m.s))
        jerk_s = initialise_joint_motion(m, traj, T0)
        initialise_elastic(m, rec, rec.t0, rec.tf - rec.t0)
        initialise_quadrature(m, "r", pts, np.sum(jerk_s**2, axis=1) / self._jerk_norm)
        load_snapshot(m, matching_snapshot(init, o, T0, model))  # same mesh: the solved values themselves
        # objective = (tf + eps t_ref R) / t_ref with t_ref = tf_guess: a constant of the PROBLEM, not of the
        # start (with the start's duration every start minimised another objective, and reached another t_f)
        m.scale = self.tf_ref
        m.cost = pyo.Objective(expr=m.tf * (1.0 / self.tf_ref) + self.smoothness_weight * m.r[m.s_last])
        return m

    # -- solve ------------------------------------------------------------------
    def _attempt(self, init):
        t0 = time.perf_counter()
        m = self.build(init)
        t1 = time.perf_counter()
        out = solve(m, solver=self.options.solver, options=ipopt_options(self.options), tee=self.options.tee)
        return m, out, t1 - t0, time.perf_counter() - t1

    def reduced_problem(self) -> "MinTimeProblem | None":
        """The same problem for the arm with one mode per link (modal continuation), None if it is that arm."""
        if all(k <= 1 for k in self.model.modes):
            return None
        from ..model.dynamics import ArmModel

        reduced = ArmModel(self.model.arm.with_modes(1))
        opts = dict(self.options)
        opts["nfe"] = self.continuation_nfe or max(4, self.options.nfe // 2)
        return MinTimeProblem(reduced, self.theta0, self.thetaf, self.constraints, tf_bounds=self.tf_bounds,
                              tf_guess=self.tf_guess, smoothness_weight=self.smoothness_weight, J_tol=self.J_tol,
                              guess_growth=self.guess_growth, modal_continuation=False, **opts)

    def solve(self, init=None) -> MinTimeResult:
        """Solve from ``init`` or from a fixed-t_f warm start, with the strategy of the module docstring."""
        start = time.perf_counter()
        if init is None:
            init, _ = self.warm_start()
        start_plan = init
        red = self.reduced_problem() if self.modal_continuation and not isinstance(init, MinTimeResult) else None
        if red is not None:
            sub = red.solve(init)
            if sub.success:
                init = sub
        m, out, tb, ts = self._attempt(init)
        attempts = 1
        if not out.ok and self.options.retry:
            T_next = min(float(start_plan.trajectory.duration) * self.guess_growth, self.tf_bounds[1])
            init2, _ = self.warm_start(T_next)
            m2, out2, tb2, ts2 = self._attempt(init2)
            attempts, tb, ts = 2, tb + tb2, ts + ts2
            if out2.ok or out.status not in ("optimal", "max_iterations"):
                m, out, init = m2, out2, init2
        return self._result(m, out, tb, ts, time.perf_counter() - start, attempts, init)

    def _result(self, m, out, tb, ts, seconds, attempts, init) -> MinTimeResult:
        import pyomo.environ as pyo

        n, ne = self.model.n, self.model.ne
        pts, Q, dQ = grid_values(m, ne)
        _, th, dth, ddth = joint_values(m, n)
        T = float(pyo.value(m.tf))
        finite = np.isfinite(T) and T > 0 and all(np.all(np.isfinite(a)) for a in (th, dth, ddth))
        if finite:
            fe = element_boundaries(m, pts)
            traj = hermite_trajectory(T * pts[fe], th[fe], dth[fe], ddth[fe], name="min-time")
        else:
            T = float(init.trajectory.duration)
            traj = init.trajectory
        rec = self.recursion(traj)
        check = check_constraints(self.model, rec, self.constraints)
        if check is not None:
            check = check.with_multipliers(constraint_multipliers(m, m.scale))
        lo, hi = self.tf_bounds
        o = self.options
        return MinTimeResult(
            status=out.status, message=out.message, J=rest_to_rest_error(rec), J_tilde=rest_to_rest_error(rec), tf=T,
            objective=float(pyo.value(m.cost)) * m.scale, regularisation=float(pyo.value(m.r[m.s_last])),
            smoothness_weight=self.smoothness_weight, trajectory=traj, J_recursion=rest_to_rest_error(rec),
            J_tol=self.J_tol, constraints=check, binding=check.binding if check is not None else None,
            tf_at_bound=bool(min(T - lo, hi - T) <= 1e-6 * hi), iterations=out.iterations, build_seconds=tb,
            solve_seconds=ts, seconds=seconds, outcome=out, nfe=o.nfe, ncp=o.ncp, scheme=o.scheme,
            attempts=attempts, warm_start=init, recursion=rec, t=T * pts, theta=th, Q=Q,
            solution=solution_snapshot(m),
        )


def plan_min_time(model, theta0, thetaf, constraints: PathConstraints | None = None, init=None,
                  **kw) -> MinTimeResult:
    """One-line minimum-time solve: ``MinTimeProblem(model, theta0, thetaf, constraints, **kw).solve(init)``."""
    return MinTimeProblem(model, theta0, thetaf, constraints, **kw).solve(init)


# ----------------------------------------------------------------------------- one answer: multi-start and a bound
@dataclass(frozen=True)
class StartOutcome:
    """One start of :func:`multistart_min_time`: what it started from and where its mesh refinement ended."""

    label: str
    tf: float
    objective: float
    status: str
    verified: bool
    mesh: str
    seconds: float


def start_plan(problem: MinTimeProblem, label: str):
    """The initial plan named ``label`` (one of :data:`DEFAULT_STARTS`) for a minimum-time problem."""
    if label == "fixed-tf":
        return problem.warm_start()[0]
    if label == "fixed-tf-short":
        return problem.warm_start(max(0.8 * problem.tf_guess, problem.tf_bounds[0]))[0]
    if label == "eq15":
        return OptimalPlanProblem(problem.model, problem.theta0, problem.thetaf, problem.tf_guess, 5,
                                  rtol=GN_RTOL, atol=GN_ATOL).solve(method="gauss-newton")
    raise ValueError(f"unknown start {label!r}; known: {DEFAULT_STARTS}")


@dataclass(frozen=True)
class TfLowerBound:
    """The free-trajectory lower bound on t_f,min (:func:`tf_lower_bound`).

    At a duration just below t_f,min the fixed-t_f free-trajectory problem with the same limits as hard
    constraints (:class:`~flexopt.planners.free_trajectory.FreeTrajectoryProblem`, min J + eps R, eps
    small) is solved from the min-time plan time-scaled to it; ``tried`` holds (t_f, J by the re-run,
    fine-grid check passed, status).  ``tf`` is that duration when the least J within the limits stayed
    above ``J_tol`` (no rest-to-rest motion found: ``bounded``); when a rest-to-rest motion within the
    limits WAS found there, ``bounded`` is False and ``shorter_found`` holds its duration (the
    minimum-time answer was a local one).  The bound is numerical: the NLP's optimum is local and the
    mesh is finite, so it is evidence, not a certificate.
    """

    tf: float
    bounded: bool
    shorter_found: float
    J_tol: float
    tried: tuple
    seconds: float


def tf_lower_bound(problem: MinTimeProblem, result: MinTimeResult, fraction: float = 0.99,
                   jerk_weight: float = 1e-6) -> TfLowerBound:
    """Test t_f = fraction x t_f,min for a rest-to-rest motion within the limits (see :class:`TfLowerBound`).

    None found: t_f,min is within (1 - fraction) of the least duration the problem admits near this
    plan (the gap).  One found: the answer was a local one (``shorter_found``).
    """
    t0 = time.perf_counter()
    T = float(fraction) * float(result.tf)
    prob = FreeTrajectoryProblem(problem.model, problem.theta0, problem.thetaf, T, constraints=problem.constraints,
                                 jerk_weight=jerk_weight, **dict(problem.options))
    res = prob.solve(result)
    chk = res.constraints
    ok_limits = chk is None or chk.satisfied
    J = float(res.J_recursion)
    found = bool(res.success and J <= problem.J_tol and ok_limits)
    return TfLowerBound(float("nan") if found else T, not found, T if found else float("nan"), problem.J_tol,
                        ((T, J, bool(ok_limits), res.status),), time.perf_counter() - t0)


def multistart_min_time(make_problem, starts=DEFAULT_STARTS, nfe: int = 20, max_nfe: int = 80,
                        J_tol: float = DEFAULT_J_TOL, lower_bound: bool = True, on_start=None):
    """t_f,min from several starts (:data:`DEFAULT_STARTS`), each mesh-refined; the best verified one, with a bound.

    Every start minimises the same objective (t_f / tf_ref + eps R, ``tf_ref`` a constant of the
    problem), so their optima compare: the answer is the verified result of least objective, and
    ``result.starts`` lists every start's (:class:`StartOutcome`), so that a reader sees whether they
    agree (``start_spread``).  With ``lower_bound``, :func:`tf_lower_bound` tests t_f just below the
    answer (``result.lower_bound``).  Returns the :class:`~flexopt.planners.mesh.MeshRefinement` of the
    best start, its ``result`` carrying ``starts`` and ``lower_bound``.
    """
    base = make_problem(int(nfe))
    outcomes, refs = [], []
    for label in starts:
        t = time.perf_counter()
        init = start_plan(base, label)
        ref = refine_mesh(make_problem, nfe=int(nfe), max_nfe=int(max_nfe), J_tol=J_tol, init=init)
        r = ref.result
        outcomes.append(StartOutcome(label, float(r.tf), float(r.objective), r.status, bool(r.verified), ref.mesh,
                                     time.perf_counter() - t))
        refs.append(ref)
        if on_start is not None:
            on_start(outcomes[-1])
    order = sorted(range(len(refs)), key=lambda i: (not outcomes[i].verified, outcomes[i].objective))
    best = refs[order[0]]
    res = replace(best.result, starts=tuple(outcomes))
    if lower_bound and res.verified:
        res = replace(res, lower_bound=tf_lower_bound(make_problem(best.nfe), res))
    return replace(best, result=res)


# ----------------------------------------------------------------------------- polynomial cross-check
@dataclass(frozen=True)
class BisectionStep:
    """One t_f tried by :func:`polynomial_min_time`: the plan's J (recursion), worst relative violation on the
    fine grid, the optimiser's status and whether the point counts as feasible."""

    tf: float
    feasible: bool
    J: float
    worst_violation: float
    status: str
    n_recursions: int
    seconds: float


#: how the bisection ended (``PolynomialMinTimeResult.search``) and the planner status it maps to
BISECTION_OUTCOMES = {"bracketed": "converged", "feasible_at_lower_bound": "converged", "no_feasible_tf": "infeasible"}


@dataclass(frozen=True)
class PolynomialMinTimeResult(PlannerResult):
    """t_f,min of the Eq. (15) polynomial planner by bisection (see :func:`polynomial_min_time`).

    ``tf`` is the smallest feasible t_f found (NaN when none is feasible up to
    the bracket's top), ``tf_infeasible`` the largest infeasible one below it
    (the bracket ``[tf_infeasible, tf]`` has width <= ``tf_tol`` when
    bracketed); ``plan`` the feasible plan at ``tf`` (the last plan tried when
    none is feasible).  ``search`` (a value of :data:`BISECTION_OUTCOMES`):
    "bracketed", "feasible_at_lower_bound" (t_f,min <= the bracket's lower end)
    or "no_feasible_tf"; ``status`` is "converged" for the first two, "infeasible"
    for the last (the limits cannot be met up to the top of the bracket: a
    finding, not an error).  ``J``, ``trajectory``: those of ``plan``.
    """

    search: str
    tf: float
    tf_infeasible: float
    plan: PlanResult | None = field(repr=False)
    steps: tuple[BisectionStep, ...] = field(repr=False)
    m: int
    J_tol: float
    method: str = "min-time-polynomial"

    @property
    def success(self) -> bool:
        """True when a feasible t_f was found (bracketed, or feasible at the lower end)."""
        return self.status == "converged"

    @property
    def verified(self) -> bool:
        """A feasible plan: J by recursion <= J_tol and the fine-grid check passes (how the bisection decides)."""
        return self.success and self.plan is not None

    @property
    def constraints(self) -> ConstraintReport | None:
        """The fine-grid check of the plan at t_f,min."""
        return self.plan.constraints if self.plan is not None else None

    @property
    def recursion(self):
        """The backward recursion of the plan at t_f,min."""
        return self.plan.recursion if self.plan is not None else None

    def record(self) -> dict:
        """Scalars for the study tables: t_f,min, the bracket, the fine-grid check's summary."""
        out = {"tf_min": self.tf, "tf_infeasible": self.tf_infeasible, "verified": self.verified,
               "n_bisection_steps": len(self.steps)}
        out.update(super().record())
        return out

    @property
    def warnings(self):
        """``not_converged`` when no feasible t_f was found, ``tf_at_bound`` when t_f,min is at the bracket's
        lower end."""
        from ..diagnostics import TF_AT_BOUND, WarningRecord

        w = tuple(super().warnings)
        if self.search == "feasible_at_lower_bound":
            w += (WarningRecord(TF_AT_BOUND, self.tf, self.tf,
                                f"feasible at the bracket's lower end t_f = {self.tf:g} s: t_f,min may be lower"),)
        return w


def _poly_result(search, tf, tf_inf, plan, steps, m, J_tol, seconds) -> PolynomialMinTimeResult:
    status = BISECTION_OUTCOMES[search]
    msg = {"bracketed": f"t_f,min in ({tf_inf:.6g}, {tf:.6g}] s",
           "feasible_at_lower_bound": f"feasible at the lower end t_f = {tf:.6g} s",
           "no_feasible_tf": f"no feasible t_f up to {tf_inf:.6g} s"}[search]
    J = float(plan.J) if plan is not None else float("nan")
    return PolynomialMinTimeResult(status, msg, J, J, plan.trajectory if plan is not None else None,
                                   sum(st_.n_recursions for st_ in steps), float(seconds), search, float(tf),
                                   float(tf_inf), plan, tuple(steps), int(m), float(J_tol))


def polynomial_min_time(model, theta0, thetaf, constraints: PathConstraints | None = None, m: int = 5,
                        tf_bracket=(2.0, 6.0), tf_tol: float = 0.01, J_tol: float = DEFAULT_J_TOL,
                        method: str = "least-squares", penalty_weight: float = 1e3, maxiter: int | None = 40,
                        max_expand: int = 4, **kw) -> PolynomialMinTimeResult:
    """Bisection over t_f with the Eq. (15) planner: the smallest t_f whose optimal plan is feasible.

    At every t_f the plan minimises J + P (constraint penalty,
    :class:`~flexopt.planners.OptimalPlanProblem`) from the B of the nearest
    feasible plan (B lives in normalised time).  Feasible: J by recursion <=
    ``J_tol`` and the fine-grid check passes.  The upper end of
    ``tf_bracket`` is moved up (x1.5, at most ``max_expand`` times) until it is
    feasible; a feasible lower end ends the search there.  Other keywords go to
    :class:`~flexopt.planners.OptimalPlanProblem`.
    """
    constraints = PathConstraints() if constraints is None else constraints
    start = time.perf_counter()
    lo, hi = (float(v) for v in tf_bracket)
    if not (0 < lo < hi):
        raise ValueError(f"tf_bracket must be 0 < lower < upper, got {tf_bracket!r}")
    steps: list[BisectionStep] = []
    B_best = None

    def attempt(tf, B0):
        t = time.perf_counter()
        prob = OptimalPlanProblem(model, theta0, thetaf, tf, m, constraints=constraints,
                                  penalty_weight=penalty_weight, **kw)
        target = 0.1 * J_tol  # J + P this small: rest-to-rest and (almost) inside, the fine grid decides
        plan = prob.solve(method, B0=B0, maxiter=maxiter, target=target)
        if B0 is not None and plan.J > J_tol:  # a bad warm start? try from the quintic as well
            p2 = prob.solve(method, maxiter=maxiter, target=target)
            if p2.J + p2.penalty < plan.J + plan.penalty:
                plan = p2
        chk = plan.constraints
        worst = chk.worst_violation if chk is not None else float("inf")
        ok = plan.recursion.ok and plan.J <= J_tol and chk is not None and chk.satisfied
        steps.append(BisectionStep(tf, bool(ok), plan.J, worst, plan.status, plan.n_recursions,
                                   time.perf_counter() - t))
        return ok, plan

    ok_hi, plan_hi = attempt(hi, None)
    expand = 0
    while not ok_hi and expand < max_expand:
        lo, hi = hi, hi * 1.5
        ok_hi, plan_hi = attempt(hi, plan_hi.B)
        expand += 1
    if not ok_hi:
        return _poly_result("no_feasible_tf", float("nan"), hi, plan_hi, steps, m, J_tol, time.perf_counter() - start)
    B_best = plan_hi.B
    ok_lo, plan_lo = attempt(lo, B_best)
    if ok_lo:
        return _poly_result("feasible_at_lower_bound", lo, float("nan"), plan_lo, steps, m, J_tol,
                            time.perf_counter() - start)
    best = plan_hi
    while hi - lo > tf_tol:
        mid = 0.5 * (lo + hi)
        ok, plan = attempt(mid, B_best)
        if ok:
            hi, best, B_best = mid, plan, plan.B
        else:
            lo = mid
    return _poly_result("bracketed", hi, lo, best, steps, m, J_tol, time.perf_counter() - start)
