"""Direct collocation of the optimal polynomial plan (Eq. 14-16) with pyomo.dae: the cross-check.

The shooting planner (:mod:`flexopt.planners.shooting`) evaluates J(B) by one
backward recursion per trial B.  Here the same problem is transcribed whole:
the elastic states along the motion are unknowns next to B, Eq. (11) holds at
every collocation point, Eq. (12) at the end, and Ipopt minimises Eq. (14) (or
Sec. 4.2's J~) on the states at the start.

Transcription
-------------
Normalised time ``s = (t - t0)/T``, ``T = tf - t0``, a ``ContinuousSet``
``m.s`` over [0, 1] discretised by ``dae.collocation`` (``nfe`` elements,
``ncp`` points each, ``scheme``).  Time derivatives are ``d/dt = (1/T) d/ds``.

Free vector, in this order:

1. ``beta[k, j]``, k < n, j < m: the Eq. (15) coefficients in the
   acceleration-orthonormal coordinates of :func:`~flexopt.planners.shooting.search_basis`,
   ``B[k] = beta[k] @ C`` (``m.B`` is that linear Expression; a_6 = 0
   resolution of :class:`~flexopt.trajectories.PolynomialFamily`).  The raw
   powers s^7.. are nearly collinear; in B itself Ipopt needs hundreds of
   iterations from the quintic;
2. for every point of ``m.s``: ``Q[i, s]`` and ``dQ[i, s]`` (i < ne; ``dQ`` is
   dQ/dt in physical time), their s-derivatives ``dQds[i, s]``,
   ``ddQds[i, s]`` (``DerivativeVar`` of Q and of dQ: chained first-order
   derivatives, never ``wrt=(s, s)``);
3. with a torque term: ``u[k, s]`` (Eq. 10) and the quadrature state ``z[s]``
   with derivative ``dzds[s]``.

Constraints, in this order (at the collocation points ``m.colloc``: every
point of ``m.s`` where the discretisation defines the derivative, i.e. all but
s = 0 for Radau, all but the element boundaries for Legendre):

1. kinematics ``dQds[i, s] == T dQ[i, s]``;
2. Eq. (11) ``M_e(q) [Theta''; Q''] + h_e(q, q') + D_ee Q' + K_ee Q == 0`` with
   ``q = (theta(s, B), Q)``, ``Q'' = ddQds / T``, ``M_e`` and ``h_e`` from
   :meth:`ArmModel.algebraic_elastic_rows` (the generated equations, Pyomo
   sin/cos) and theta from :meth:`PolynomialFamily.theta_expr`;
3. terminal rest, Eq. (12): ``Q[i, 1] == 0``, ``dQ[i, 1] == 0``;
4. with a torque term: ``u[k, s] == (M(q) [Theta''; Q''] + h(q, q'))_k``
   (Eq. 10, :meth:`ArmModel.algebraic_terms`), ``dzds[s] == sum_k (u_k / u_k,max)^2``
   and ``z[0] == 0``, so ``z[1] = (1/T) int sum_k (u_k/u_k,max)^2 dt``;
5. with ``constraints`` (:class:`~flexopt.planners.constraints.PathConstraints`):
   the path constraints of :func:`~flexopt.planners.constraints.add_path_constraints`
   (the torque ones on ``u``, which then exists without a torque term);
6. the pyomo.dae discretisation (and, for Legendre, continuity) equations.

Objective: ``(J(Q[., 0], dQ[., 0]) + torque_weight * z[1]) / scale`` with
``scale`` the value of the same cost for the quintic (B = 0), so that Ipopt
sees an O(1) objective.

Scheme
------
The default is Gauss-Legendre (``LAGRANGE-LEGENDRE``), not Radau.  Eq. (11)
is an undamped oscillator (locked frequencies up to ~93 rad/s on the Table-1
arm, tens of periods in t_f = 3 s) whose state is fixed at the END.  Radau IIA
damps under-resolved modes forward in time (|R(i w h)| < 1), so seen from the
terminal condition it amplifies them backward, and on coarse meshes the
collocation J has little to do with the true J of the same B (nfe = 20, m = 2:
J_colloc 0.21 against 0.012 by recursion).  Gauss-Legendre has |R(i w h)| = 1
(no numerical damping, only a phase error) and superconvergent element-end
values: at nfe = 20 it is within a few per cent of the recursion's J.  Radau
stays available (``scheme="LAGRANGE-RADAU"``) and converges under refinement.

Expressions
-----------
The generated equations are run on tracing nodes (:class:`_Node`) so that the
subexpressions they share become named Pyomo ``Expression`` objects (NL
defined variables) instead of copies: the NL file is ~12x smaller and the
Ipopt function evaluations ~5x faster than with plain Pyomo trees.
"""

