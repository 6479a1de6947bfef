"""The robust (ensemble) plan by multi-scenario direct collocation: the cross-check of :mod:`~flexopt.planners.robust`.

:class:`~flexopt.planners.robust.RobustPlanProblem` shoots over Eq. (15): each
trial B costs one backward recursion and one closed loop per plant, and its
gradient is a forward difference.  Here the same problem is transcribed whole
(pyomo.dae, Ipopt), the multi-scenario pattern of rockit's
``robust_optimal_control`` example: K plant copies that SHARE the decision
Theta_d(t), Q_d(t), u_ff(t) and each follow their own dynamics under the same
controller.

Transcription
-------------
Two ``ContinuousSet``: ``m.s`` in [0, 1] over the motion (t = t0 + T s,
T = t_f - t0) and ``m.w`` in [0, 1] over the residual window (t = t_f + W w,
W = ``window``), each discretised by ``dae.collocation`` (``nfe`` and
``window_nfe`` elements, ``ncp`` points, ``scheme``; Gauss-Legendre by
default, see :mod:`~flexopt.planners.collocation`).

Shared (the blocks of :mod:`~flexopt.planners.collocation`, unchanged):
``beta`` (Eq. 15 in :func:`~flexopt.planners.shooting.search_basis`
coordinates) -> Theta_d(s); the planning model's ``Q, dQ`` with Eq. (11) at
the collocation points and the terminal rest Eq. (12); the feedforward
``u[k, s]`` of Eq. (10) (:func:`~flexopt.planners.collocation.add_elastic_dynamics`
with the torque rows); with a torque term the quadrature ``z``.

Per plant p of the ensemble (``perturbed_model`` of the nominal model):
the full state ``q[p, j, s]``, ``v[p, j, s]`` (j < N) with chained
first-order derivatives ``dqds``, ``dvds`` on the motion, and ``qw``, ``vw``,
``dqdw``, ``dvdw`` on the window, joined by continuity at t_f.  At every
collocation point the plant's generated equations
(:func:`~flexopt.planners.collocation.generated_rows` with ``full=True``: M_p
and h_p of the ONE generated model, traced with shared subexpressions)

    M_p(q) q'' + h_p(q, q') + D_p q' + K_p q = W (u_ff + Kp(t) (Theta_d - theta) + Kd(t) (Theta_d' - theta'))

with continuous PD (no zero-order hold; ``gain.at(t)`` evaluated at the
point, so scheduled gains work), starting at rest at Theta_0 (Q at the
plant's static equilibrium, no initial errors).  On the window Theta_d =
Theta_f, Theta_d' = 0 and u_ff = the planning model's rest torque at Theta_f
(0 without gravity), as the sampled loop holds them.  The residual of plant p
is the Expression ``J[p]``, the collocation quadrature of the window
(:func:`quadrature_weights`: Gauss-Legendre weights on the collocation points),

    J_p = (1/W) int_{t_f}^{t_f+W} |tip_p(t) - tip_d|^2 dt / (1 mm)^2

with tip_d the planning model's tip at its rest state Q_eq(Theta_f) (0
without gravity): the shooting objective's J_p with continuous control and
the window integral in place of its sample mean.

Objective: ``statistic = "mean"``: sum_p w_p J_p; plus ``torque_weight`` times the quadrature of
(1/T) int sum_k (u_ff,k / u_max,k)^2 dt (Sec. 4.2's term on u_ff) and, with a
soft torque bound (``u_limit``/``u_limit_ratio``), ``limit_weight`` times the
quadrature of sum_k (|u_k| / u_limit_k - 1)_+^2 (the shooting's squared
excess, C1, as an NL conditional expression).  Divided by its
value at the start so that Ipopt sees O(1).

Start and cross-check figures
-----------------------------
The start is the nominal optimal plan (Eq. 16 by least squares, as the
shooting planner starts) or ``init``'s B; the plant copies start from
continuous closed-loop simulations of that plan
(:func:`~flexopt.simulation.closed_loop.simulate`, ``sample_period=None``),
so Ipopt starts on (the discretisation of) a feasible trajectory.  The result
holds the collocation's own ``J_robust`` and per-plant values, and the
re-evaluation of the returned B by the shooting objective with continuous
control (:class:`~flexopt.planners.robust.RobustPlanProblem` with
``SimulationOptions(sample_period=None, t_after=window)``, the window sampled
every ``eval_period``): ``J_robust_shooting``; their difference is the
discretisation gap.  ``J_robust_start`` is the shooting value at the start.

Solve
-----
:meth:`RobustCollocationProblem.build_feasible` builds the model and first
solves the square system with beta fixed (the discretised closed loops of the
start plan; two Newton iterations from the simulations), then frees beta.
Ipopt starts with zero constraint multipliers (``constr_mult_init_max = 0``,
overridable): the Lagrangian Hessian is then the objective's, positive
semi-definite.  With Ipopt's least-squares multiplier estimate the first
Hessians are indefinite and Ipopt crawls under a large regularisation
(measured: from the nominal optimal plan, 60 iterations without progress,
against 14 iterations to the optimum with zero multipliers).  The residual and
torque integrals are direct interpolatory quadratures on the collocation points
(:func:`quadrature_weights`), not quadrature states: with a state dr/dw =
|e|^2 the objective is linear in r, the curvature only comes with the
multipliers and the first steps leave the feasible set by orders of magnitude.
Neither start is always right: from the quintic (a large residual) zero
multipliers end in a restoration failure where the estimate converges (22
iterations, one exact plant).  So on failure the solve is retried once from
the same start with Ipopt's estimate (``constr_mult_init_max = 1000``).

The worst case (``statistic = "worst"``) is not offered: its epigraph form
(min sw subject to sw >= J_p) has a linear objective, so with zero initial
multipliers the Lagrangian Hessian has no curvature in beta (measured: a first
step of 1e11, then a crawl far from feasibility) and with Ipopt's estimates
it crawls as above.  It needs a warm start of the epigraph multipliers at the
ensemble weights (Lagrangian Hessian = the mean's), not done yet.  The
build still contains the epigraph (``m.sw``, ``m.epi``) for that work.

Not transcribed: joint friction (rejected: the plant copies have none),
sampling, noise and initial errors (the ensemble's plants have none).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # Pyomo is imported by the functions that build models
    import pyomo.environ as pyo

from ..control.recursion import backward_recursion
from ..diagnostics import OptionError
from ..simulation.closed_loop import SimulationOptions
from ..solvers import SolveOutcome, solve
from ..trajectories import PolynomialFamily
from .collocation import (add_elastic_dynamics, add_elastic_states,
                          add_terminal_rest, add_torque_vars, collocation_options, discretize, fix_unused_derivatives,
                          generated_rows, initialise_elastic, ipopt_options, plan_status)
from .cost import initial_elastic_cost
from .options import COLLOCATED_STATISTICS
from .result import PlannerResult
from .robust import STATISTICS, Ensemble, RobustPlanProblem
from .shooting import search_basis

__all__ = ["RobustCollocationProblem", "RobustCollocationResult", "COLLOCATED_STATISTICS", "quadrature_weights"]


MM2 = 1e6  # (1 mm)^-2 in m^-2


@dataclass(frozen=True)
class RobustCollocationResult(PlannerResult):
    """Outcome of the multi-scenario collocation (the PlannerResult contract; a failure is a status).

    ``J``, ``J_tilde``: Eq. (14) of the plan on its planning model by backward
    recursion (as :class:`~flexopt.planners.robust.RobustPlanResult`).
    ``J_robust``: the collocation's own statistic (mm^2, torque terms
    included), ``per_plant`` its J_p (mm^2); ``J_robust_shooting`` and
    ``per_plant_shooting`` the same B re-evaluated by the shooting objective
    with continuous control; ``gap`` = J_robust / J_robust_shooting - 1 (the
    discretisation error); ``J_robust_start`` the shooting value at the start
    plan.  ``per_plant_mm`` the shooting RMS residual tip of each plant (mm).
    """

    B: np.ndarray = None
    recursion: object = field(default=None, repr=False)
    statistic: str = "mean"
    J_robust: float = float("nan")
    J_robust_shooting: float = float("nan")
    J_robust_start: float = float("nan")
    gap: float = float("nan")
    per_plant: np.ndarray = field(default=None, repr=False)
    per_plant_shooting: np.ndarray = field(default=None, repr=False)
    per_plant_mm: np.ndarray = field(default=None, repr=False)
    torque_term: float = 0.0
    build_seconds: float = 0.0
    solve_seconds: float = 0.0
    start_seconds: float = 0.0
    check_seconds: float = 0.0
    outcome: SolveOutcome = field(default=None, repr=False)
    nfe: int = 0
    window_nfe: int = 0
    ncp: int = 0
    scheme: str = ""
    n_plants: int = 0
    attempts: int = 0
    m: int = 5
    method: str = "robust-collocation"
    solver_exit: str = ""
    termination_condition: str = ""


class RobustCollocationProblem:
    """min over B of the ensemble statistic of the continuous closed loop, by collocation (module docstring).

    Parameters
    ----------
    model, theta0, thetaf, tf, m, ensemble, gain
        As :class:`~flexopt.planners.robust.RobustPlanProblem` (``gain``: ``at(t)``).
    window : float
        Residual window after t_f (s).
    statistic, feedforward, torque_weight, u_max, u_limit, u_limit_ratio, limit_weight
        As :class:`~flexopt.planners.robust.RobustPlanProblem`.
    window_nfe : int or None
        Finite elements on the window (default: nfe scaled by window / T, at least 4).
    eval_period : float
        Output period (s) of the continuous closed loops (start guess, re-evaluation).
    sim_rtol, sim_atol : float
        Their integration tolerances.
    **options
        :func:`~flexopt.planners.collocation.collocation_options` (nfe, ncp, scheme, solver, tol,
        max_iter, ipopt_options, retry, rtol, atol, tee).
    """

    def __init__(self, model, theta0, thetaf, tf: float, m: int, ensemble: Ensemble, gain, window: float = 1.0,
                 statistic: str = "mean", feedforward: str = "nominal", torque_weight: float = 0.0, u_max=None,
                 u_limit=None, u_limit_ratio: float | None = None, limit_weight: float = 1e3,
                 window_nfe: int | None = None, eval_period: float = 1e-3, sim_rtol: float = 1e-8,
                 sim_atol: float = 1e-10, **options):
        if statistic not in STATISTICS:
            raise OptionError("statistic", f"statistic must be one of {STATISTICS}, got {statistic!r}",
                              " or ".join(STATISTICS))
        if statistic not in COLLOCATED_STATISTICS:
            raise OptionError("statistic", "the robust collocation transcribes the "
                              f"{' and '.join(COLLOCATED_STATISTICS)} statistic only, got {statistic!r} "
                              "(see the module docstring)",
                              " or ".join(COLLOCATED_STATISTICS))
        if not (float(window) > 0):
            raise OptionError("window", f"window must be > 0 s, got {window!r}", "a duration > 0 (s)")
        self.model = model
        self.family = PolynomialFamily(theta0, thetaf, tf, m)
        self.ensemble = ensemble
        self.gain = gain
        self.window = float(window)
        self.statistic = statistic
        options = dict(options)
        self._user_ipopt = dict(options.get("ipopt_options") or {})
        options["ipopt_options"] = {"constr_mult_init_max": 0.0, **self._user_ipopt}
        self.options = collocation_options()(options)
        o = self.options
        self.window_nfe = int(window_nfe) if window_nfe is not None else max(4, int(round(o.nfe * self.window
                                                                                         / self.family.T)))
        if self.window_nfe < 1:
            raise OptionError("window_nfe", f"window_nfe must be >= 1, got {window_nfe!r}", "an integer >= 1")
        self.eval_options = SimulationOptions(sample_period=None, t_after=self.window, output_period=float(eval_period),
                                              rtol=float(sim_rtol), atol=float(sim_atol))
        atol = o.rtol * 1e-2 if o.atol is None else float(o.atol)
        # the shooting objective with continuous control: the plan model, torque terms and plants of the check
        self.shooting = RobustPlanProblem(model, theta0, thetaf, tf, m, ensemble, gain, self.eval_options,
                                          statistic=statistic, feedforward=feedforward, torque_weight=torque_weight,
                                          u_max=u_max, u_limit=u_limit, u_limit_ratio=u_limit_ratio,
                                          limit_weight=limit_weight, stride=1, rtol=o.rtol, atol=atol)
        self.plan_model = self.shooting.plan_model
        self.torque_weight = self.shooting.torque_weight
        self.u_max = self.shooting.u_max
        self.limit_weight = float(limit_weight)
        self.plants = [pm for _, pm in self.shooting.plants]
        for pm in self.plants:
            if np.any(pm.joint_friction(np.ones(pm.N)) != 0.0):
                raise OptionError("plant", "the robust collocation does not transcribe joint friction",
                                  "plants without joint friction")

    @property
    def T(self) -> float:
        """Motion duration t_f - t_0."""
        return self.family.T

    @property
    def with_limit(self) -> bool:
        """True when the soft torque bound is in the objective."""
        return self.shooting.u_limit is not None or self.shooting.u_limit_ratio is not None

    # -- start ------------------------------------------------------------------
    def start_plan(self, init=None) -> np.ndarray:
        """B of the start: ``init``'s B (array or result) or the shooting planner's start (the J = 0 plan closest to
        the quintic, :meth:`~flexopt.planners.robust.RobustPlanProblem.start_plan`): both solvers start alike."""
        if init is None:
            return np.asarray(self.shooting.start_plan().B, float)
        B = getattr(init, "B", init)
        return np.asarray(B, float).reshape(self.family.n, self.family.m)

    def _set_limit(self, B0) -> None:
        sh = self.shooting
        if sh.u_limit_ratio is not None:
            rec0 = backward_recursion(self.plan_model, sh.shooting.trajectory(B0), rtol=sh.rtol, atol=sh.atol)
            peak = np.max(np.abs(np.asarray(rec0.desired(sh.torque_times).u_ff, float)), axis=0)
            sh.u_limit = sh.u_limit_ratio * np.maximum(peak, 1e-9)
            sh.clear_memo()

    def _guess(self, B0):
        sh = self.shooting
        sh.clear_memo()
        rec, ok, _, _ = sh.runs(B0)  # the shooting objective's continuous closed loops, kept
        sims = list(getattr(sh, "last_simulations", [])) if rec.ok else []
        sims += [None] * (len(self.plants) - len(sims))
        return _Guess(B0, rec, sims)

    # -- model ------------------------------------------------------------------
    def build(self, guess: "_Guess") -> pyo.ConcreteModel:
        """The discretised Pyomo model (module docstring), initialised from ``guess``."""
        import pyomo.dae as dae
        import pyomo.environ as pyo

        o = self.options
        fam, pm = self.family, self.plan_model
        n, ne, N = pm.n, pm.ne, pm.N
        T, W = self.T, self.window
        P = len(self.plants)
        m = pyo.ConcreteModel(name="flexopt_robust_collocation")
        m.s = dae.ContinuousSet(bounds=(0.0, 1.0))
        m.w = dae.ContinuousSet(bounds=(0.0, 1.0))
        m.Kb = pyo.RangeSet(0, n - 1)
        m.Jb = pyo.RangeSet(0, fam.m - 1)
        m.Pk = pyo.RangeSet(0, P - 1)
        m.Jn = pyo.RangeSet(0, N - 1)
        C = search_basis(fam)
        beta0 = np.linalg.solve(C.T, np.asarray(guess.B, float).T).T
        m.beta = pyo.Var(m.Kb, m.Jb, initialize=lambda m, k, j: float(beta0[k, j]))
        m.B = pyo.Expression(m.Kb, m.Jb, rule=lambda m, k, j: sum(float(C[i, j]) * m.beta[k, i]
                                                                    for i in range(fam.m) if C[i, j] != 0.0))
        add_elastic_states(m, ne)
        add_torque_vars(m, n)
        with_torque = self.torque_weight > 0
        # the plant copies: full states on the motion and on the window, the residual quadratures
        m.q = pyo.Var(m.Pk, m.Jn, m.s, initialize=0.0)
        m.v = pyo.Var(m.Pk, m.Jn, m.s, initialize=0.0)
        m.dqds = dae.DerivativeVar(m.q, wrt=m.s, initialize=0.0)
        m.dvds = dae.DerivativeVar(m.v, wrt=m.s, initialize=0.0)
        m.qw = pyo.Var(m.Pk, m.Jn, m.w, initialize=0.0)
        m.vw = pyo.Var(m.Pk, m.Jn, m.w, initialize=0.0)
        m.dqdw = dae.DerivativeVar(m.qw, wrt=m.w, initialize=0.0)
        m.dvdw = dae.DerivativeVar(m.vw, wrt=m.w, initialize=0.0)
        discretize(m, o.nfe, o.ncp, o.scheme)
        pyo.TransformationFactory("dae.collocation").apply_to(m, wrt=m.w, nfe=self.window_nfe, ncp=o.ncp,
                                                              scheme=o.scheme)
        wpts = sorted(m.w)
        wfe = set(m.w.get_finite_elements())
        wcol = [w for w in wpts if w > wpts[0]] if o.scheme == "LAGRANGE-RADAU" else [w for w in wpts if w not in wfe]
        m.wcolloc = pyo.Set(initialize=wcol, ordered=True)
        fix_unused_derivatives(m, m.dQds, m.ddQds, m.dqds, m.dvds)
        wset = set(wcol)
        for dv in (m.dqdw, m.dvdw):
            for idx in dv:
                if idx[-1] not in wset:
                    dv[idx].fix(0.0)

        # shared: Eq. (11) on the planning model, Eq. (10) into m.u, Eq. (12)
        theta_at = lambda s: fam.theta_expr(float(s), m.B)  # noqa: E731
        add_elastic_dynamics(m, pm, T, theta_at, True)
        add_terminal_rest(m, pm.static_equilibrium(fam.thetaf))
        sw_ = quadrature_weights(m.s, m.colloc)
        ww_ = quadrature_weights(m.w, m.wcolloc)
        tq_cost = 0.0
        if with_torque:
            inv = [1.0 / float(u) ** 2 for u in self.u_max]
            m.torque = pyo.Expression(expr=sum(sw_[s] * sum(inv[k] * m.u[k, s] ** 2 for k in range(n))
                                               for s in m.colloc))
            tq_cost = self.torque_weight * m.torque
        if self.with_limit:
            ul = [float(u) for u in self.shooting.u_limit]

            def over(k, s):  # (|u|/u_limit - 1)_+^2, C1 (as the shooting's squared excess)
                x = m.u[k, s] * (1.0 / ul[k])
                return pyo.Expr_if(IF=x > 1.0, THEN=(x - 1.0) ** 2, ELSE=pyo.Expr_if(IF=x < -1.0, THEN=(x + 1.0) ** 2,
                                                                                     ELSE=0.0))

            m.excess = pyo.Expression(expr=sum(sw_[s] * sum(over(k, s) for k in range(n)) for s in m.colloc))
            tq_cost = tq_cost + self.limit_weight * m.excess

        # the plant copies
        m.pkin = pyo.ConstraintList()
        m.pdyn = pyo.ConstraintList()
        m.J = pyo.Expression(m.Pk)
        u_rest = pm.rest_torque(fam.thetaf)
        tip_d = pm.tip_deflection(pm.static_equilibrium(fam.thetaf))
        s0, s1 = m.s_first, m.s_last
        for p, plant in enumerate(self.plants):
            Jp = 0.0
            Kp_, Dp_ = plant.K, plant.D
            q0 = np.concatenate([fam.theta0, plant.static_equilibrium(fam.theta0)])
            for j in range(N):
                m.q[p, j, s0].fix(float(q0[j]))
                m.v[p, j, s0].fix(0.0)
                m.pkin.add(m.qw[p, j, wpts[0]] == m.q[p, j, s1])  # continuity at t_f
                m.pkin.add(m.vw[p, j, wpts[0]] == m.v[p, j, s1])

            def rows(q, v, acc, u, plant=plant, Kp_=Kp_, Dp_=Dp_):
                Mx, hx = generated_rows(plant, m, q, v, full=True)
                for j in range(N):
                    e = sum(Mx[j, l] * acc[l] for l in range(N)) + hx[j]
                    e = e + sum(float(Kp_[j, l]) * q[l] for l in range(N) if Kp_[j, l] != 0.0)
                    e = e + sum(float(Dp_[j, l]) * v[l] for l in range(N) if Dp_[j, l] != 0.0)
                    m.pdyn.add(e == (u[j] if j < n else 0.0))

            for s in m.colloc:
                t = fam.t0 + T * float(s)
                g = self.gain.at(t)
                th, dth, _ = theta_at(s)
                q = [m.q[p, j, s] for j in range(N)]
                v = [m.v[p, j, s] for j in range(N)]
                acc = [m.dvds[p, j, s] * (1.0 / T) for j in range(N)]
                u = [m.u[k, s] + float(g.Kp[k]) * (th[k] - q[k]) + float(g.Kd[k]) * (dth[k] - v[k]) for k in range(n)]
                for j in range(N):
                    m.pkin.add(m.dqds[p, j, s] == T * m.v[p, j, s])
                rows(q, v, acc, u)
            for w in wcol:
                t = fam.tf + W * float(w)
                g = self.gain.at(t)
                q = [m.qw[p, j, w] for j in range(N)]
                v = [m.vw[p, j, w] for j in range(N)]
                acc = [m.dvdw[p, j, w] * (1.0 / W) for j in range(N)]
                u = [float(u_rest[k]) + float(g.Kp[k]) * (float(fam.thetaf[k]) - q[k]) - float(g.Kd[k]) * v[k]
                     for k in range(n)]
                for j in range(N):
                    m.pkin.add(m.dqdw[p, j, w] == W * m.vw[p, j, w])
                rows(q, v, acc, u)
                Tm = plant.tip_matrix
                err = [sum(float(Tm[i, l]) * q[n + l] for l in range(ne) if Tm[i, l] != 0.0) - float(tip_d[i])
                       for i in range(n)]
                Jp = Jp + (MM2 * ww_[w]) * sum(e ** 2 for e in err)
            m.J[p] = Jp

        weights = self.ensemble.weights
        if self.statistic == "mean":
            stat = sum(float(weights[p]) * m.J[p] for p in range(P))
        else:
            m.sw = pyo.Var(initialize=0.0)
            m.epi = pyo.Constraint(m.Pk, rule=lambda m, p: m.sw >= m.J[p])
            stat = m.sw
        m.tq_cost = pyo.Expression(expr=tq_cost)
        cost = stat + m.tq_cost
        m.stat = pyo.Expression(expr=stat)
        m.total = pyo.Expression(expr=cost)
        self._initialise(m, guess)
        m.scale = max(float(pyo.value(m.total)), 1e-9)
        m.cost = pyo.Objective(expr=cost * (1.0 / m.scale))
        return m

    def _initialise(self, m, guess: "_Guess") -> None:
        import pyomo.environ as pyo

        fam, pm = self.family, self.plan_model
        N = pm.N
        T, W = self.T, self.window
        rec = guess.recursion
        initialise_elastic(m, rec, fam.t0, T, self.u_max if self.torque_weight > 0 else None)
        spts = np.array(sorted(m.s))
        wpts = np.array(sorted(m.w))
        for p, sim in enumerate(guess.sims):
            if sim is None or sim.status != "success":
                continue
            t = sim.t
            Y = np.hstack([sim.theta, sim.Q])
            V = np.hstack([sim.dtheta, sim.dQ])
            A = np.gradient(V, t, axis=0)
            for pts, base, dur, q, v, dq, dv in ((spts, fam.t0, T, m.q, m.v, m.dqds, m.dvds),
                                                  (wpts, fam.tf, W, m.qw, m.vw, m.dqdw, m.dvdw)):
                tt = base + dur * pts
                for j in range(N):
                    yq, yv, ya = (np.interp(tt, t, X[:, j]) for X in (Y, V, A))
                    for r_, s in enumerate(pts):
                        for var, val in ((q, yq[r_]), (v, yv[r_]), (dq, dur * yv[r_]), (dv, dur * ya[r_])):
                            if not var[p, j, s].fixed:
                                var[p, j, s].set_value(float(val))
        if hasattr(m, "sw"):
            m.sw.set_value(max(float(pyo.value(m.J[p])) for p in m.Pk))

    def build_feasible(self, guess: "_Guess") -> pyo.ConcreteModel:
        """:meth:`build`, then the square system with beta fixed solved by Ipopt (the discretised closed loops
        of the start plan): the optimisation starts on a feasible point (``m.square_outcome``, ``m.square_seconds``)."""
        import pyomo.environ as pyo

        m = self.build(guess)
        t0 = time.perf_counter()
        m.beta.fix()
        m.cost.deactivate()
        m.zero = pyo.Objective(expr=0.0)
        opts = ipopt_options(self.options)
        out = solve(m, solver=self.options.solver, options=opts, tee=self.options.tee)
        m.beta.unfix()
        m.del_component(m.zero)
        m.cost.activate()
        if out.ok:  # rescale the objective at the feasible start
            m.scale = max(float(pyo.value(m.total)), 1e-9)
            m.del_component(m.cost)
            m.cost = pyo.Objective(expr=m.total * (1.0 / m.scale))
        m.square_outcome = out
        m.square_seconds = time.perf_counter() - t0
        return m

    # -- solve --------------------------------------------------------------------
    def _solve_with_retry(self, guess: "_Guess"):
        """Solve from ``guess`` with zero initial multipliers; on failure (and ``retry``) once more from the same
        guess with Ipopt's least-squares multiplier estimate (the better outcome is kept).  Returns
        (model, outcome, build s, solve s, attempts)."""
        o = self.options
        tries = [ipopt_options(o)]
        if o.retry and "constr_mult_init_max" not in (self._user_ipopt or {}):
            tries.append({**tries[0], "constr_mult_init_max": 1e3})
        best, tb, ts = None, 0.0, 0.0
        for i, opts in enumerate(tries):
            t0 = time.perf_counter()
            m = self.build_feasible(guess)
            t1 = time.perf_counter()
            out = solve(m, solver=o.solver, options=opts, tee=o.tee)
            tb, ts = tb + (t1 - t0), ts + (time.perf_counter() - t1)
            if best is None or out.ok or (not best[1].ok and best[1].status not in ("optimal", "max_iterations")):
                best = (m, out)
            if out.ok:
                break
        return best[0], best[1], tb, ts, i + 1

    def solve(self, init=None) -> RobustCollocationResult:
        """From ``init`` (a B or a result with ``B``; default the nominal optimal plan) solve with Ipopt,
        then re-evaluate the returned B by the shooting objective (continuous control)."""
        import pyomo.environ as pyo

        start = time.perf_counter()
        B0 = self.start_plan(init)
        self._set_limit(B0)
        guess = self._guess(B0)
        J_start = self.shooting.cost(B0)  # memoised: the runs of the guess
        t_start = time.perf_counter() - start
        m, out, tb, ts, attempts = self._solve_with_retry(guess)
        fam = self.family
        B = np.array([[pyo.value(m.B[k, j]) for j in range(fam.m)] for k in range(fam.n)], dtype=float)
        per = np.array([float(pyo.value(m.J[p])) for p in m.Pk])
        tt = float(pyo.value(m.tq_cost))
        J_col = float(pyo.value(m.total))
        t1 = time.perf_counter()
        good = bool(np.all(np.isfinite(B)))
        sh = self.shooting
        per_sh = sh.per_plant(B) if good else np.full(len(self.plants), np.inf)
        J_sh = sh.cost(B) if good else float("inf")
        rec = sh.runs(B)[0] if good else None
        t_check = time.perf_counter() - t1
        J14 = (initial_elastic_cost(*rec.elastic_error, np.eye(self.model.ne), np.eye(self.model.ne))
               if rec is not None and rec.ok else float("nan"))
        o = self.options
        return RobustCollocationResult(
            **plan_status(out), message=out.message, J=float(J14), J_tilde=float(J14),
            trajectory=fam.trajectory(B if good else None, name=f"robust-collocation(m={fam.m})"),
            iterations=out.iterations, seconds=time.perf_counter() - start, B=B, recursion=rec,
            statistic=self.statistic, J_robust=J_col, J_robust_shooting=float(J_sh), J_robust_start=float(J_start),
            gap=J_col / J_sh - 1.0 if np.isfinite(J_sh) and J_sh > 0 else float("nan"), per_plant=per,
            per_plant_shooting=per_sh, per_plant_mm=np.sqrt(per_sh), torque_term=tt, build_seconds=tb,
            solve_seconds=ts, start_seconds=t_start, check_seconds=t_check, outcome=out, nfe=o.nfe,
            window_nfe=self.window_nfe, ncp=o.ncp, scheme=o.scheme, n_plants=len(self.plants), attempts=attempts,
            m=fam.m)


def quadrature_weights(cset, colloc) -> dict:
    """Weights c -> b_c of the interpolatory quadrature of each finite element of ``cset`` on its collocation
    points (Gauss-Legendre or Radau IIA weights times the element length): int f ds = sum_c b_c f(c), the
    value a collocated quadrature state would reach at the end."""
    fe = sorted(cset.get_finite_elements())
    pts = sorted(colloc)
    out = {}
    for a, b in zip(fe[:-1], fe[1:]):
        c = np.array([x for x in pts if a < x <= b])
        x = (c - a) / (b - a)
        V = np.vander(x, len(x), increasing=True).T
        w = np.linalg.solve(V, 1.0 / np.arange(1, len(x) + 1))
        for ci, wi in zip(c, w):
            out[ci] = float(wi * (b - a))
    return out


@dataclass(frozen=True)
class _Guess:
    """A start: B, its backward recursion on the planning model, the plants' continuous closed loops."""

    B: np.ndarray
    recursion: object
    sims: list