from __future__ import annotations

import time
from dataclasses import KW_ONLY, dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from ..numerics.values import short_numbers

if TYPE_CHECKING:  # Pyomo is imported by the functions that build models
    import pyomo.environ as pyo
    from pyomo.common.config import ConfigDict

from ..control.recursion import backward_recursion
from ..solvers import SolveOutcome, solve
from ..trajectories import PolynomialFamily
from .constraints import ConstraintReport, PathConstraints, PointExpressions, add_path_constraints, \
    check_constraints, constraint_multipliers
from .cost import elastic_weights, initial_elastic_cost, torque_cost, torque_scale
from .options import NCP_RANGE, NFE_MIN, SCHEMES
from .result import PlannerResult
from .shooting import search_basis

__all__ = ["TranscriptionResult", "CollocationResult", "CollocationPlanProblem", "collocation_options", "SCHEMES",
           "NFE_MIN", "NCP_RANGE"]


def _nfe(v) -> int:
    """The ``nfe`` domain: an integer >= :data:`NFE_MIN`."""
    from pyomo.common.config import PositiveInt

    n = PositiveInt(v)
    if n < NFE_MIN:
        raise ValueError(f"nfe must be an integer >= {NFE_MIN}, got {v!r}")
    return n


def collocation_options() -> ConfigDict:
    """Declared options of the collocation planners (type, default, description), checked on assignment."""
    from pyomo.common.config import ConfigDict, ConfigValue, In, NonNegativeFloat, PositiveInt

    c = ConfigDict("collocation")
    c.declare("nfe", ConfigValue(default=20, domain=_nfe, description=f"finite elements on [t0, tf] (>= {NFE_MIN})"))
    c.declare("ncp", ConfigValue(default=3, domain=In(list(range(NCP_RANGE[0], NCP_RANGE[1] + 1))),
                                 description="collocation points per element"))
    c.declare("scheme", ConfigValue(default="LAGRANGE-LEGENDRE", domain=In(list(SCHEMES)),
                                    description="pyomo.dae scheme (Gauss-Legendre: no numerical damping)"))
    c.declare("solver", ConfigValue(default=None,
                                    description="Pyomo solver name (None: flexopt.solvers.default_solver())"))
    c.declare("tol", ConfigValue(default=1e-8, domain=NonNegativeFloat, description="Ipopt tol"))
    c.declare("max_iter", ConfigValue(default=500, domain=PositiveInt, description="Ipopt max_iter"))
    c.declare("ipopt_options", ConfigValue(default=None, domain=dict, description="extra Ipopt options"))
    c.declare("retry", ConfigValue(default=True, domain=bool, description="retry once from another guess on failure"))
    c.declare("rtol", ConfigValue(default=1e-8, domain=NonNegativeFloat, description="recursion rtol (guess, check)"))
    c.declare("atol", ConfigValue(default=None, description="recursion atol (None: rtol * 1e-2)"))
    c.declare("tee", ConfigValue(default=False, domain=bool, description="stream the Ipopt log"))
    return c


@dataclass(frozen=True)
class TranscriptionResult(PlannerResult):
    """What every Pyomo transcription's result holds (collocation, free trajectory; the PlannerResult contract).

    ``build_seconds``, ``solve_seconds``: building the model and Ipopt's solve; ``outcome`` the
    :class:`~flexopt.solvers.SolveOutcome`; ``nfe``, ``ncp``, ``scheme`` the mesh; ``attempts`` the solves
    made; ``Q0``, ``dQ0`` the collocated elastic state at t0; ``torque_term`` the collocation's quadrature of
    the Sec. 4.2 term; ``J_recursion``, ``J_tilde_recursion`` the same costs by one backward recursion along
    the returned trajectory; ``t``, ``Q``, ``dQ`` the collocated elastic motion.  Keyword-only:
    ``solver_exit``, ``termination_condition`` (Ipopt's), ``constraints`` (the fine-grid check, None without
    path constraints) and ``recursion`` (the backward recursion of the returned trajectory).
    """

    build_seconds: float
    solve_seconds: float
    outcome: SolveOutcome
    nfe: int
    ncp: int
    scheme: str
    attempts: int
    Q0: np.ndarray
    dQ0: np.ndarray
    torque_term: float
    J_recursion: float
    J_tilde_recursion: float
    t: np.ndarray = field(repr=False)
    Q: np.ndarray = field(repr=False)
    dQ: np.ndarray = field(repr=False)
    _: KW_ONLY
    solver_exit: str = ""
    termination_condition: str = ""
    constraints: ConstraintReport | None = None
    recursion: object = field(default=None, repr=False)


@dataclass(frozen=True)
class CollocationResult(TranscriptionResult):
    """Outcome of a collocation solve (never raised: a failure is a status; the PlannerResult contract).

    ``status`` is ``"optimal"`` when Ipopt converged, else ``"solver_failed"``
    (the iterate of a failed solve satisfies nothing, whatever stopped Ipopt);
    ``solver_exit`` is the :class:`~flexopt.solvers.SolveOutcome` status
    (``max_iterations``, ``infeasible``, ``error``, ...) and
    ``termination_condition`` Ipopt's own (Pyomo's ``TerminationCondition``).

    ``J``, ``J_tilde`` are the collocation's own values (Eq. 14 on its Q(t0),
    Q'(t0); plus ``torque_weight`` times its quadrature of the Sec. 4.2 term);
    ``J_recursion``, ``J_tilde_recursion`` re-evaluate the returned B by one
    backward recursion (what the shooting planner would report for that B):
    their gap is the discretisation error.  ``constraints`` is the fine-grid
    check of the path constraints (:func:`~flexopt.planners.constraints.check_constraints`,
    with the Ipopt multipliers), None without constraints; ``recursion`` the
    backward recursion of the returned trajectory.
    """

    B: np.ndarray
    method: str = "collocation"


# ----------------------------------------------------------------------------- compact expressions
class _Node:
    """A traced operation of the generated equations (one node of their DAG).

    The generated source shares subexpressions through local variables
    (``c0 = ...``); Pyomo expression trees would copy every shared subtree at
    each use (an h_e entry grows to ~6000 nodes).  Running the generated
    functions on these nodes records the DAG instead; :class:`_PyomoEmitter`
    turns every node used more than once into one named ``Expression`` (an
    NL "defined variable"), so the NL file and Ipopt's derivative work stay
    proportional to the generated source.
    """

    __slots__ = ("op", "args", "refs")

    def __init__(self, op, args):
        self.op = op
        self.args = args
        self.refs = 0
        for a in args:
            if type(a) is _Node:
                a.refs += 1

    def __add__(self, o):
        return _Node("+", (self, o))

    def __radd__(self, o):
        return _Node("+", (o, self))

    def __sub__(self, o):
        return _Node("-", (self, o))

    def __rsub__(self, o):
        return _Node("-", (o, self))

    def __mul__(self, o):
        return _Node("*", (self, o))

    def __rmul__(self, o):
        return _Node("*", (o, self))

    def __truediv__(self, o):
        return _Node("/", (self, o))

    def __rtruediv__(self, o):
        return _Node("/", (o, self))

    def __neg__(self):
        return _Node("neg", (self,))

    def __pos__(self):
        return self

    def __pow__(self, o):
        return _Node("**", (self, o))


def _trace_sin(x):
    return _Node("sin", (x,))


def _trace_cos(x):
    return _Node("cos", (x,))


class _PyomoEmitter:
    """Converts traced nodes to Pyomo expressions; shared nodes become entries of ``block.cse``."""

    _BIN = {"+": lambda a, b: a + b, "-": lambda a, b: a - b, "*": lambda a, b: a * b,
            "/": lambda a, b: a / b, "**": lambda a, b: a ** b}

    def __init__(self, block):
        import pyomo.environ as pyo

        if not hasattr(block, "cse"):
            block.cse = pyo.Expression(pyo.Any)
            block._cse_count = 0
        self.block = block
        self.memo: dict[int, object] = {}
        self._sin, self._cos = pyo.sin, pyo.cos

    def __call__(self, x):
        if type(x) is not _Node:
            return x
        key = id(x)
        if key in self.memo:
            return self.memo[key]
        op, args = x.op, x.args
        if op == "leaf":
            e = args[0]
        elif op == "sin":
            e = self._sin(self(args[0]))
        elif op == "cos":
            e = self._cos(self(args[0]))
        elif op == "neg":
            e = -self(args[0])
        else:
            e = self._BIN[op](self(args[0]), self(args[1]))
        if x.refs > 1 and not (op == "leaf" and _is_simple(e)):
            b = self.block
            k = b._cse_count
            b.cse[k] = e
            b._cse_count = k + 1
            e = b.cse[k]
        self.memo[key] = e
        return e


def _is_simple(e) -> bool:
    return isinstance(e, (int, float)) or (hasattr(e, "is_variable_type") and e.is_variable_type())


def generated_rows(model, block, q, qd, full: bool):
    """Pyomo expressions of the generated equations at one point: (M_e, h_e) or, with ``full``, (M, h).

    Same code as :meth:`ArmModel.algebraic_elastic_rows` /
    :meth:`ArmModel.algebraic_terms` (they are called here), traced to keep
    shared subexpressions shared (see :class:`_Node`).
    """
    em = _PyomoEmitter(block)
    tq = [_Node("leaf", (v,)) for v in q]
    tqd = [_Node("leaf", (v,)) for v in qd]
    if full:
        M, h = model.algebraic_terms(tq, tqd, _trace_sin, _trace_cos)
    else:
        M, h = model.algebraic_elastic_rows(tq, tqd, _trace_sin, _trace_cos)
    Mp = np.empty(M.shape, dtype=object)
    for idx in np.ndindex(M.shape):
        Mp[idx] = em(M[idx])
    hp = np.array([em(v) for v in h], dtype=object)
    return Mp, hp


# ----------------------------------------------------------------------------- shared transcription
def add_elastic_states(m, ne: int) -> None:
    """States Q, dQ on ``m.s`` with chained first-order derivatives dQds, ddQds."""
    import pyomo.dae as dae
    import pyomo.environ as pyo

    m.I = pyo.RangeSet(0, ne - 1)
    m.Q = pyo.Var(m.I, m.s, initialize=0.0)
    m.dQ = pyo.Var(m.I, m.s, initialize=0.0)
    m.dQds = dae.DerivativeVar(m.Q, wrt=m.s, initialize=0.0)
    m.ddQds = dae.DerivativeVar(m.dQ, wrt=m.s, initialize=0.0)


def discretize(m, nfe: int, ncp: int, scheme: str) -> None:
    """Apply ``dae.collocation`` and record ``m.colloc``, the points where derivatives are defined."""
    import pyomo.environ as pyo

    pyo.TransformationFactory("dae.collocation").apply_to(m, wrt=m.s, nfe=nfe, ncp=ncp, scheme=scheme)
    pts = sorted(m.s)
    if scheme == "LAGRANGE-RADAU":
        colloc = [s for s in pts if s > pts[0]]
    else:
        fe = set(m.s.get_finite_elements())
        colloc = [s for s in pts if s not in fe]
    m.colloc = pyo.Set(initialize=colloc, ordered=True)
    m.s_first = pts[0]
    m.s_last = pts[-1]


def fix_unused_derivatives(m, *dvars) -> None:
    """Fix derivative values at non-collocation points (the discretisation leaves them free and unused)."""
    colloc = set(m.colloc)
    for dv in dvars:
        for idx in dv:
            s = idx[-1] if isinstance(idx, tuple) else idx
            if s not in colloc:
                dv[idx].fix(0.0)


def add_elastic_dynamics(m, model, T: float, theta_at, with_torque: bool) -> None:
    """Eq. (11) at every collocation point (and Eq. (10) into ``m.u`` with a torque term).

    ``theta_at(s)`` returns (theta, dtheta/dt, d2theta/dt2) as lists of n
    Pyomo expressions.  The equations are the generated ones, through
    :meth:`ArmModel.algebraic_elastic_rows` / :meth:`ArmModel.algebraic_terms`.
    """
    import pyomo.environ as pyo

    n, ne, N = model.n, model.ne, model.N
    K = model.K[n:, n:]
    D = model.D[n:, n:]
    invT = 1.0 / T
    m.kin = pyo.Constraint(m.I, m.colloc, rule=lambda m, i, s: m.dQds[i, s] == T * m.dQ[i, s])
    m.dyn = pyo.ConstraintList()
    if with_torque:
        m.tq = pyo.ConstraintList()
    for s in m.colloc:
        th, dth, ddth = theta_at(s)
        q = list(th) + [m.Q[i, s] for i in range(ne)]
        qd = list(dth) + [m.dQ[i, s] for i in range(ne)]
        acc = list(ddth) + [invT * m.ddQds[i, s] for i in range(ne)]
        if with_torque:
            M, h = generated_rows(model, m, q, qd, full=True)
            Me, he = M[n:, :], h[n:]
            for k in range(n):
                m.tq.add(m.u[k, s] == sum(M[k, j] * acc[j] for j in range(N)) + h[k])
        else:
            Me, he = generated_rows(model, m, q, qd, full=False)
        for i in range(ne):
            e = sum(Me[i, j] * acc[j] for j in range(N)) + he[i]
            e = e + sum(float(K[i, j]) * m.Q[j, s] for j in range(ne) if K[i, j] != 0.0)
            e = e + sum(float(D[i, j]) * m.dQ[j, s] for j in range(ne) if D[i, j] != 0.0)
            m.dyn.add(e == 0.0)


def add_terminal_rest(m, Q_rest=None) -> None:
    """Eq. (12): Q_d(tf) = Q_rest (the static equilibrium Q_eq(Theta_f); 0 without gravity), Q_d'(tf) = 0."""
    import pyomo.environ as pyo

    m.rest = pyo.ConstraintList()
    for i in m.I:
        m.rest.add(m.Q[i, m.s_last] == (0.0 if Q_rest is None else float(Q_rest[i])))
        m.rest.add(m.dQ[i, m.s_last] == 0.0)


def add_torque_vars(m, n: int, bound=None) -> None:
    """Joint torques u[k, s] (Eq. 10), optionally bounded |u_k| <= bound_k."""
    import pyomo.environ as pyo

    m.Kj = pyo.RangeSet(0, n - 1)
    bnd = (lambda m, k, s: (-float(bound[k]), float(bound[k]))) if bound is not None else None
    m.u = pyo.Var(m.Kj, m.s, initialize=0.0, bounds=bnd)


def add_quadrature_state(m, name: str) -> None:
    """A running-cost state ``name`` with derivative ``d<name>ds`` (declared before discretising)."""
    import pyomo.dae as dae
    import pyomo.environ as pyo

    m.add_component(name, pyo.Var(m.s, initialize=0.0))
    m.add_component(f"d{name}ds", dae.DerivativeVar(getattr(m, name), wrt=m.s, initialize=0.0))


def add_quadrature(m, name: str, integrand) -> None:
    """d<name>/ds = integrand(m, s) at the collocation points and <name>(0) = 0: <name>(1) = int_0^1 integrand ds."""
    import pyomo.environ as pyo

    z = getattr(m, name)
    dz = getattr(m, f"d{name}ds")
    m.add_component(f"{name}_dot", pyo.Constraint(m.colloc, rule=lambda m, s: dz[s] == integrand(m, s)))
    z[m.s_first].fix(0.0)


def torque_integrand(umax: np.ndarray):
    """sum_k (u_k/u_k,max)^2: with ds = dt/T its integral over s is Sec. 4.2's (1/T) int ... dt."""
    inv = [1.0 / float(u) ** 2 for u in umax]
    return lambda m, s: sum(inv[k] * m.u[k, s] ** 2 for k in m.Kj)


def elastic_cost_expr(m, K1: np.ndarray, K2: np.ndarray, Q_rest=None):
    """Eq. (14) on the states at s = 0 (Q from the rest state Q_rest = Q_eq(Theta_0)), as a Pyomo expression."""
    s0 = m.s_first
    ne = K1.shape[0]
    z = np.zeros(ne) if Q_rest is None else np.asarray(Q_rest, float)
    dq = [m.Q[i, s0] - float(z[i]) if z[i] != 0.0 else m.Q[i, s0] for i in range(ne)]
    e = 0.0
    for i in range(ne):
        for j in range(ne):
            if K1[i, j] != 0.0:
                e = e + 0.5 * float(K1[i, j]) * dq[i] * dq[j]
            if K2[i, j] != 0.0:
                e = e + 0.5 * float(K2[i, j]) * m.dQ[i, s0] * m.dQ[j, s0]
    return e


def initialise_elastic(m, recursion, t0: float, T: float, umax=None) -> None:
    """Q, dQ, their s-derivatives (and u, with ``umax`` also z) from a backward recursion's desired motion."""
    if recursion is None or not recursion.ok:
        return  # no usable elastic guess (e.g. a diverged recursion): start from Q = 0
    pts = np.array(sorted(m.s))
    des = recursion.desired(t0 + T * pts)
    for r, s in enumerate(pts):
        for i in m.I:
            m.Q[i, s].set_value(float(des.Q[r, i]))
            m.dQ[i, s].set_value(float(des.dQ[r, i]))
            if not m.dQds[i, s].fixed:
                m.dQds[i, s].set_value(float(T * des.dQ[r, i]))
            if not m.ddQds[i, s].fixed:
                m.ddQds[i, s].set_value(float(T * des.ddQ[r, i]))
    u = np.asarray(des.u_ff)
    if hasattr(m, "u"):
        for r, s in enumerate(pts):
            for k in m.Kj:
                m.u[k, s].set_value(float(u[r, k]))
    if umax is not None and hasattr(m, "z"):
        g = np.sum((u / np.asarray(umax)[None, :]) ** 2, axis=1)
        initialise_quadrature(m, "z", pts, g)


def initialise_quadrature(m, name: str, pts: np.ndarray, g: np.ndarray) -> None:
    """A quadrature state and its derivative from integrand samples g at the points (trapezoid)."""
    z = getattr(m, name)
    dz = getattr(m, f"d{name}ds")
    acc = np.concatenate([[0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * np.diff(pts))])
    for r, s in enumerate(pts):
        if not z[s].fixed:
            z[s].set_value(float(acc[r]))
        if not dz[s].fixed:
            dz[s].set_value(float(g[r]))


def grid_values(m, ne: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, Q (len, ne), dQ (len, ne)) at the points of the discretised set."""
    import pyomo.environ as pyo

    pts = np.array(sorted(m.s))
    Q = np.array([[pyo.value(m.Q[i, s]) for i in range(ne)] for s in pts])
    dQ = np.array([[pyo.value(m.dQ[i, s]) for i in range(ne)] for s in pts])
    return pts, Q, dQ


def recursion_atol(options) -> float:
    """The backward recursion's atol of the declared options (default rtol * 1e-2)."""
    return options.rtol * 1e-2 if options.atol is None else float(options.atol)


def ipopt_options(options) -> dict:
    """Ipopt options from the declared collocation options."""
    d = {"tol": options.tol, "max_iter": options.max_iter, "acceptable_tol": max(options.tol, 1e-12) * 1e2}
    d.update(options.ipopt_options or {})
    return d


def solve_with_retry(build, options, init, retry_guess):
    """Build from ``init`` and solve; if that fails and ``options.retry``, build from ``retry_guess(init)``
    and solve again (the better outcome is kept).  Returns (model, outcome, build s, solve s, attempts)."""

    def attempt(guess):
        t0 = time.perf_counter()
        m = build(guess)
        t1 = time.perf_counter()
        out = solve(m, solver=options.solver, options=ipopt_options(options), tee=options.tee)
        return m, out, t1 - t0, time.perf_counter() - t1

    m, out, tb, ts = attempt(init)
    if out.ok or not options.retry:
        return m, out, tb, ts, 1
    m2, out2, tb2, ts2 = attempt(retry_guess(init))
    if out2.ok or not _usable(out):
        m, out = m2, out2
    return m, out, tb + tb2, ts + ts2, 2


def _usable(out: SolveOutcome) -> bool:
    return out.status in ("optimal", "max_iterations")


#: Ipopt outcomes that are findings about the problem (the limits cannot be met), kept as the plan's status;
#: every other non-optimal outcome (iteration budget, error, no solver) is ``solver_failed``.
FINDING_STATUSES = ("infeasible", "restoration_failure")


def plan_status(out: SolveOutcome) -> dict:
    """The PlannerResult fields of an Ipopt outcome: ``status`` ("optimal", "infeasible", "restoration_failure" or
    "solver_failed"), ``solver_exit`` (the outcome's status) and ``termination_condition`` (Ipopt's, or the exit)."""
    status = "optimal" if out.ok else (out.status if out.status in FINDING_STATUSES else "solver_failed")
    return {"status": status, "solver_exit": out.status,
            "termination_condition": out.termination_condition or out.status}


# ----------------------------------------------------------------------------- the problem
class CollocationPlanProblem:
    """Eq. (14)-(16) transcribed by direct collocation (pyomo.dae); see the module docstring.

    Parameters
    ----------
    model : ArmModel
        The arm (Eq. 2-5).
    theta0, thetaf : array_like (n,)
        Rest positions, Eq. (6).
    tf : float
        Motion time (t0 = 0).
    m : int
        Number of b_j per joint in Eq. (15).
    K1, K2 : None, scalar, (ne,) or (ne, ne)
        Eq. (14) weights (identity by default).
    torque_weight : float
        Weight of the Sec. 4.2 torque term (0: plain J).
    u_max : None, scalar or (n,)
        Maximal torques of the torque term (required when torque_weight > 0).
    constraints : PathConstraints or None
        Hard path constraints (torque, tip deflection, joint angle/velocity,
        torque rate) in the transcription; checked on a fine grid after the solve.
    **options
        See :func:`collocation_options`: nfe, ncp, scheme, solver, tol,
        max_iter, ipopt_options, retry, rtol, tee.
    """

    def __repr__(self) -> str:
        f = self.family
        return (f"{type(self).__name__}(arm={self.model.arm.name!r}, theta0={short_numbers(f.theta0)}, "
                f"thetaf={short_numbers(f.thetaf)}, tf={f.tf:g}, m={f.m}, torque_weight={self.torque_weight:g})")

    def __init__(self, model, theta0, thetaf, tf: float, m: int, K1=None, K2=None,
                 torque_weight: float = 0.0, u_max=None, constraints: PathConstraints | None = None, **options):
        self.model = model
        self.family = PolynomialFamily(theta0, thetaf, tf, m)
        self.constraints = constraints
        if self.family.n != model.n:
            raise ValueError(f"theta0 has {self.family.n} joints, the arm has {model.n}")
        if self.family.m < 1:
            raise ValueError("m must be >= 1")
        self.K1 = elastic_weights(K1, model.ne, "K1")
        self.K2 = elastic_weights(K2, model.ne, "K2")
        self.torque_weight = float(torque_weight)
        self.u_max = torque_scale(u_max, model.n, self.torque_weight)
        self.options = collocation_options()(options)
        self._quintic = None

    # -- sizes --------------------------------------------------------------
    @property
    def with_torque(self) -> bool:
        """True when the Sec. 4.2 torque term is in the objective."""
        return self.torque_weight > 0

    @property
    def with_u(self) -> bool:
        """True when the Eq. (10) torques are variables (torque term, torque or torque-rate limits)."""
        return self.with_torque or (self.constraints is not None and self.constraints.needs_torque)

    @property
    def T(self) -> float:
        """Motion duration t_f - t_0 (the time scale of s)."""
        return self.family.T

    @property
    def rest_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Q_eq(Theta_0), Q_eq(Theta_f): the elastic rest states (static equilibria; 0 without gravity)."""
        fam = self.family
        return self.model.static_equilibrium(fam.theta0), self.model.static_equilibrium(fam.thetaf)

    # -- costs of a trajectory by recursion --------------------------------
    def recursion(self, B):
        """Backward recursion (Eq. 11-12) along the Eq. (15) trajectory of B."""
        return backward_recursion(self.model, self.family.trajectory(B), rtol=self.options.rtol,
                                  atol=recursion_atol(self.options))

    def _costs(self, rec) -> tuple[float, float]:
        if not rec.ok:
            return float("inf"), float("inf")
        J = initial_elastic_cost(*rec.elastic_error, self.K1, self.K2)
        if not self.with_torque:
            return J, J
        return J, J + self.torque_weight * torque_cost(self.model, rec.trajectory, rec, self.u_max)

    def quintic_recursion(self):
        """The recursion of the quintic (B = 0): initial guess, retry point and objective scale."""
        if self._quintic is None:
            self._quintic = self.recursion(np.zeros((self.family.n, self.family.m)))
        return self._quintic

    # -- initial guess ------------------------------------------------------
    def _fit_B(self, trajectory) -> np.ndarray:
        """Least-squares B of the family closest to a trajectory (exact when it belongs to the family)."""
        fam = self.family
        s = np.linspace(0.0, 1.0, 4 * (fam.m + 7))
        psi = np.array([[sum(c * sv**p for p, c in enumerate(row)) for row in fam.null_basis()] for sv in s])
        base = np.array([fam.theta0 + (fam.thetaf - fam.theta0) * (10 * sv**3 - 15 * sv**4 + 6 * sv**5) for sv in s])
        rhs = trajectory(fam.t0 + fam.T * s) - base
        B, *_ = np.linalg.lstsq(psi, rhs, rcond=None)
        return B.T

    def initial_guess(self, init=None):
        """(B (n, m), recursion) of an initial guess: a PlanResult/CollocationResult (has ``B``),
        a RecursionResult (B fitted to its trajectory), or None (the quintic)."""
        shape = (self.family.n, self.family.m)
        if init is None:
            return np.zeros(shape), self.quintic_recursion()
        B = getattr(init, "B", None)
        if B is not None:
            B = np.asarray(B, float).reshape(shape)
            rec = getattr(init, "recursion", None)
            if rec is None or not getattr(rec, "ok", False):
                rec = self.recursion(B)
            return B, rec
        if hasattr(init, "desired") and hasattr(init, "trajectory"):
            return self._fit_B(init.trajectory), init
        raise ValueError("init must be None, a RecursionResult, or a result with a B attribute")

    # -- model --------------------------------------------------------------
    def build(self, init=None) -> pyo.ConcreteModel:
        """The discretised Pyomo model (see the module docstring), initialised from ``init``."""
        import pyomo.dae as dae
        import pyomo.environ as pyo

        B0, rec = self.initial_guess(init)
        opts = self.options
        fam, model = self.family, self.model
        n, ne = model.n, model.ne
        m = pyo.ConcreteModel(name="flexopt_collocation_plan")
        m.s = dae.ContinuousSet(bounds=(0.0, 1.0))
        m.Kb = pyo.RangeSet(0, n - 1)
        m.Jb = pyo.RangeSet(0, fam.m - 1)
        C = search_basis(fam)
        beta0 = np.linalg.solve(C.T, B0.T).T
        m.beta = pyo.Var(m.Kb, m.Jb, initialize=lambda m, k, j: float(beta0[k, j]))
        m.B = pyo.Expression(m.Kb, m.Jb, rule=lambda m, k, j: sum(float(C[i, j]) * m.beta[k, i]
                                                                    for i in range(fam.m) if C[i, j] != 0.0))
        add_elastic_states(m, ne)
        if self.with_u:
            add_torque_vars(m, n)
        if self.with_torque:
            add_quadrature_state(m, "z")
        discretize(m, opts.nfe, opts.ncp, opts.scheme)
        fix_unused_derivatives(m, m.dQds, m.ddQds, *((m.dzds,) if self.with_torque else ()))
        add_elastic_dynamics(m, model, self.T, lambda s: fam.theta_expr(float(s), m.B), self.with_u)
        rest0, restf = self.rest_states
        add_terminal_rest(m, restf)
        if self.constraints is not None:
            def point(s):
                th, dth, _ = fam.theta_expr(float(s), m.B)
                return PointExpressions(th, dth, [m.Q[i, s] for i in range(ne)],
                                        [m.u[k, s] for k in range(n)] if self.with_u else None)

            add_path_constraints(m, model, self.constraints, self.T, point)
        cost = elastic_cost_expr(m, self.K1, self.K2, rest0)
        if self.with_torque:
            add_quadrature(m, "z", torque_integrand(self.u_max))
            cost = cost + self.torque_weight * m.z[m.s_last]
        initialise_elastic(m, rec, fam.t0, self.T, self.u_max if self.with_torque else None)
        m.scale = self.objective_scale()
        m.cost = pyo.Objective(expr=cost * (1.0 / m.scale))
        return m

    def objective_scale(self) -> float:
        """The scale the objective is divided by before Ipopt sees it: J~ of the quintic (multipliers are per it)."""
        J, Jt = self._costs(self.quintic_recursion())
        v = Jt if np.isfinite(Jt) else 1.0
        return float(max(v, 1e-12))

    # -- solve --------------------------------------------------------------
    def _retry_guess(self, init):
        B0, _ = self.initial_guess(init)
        if np.any(B0 != 0.0):
            return None  # back to the quintic
        Bp = 1e-2 * np.random.default_rng(0).standard_normal(B0.shape)
        return _Guess(Bp, self.recursion(Bp))

    def solve(self, init=None) -> CollocationResult:
        """Build and solve with Ipopt; on failure retry once from another guess (quintic or perturbed B)."""
        m, out, tb, ts, attempts = solve_with_retry(self.build, self.options, init, self._retry_guess)
        return self._result(m, out, tb, ts, attempts)

    def _result(self, m, out: SolveOutcome, tb: float, ts: float, attempts: int) -> CollocationResult:
        import pyomo.environ as pyo

        fam, ne = self.family, self.model.ne
        B = np.array([[pyo.value(m.B[k, j]) for j in range(fam.m)] for k in range(fam.n)], dtype=float)
        s, Q, dQ = grid_values(m, ne)
        J = initial_elastic_cost(Q[0] - self.rest_states[0], dQ[0], self.K1, self.K2)
        tt = float(pyo.value(m.z[m.s_last])) if self.with_torque else 0.0
        good = np.all(np.isfinite(B))
        rec = self.recursion(B) if good else None
        Jr, Jtr = self._costs(rec) if good else (float("inf"), float("inf"))
        check = None
        if self.constraints is not None and rec is not None:
            check = check_constraints(self.model, rec, self.constraints)
            if check is not None:
                check = check.with_multipliers(constraint_multipliers(m, m.scale))
        traj = fam.trajectory(B if good else None, name=f"collocation(m={fam.m})")
        o = self.options
        return CollocationResult(
            **plan_status(out), message=out.message, J=J, J_tilde=J + self.torque_weight * tt, B=B,
            trajectory=traj, iterations=out.iterations, seconds=tb + ts, build_seconds=tb, solve_seconds=ts,
            outcome=out, nfe=o.nfe, ncp=o.ncp, scheme=o.scheme, attempts=attempts, Q0=Q[0].copy(), dQ0=dQ[0].copy(),
            torque_term=tt, J_recursion=Jr, J_tilde_recursion=Jtr, t=fam.t0 + self.T * s, Q=Q, dQ=dQ,
            constraints=check, recursion=rec,
        )


@dataclass(frozen=True)
class _Guess:
    """An initial guess: B and its backward recursion."""

    B: np.ndarray
    recursion: object
