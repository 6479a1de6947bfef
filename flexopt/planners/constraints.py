"""Path constraints of a rest-to-rest plan: declared once, transcribed, penalised and checked.

A :class:`PathConstraints` declares the limits a plan must respect along the
motion.  Each kind is per joint (or per link) i, a closed set
(:data:`CONSTRAINT_KINDS`):

===============  ===================================================  ========
kind             quantity                                             unit
===============  ===================================================  ========
``torque``       u_i, the Eq. (10) feedforward torque                 N m
``deflection``   w_i(L_i), the desired tip deflection (Eq. 1 at L_i)  m
``theta``        theta_i                                              rad
``dtheta``       theta_i'                                             rad/s
``torque_rate``  u_i' (optional)                                      N m/s
===============  ===================================================  ========

The deflection bound is ``delta L_i`` with ``delta = deflection_ratio``,
by default the small-deflection validity threshold of the simulation layer
(:data:`flexopt.simulation.VALIDITY_THRESHOLD`, 10 %).

Three consumers, one declaration:

* :func:`add_path_constraints` writes them into a pyomo.dae transcription as
  ranged constraints ``lo <= g <= hi``, on the model's own expressions
  (the Eq. (10) torque variables of the transcription, the tip matrix of
  :attr:`ArmModel.tip_matrix`).  theta, theta' and the deflection hold at
  every mesh point (the states live there); the torque at the collocation
  points (where Eq. (10) is written); the torque rate as the difference
  quotient between consecutive collocation points (a mean-value bound:
  necessary, not sufficient).
* :func:`constraint_violations` gives the relative violations on a time grid,
  the penalty of the shooting planner.
* :func:`check_constraints` verifies a plan on a fine grid through the
  INDEPENDENT numeric path: the backward recursion (Eq. 11-12) of the plan's
  joint trajectory and the Eq. (10) feedforward of that recursion (the torque
  rate by second-order finite differences).  It reports, per constraint, the
  peak, the activity (1 = on the limit) and the max violation.  This check,
  not the NLP, decides whether a plan meets its limits.

``margin`` (a fraction of each limit, default 0; one number, or one per
kind) tightens the limits seen by the NLP and the penalty, never those of
the check: a back-off that keeps the fine-grid values inside when the mesh
only enforces them at its points (:func:`~flexopt.planners.mesh.refine_mesh`
raises it for a kind that the fine grid finds violated).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..simulation.metrics import VALIDITY_THRESHOLD

__all__ = [
    "CONSTRAINT_KINDS",
    "CONSTRAINT_UNITS",
    "DEFAULT_CONSTRAINT_RTOL",
    "PathConstraints",
    "ConstraintRow",
    "ConstraintReport",
    "constraint_quantities",
    "constraint_violations",
    "check_constraints",
    "add_path_constraints",
    "constraint_multipliers",
    "unenforced_limit_kinds",
]

#: the constraint kinds, in the order of every table
CONSTRAINT_KINDS = ("torque", "deflection", "theta", "dtheta", "torque_rate")
#: unit of each kind's quantity
CONSTRAINT_UNITS = {"torque": "N m", "deflection": "m", "theta": "rad", "dtheta": "rad/s", "torque_rate": "N m/s"}
#: relative violation (fraction of the limit) a fine-grid check tolerates
DEFAULT_CONSTRAINT_RTOL = 5e-3


def _limits(v, name: str, *, positive: bool):
    """None, or a float / tuple of floats (checked; broadcast later to the arm's n)."""
    if v is None:
        return None
    a = np.atleast_1d(np.asarray(v, dtype=float))
    if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)):
        raise ValueError(f"PathConstraints.{name} must be a finite number or a list of finite numbers, got {v!r}")
    if positive and not np.all(a > 0):
        raise ValueError(f"PathConstraints.{name} must be > 0, got {v!r}")
    return float(a[0]) if a.size == 1 and np.ndim(v) == 0 else tuple(float(x) for x in a)


@dataclass(frozen=True)
class PathConstraints:
    """Limits along a rest-to-rest motion (see the module docstring), validated on construction.

    Parameters
    ----------
    u_max : None, float or sequence (n,)
        |u_i(t)| <= u_max_i on the Eq. (10) torque (N m).
    deflection_ratio : None or float
        |w_i(L_i, t)| <= deflection_ratio * L_i (default: the 10 % validity threshold).
    theta_min, theta_max : None, float or sequence (n,)
        theta_min_i <= theta_i(t) <= theta_max_i (rad); either side may be omitted.
    dtheta_max : None, float or sequence (n,)
        |theta_i'(t)| <= dtheta_max_i (rad/s).
    du_max : None, float or sequence (n,)
        |u_i'(t)| <= du_max_i (N m/s), the optional torque-rate limit.
    margin : float or dict
        Back-off in [0, 0.5), for every kind or ``{kind: value}``: the NLP and
        the penalty use limits tightened by ``margin`` times each limit's
        scale; the fine-grid check does not.
    """

    u_max: float | tuple[float, ...] | None = None
    deflection_ratio: float | None = VALIDITY_THRESHOLD
    theta_min: float | tuple[float, ...] | None = None
    theta_max: float | tuple[float, ...] | None = None
    dtheta_max: float | tuple[float, ...] | None = None
    du_max: float | tuple[float, ...] | None = None
    margin: float | dict = 0.0

    def __post_init__(self) -> None:
        for name in ("u_max", "dtheta_max", "du_max"):
            object.__setattr__(self, name, _limits(getattr(self, name), name, positive=True))
        for name in ("theta_min", "theta_max"):
            object.__setattr__(self, name, _limits(getattr(self, name), name, positive=False))
        if self.deflection_ratio is not None:
            d = float(self.deflection_ratio)
            if not (np.isfinite(d) and d > 0):
                raise ValueError(f"PathConstraints.deflection_ratio must be > 0, got {self.deflection_ratio!r}")
            object.__setattr__(self, "deflection_ratio", d)
        raw = self.margin if isinstance(self.margin, dict) else {k: self.margin for k in CONSTRAINT_KINDS}
        unknown = set(raw) - set(CONSTRAINT_KINDS)
        if unknown:
            raise ValueError(f"PathConstraints.margin: unknown kind(s) {sorted(unknown)}; kinds: {CONSTRAINT_KINDS}")
        mg = {}
        for k in CONSTRAINT_KINDS:
            v = float(raw.get(k, 0.0))
            if not (np.isfinite(v) and 0.0 <= v < 0.5):
                raise ValueError(f"PathConstraints.margin must be in [0, 0.5), got {self.margin!r}")
            mg[k] = v
        object.__setattr__(self, "margin", mg)

    @classmethod
    def from_limits(cls, limits=None, *, deflection_ratio: float | None = VALIDITY_THRESHOLD, du_max=None,
                    theta_min=None, theta_max=None, margin: float | dict = 0.0) -> "PathConstraints":
        """The path constraints of a study's ``[limits]`` (a :class:`~flexopt.control.limits.JointLimits`).

        ``limits.torque`` -> ``u_max``, ``limits.velocity`` -> ``dtheta_max``: the
        same declaration the export checks, so a plan and its export obey one set
        of numbers.  The model-validity limit (``deflection_ratio``), the torque
        rate and the joint-angle range are planner keys (they have no export
        check).  ``limits.acceleration`` and ``limits.jerk`` are not path
        constraints of the planners (the export checks them); see
        :func:`unenforced_limit_kinds`.
        """
        u = getattr(limits, "torque", None) if limits is not None else None
        v = getattr(limits, "velocity", None) if limits is not None else None
        return cls(u_max=u, deflection_ratio=deflection_ratio, theta_min=theta_min, theta_max=theta_max,
                   dtheta_max=v, du_max=du_max, margin=margin)

    @classmethod
    def none(cls) -> "PathConstraints":
        """No constraint at all (not even the deflection limit)."""
        return cls(deflection_ratio=None)

    @property
    def kinds(self) -> tuple[str, ...]:
        """The active kinds, in :data:`CONSTRAINT_KINDS` order."""
        on = {"torque": self.u_max is not None, "deflection": self.deflection_ratio is not None,
              "theta": self.theta_min is not None or self.theta_max is not None,
              "dtheta": self.dtheta_max is not None, "torque_rate": self.du_max is not None}
        return tuple(k for k in CONSTRAINT_KINDS if on[k])

    @property
    def needs_torque(self) -> bool:
        """True when a torque or torque-rate limit is declared (the transcription needs Eq. (10) variables)."""
        return self.u_max is not None or self.du_max is not None

    def _vec(self, v, n: int, name: str) -> np.ndarray:
        a = np.atleast_1d(np.asarray(v, float))
        if a.size == 1:
            return np.full(n, float(a[0]))
        if a.size != n:
            raise ValueError(f"PathConstraints.{name} needs 1 or {n} values (one per joint), got {a.size}")
        return a.copy()

    def bounds(self, model) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """kind -> (lower (n,), upper (n,)) of the constrained quantity (±inf where a side is open)."""
        n = model.n
        out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for kind in self.kinds:
            if kind == "theta":
                lo = self._vec(self.theta_min, n, "theta_min") if self.theta_min is not None else np.full(n, -np.inf)
                hi = self._vec(self.theta_max, n, "theta_max") if self.theta_max is not None else np.full(n, np.inf)
                if np.any(lo >= hi):
                    raise ValueError(f"PathConstraints: theta_min {lo} must be below theta_max {hi}")
            else:
                if kind == "deflection":
                    L = self.deflection_ratio * model.link_lengths
                else:
                    name = {"torque": "u_max", "dtheta": "dtheta_max", "torque_rate": "du_max"}[kind]
                    L = self._vec(getattr(self, name), n, name)
                lo, hi = -L, L
            out[kind] = (lo, hi)
        return out

    def scales(self, model) -> dict[str, np.ndarray]:
        """kind -> (n,) size of each limit: the half-width (a symmetric limit itself), 1 rad for a one-sided theta."""
        out = {}
        for kind, (lo, hi) in self.bounds(model).items():
            both = np.isfinite(lo) & np.isfinite(hi)
            out[kind] = np.where(both, 0.5 * (hi - lo), 1.0)
        return out

    def nlp_bounds(self, model) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """:meth:`bounds` tightened by ``margin`` x :meth:`scales` (what the NLP and the penalty enforce)."""
        sc = self.scales(model)
        mg = self.margin
        return {k: (lo + mg[k] * sc[k], hi - mg[k] * sc[k]) for k, (lo, hi) in self.bounds(model).items()}

    def with_margin(self, margin: float, kind: str | None = None) -> "PathConstraints":
        """The same limits with another back-off (for every kind, or for one ``kind``)."""
        from dataclasses import replace

        mg = dict(self.margin)
        for k in (CONSTRAINT_KINDS if kind is None else (kind,)):
            mg[k] = margin
        return replace(self, margin=mg)


# ----------------------------------------------------------------------------- numeric side
def constraint_quantities(model, desired, kinds) -> dict[str, np.ndarray]:
    """kind -> (len(t), n) values of the constrained quantities along a DesiredMotion (Eq. 9-11 + Eq. 10).

    The torque rate is the second-order finite difference of ``u_ff`` on the
    grid of ``desired`` (which must have >= 3 increasing times).
    """
    out = {}
    for kind in kinds:
        if kind == "torque":
            out[kind] = np.asarray(desired.u_ff, float)
        elif kind == "deflection":
            out[kind] = model.tip_deflection(desired.Q)
        elif kind == "theta":
            out[kind] = np.asarray(desired.theta, float)
        elif kind == "dtheta":
            out[kind] = np.asarray(desired.dtheta, float)
        elif kind == "torque_rate":
            out[kind] = np.gradient(np.asarray(desired.u_ff, float), np.asarray(desired.t, float), axis=0,
                                    edge_order=2)
        else:  # pragma: no cover - closed set
            raise ValueError(f"unknown constraint kind {kind!r}")
    return out


def constraint_violations(model, desired, constraints: PathConstraints,
                          tightened: bool = True) -> dict[str, np.ndarray]:
    """kind -> (len(t), n) relative violations max(0, g - hi, lo - g) / scale (>= 0) along ``desired``.

    ``tightened``: against :meth:`PathConstraints.nlp_bounds` (the penalty's
    view, with the margin), else against the declared bounds.
    """
    bnd = constraints.nlp_bounds(model) if tightened else constraints.bounds(model)
    sc = constraints.scales(model)
    vals = constraint_quantities(model, desired, bnd.keys())
    out = {}
    for kind, (lo, hi) in bnd.items():
        g = vals[kind]
        with np.errstate(invalid="ignore"):
            v = np.maximum(np.maximum(g - hi[None, :], lo[None, :] - g), 0.0)
        out[kind] = np.nan_to_num(v, nan=np.inf) / sc[kind][None, :]
    return out


@dataclass(frozen=True)
class ConstraintRow:
    """One constraint (kind, joint/link index) checked on a fine grid.

    ``peak`` is the value where the activity is largest (at ``t_peak``);
    ``activity`` = 1 - (distance to the nearer bound) / scale, so 1 on the
    limit, 0 at the middle of a two-sided range (|g| / limit for a symmetric
    one), > 1 beyond it; ``violation`` = max over t of max(0, g - hi, lo - g)
    (in the quantity's unit) and ``relative_violation`` = violation / scale.
    ``multiplier``: for a row of a collocation solve, sum over the mesh of
    |Ipopt multiplier| in objective units per unit of the quantity (the
    objective's sensitivity to the limit), None otherwise.
    """

    kind: str
    index: int
    lower: float
    upper: float
    unit: str
    peak: float
    t_peak: float
    activity: float
    violation: float
    relative_violation: float
    multiplier: float | None = None

    @property
    def name(self) -> str:
        """``kind[i]`` with i = 1..n as in the paper (u_1, u_2)."""
        return f"{self.kind}[{self.index + 1}]"


@dataclass(frozen=True)
class ConstraintReport:
    """Fine-grid check of a plan against its :class:`PathConstraints` (see :func:`check_constraints`)."""

    rows: tuple[ConstraintRow, ...]
    n_points: int
    rtol: float
    t: np.ndarray = field(repr=False)

    @property
    def max_violation(self) -> dict[str, float]:
        """kind -> largest relative violation over its rows (0 when inside everywhere)."""
        out: dict[str, float] = {}
        for r in self.rows:
            out[r.kind] = max(out.get(r.kind, 0.0), r.relative_violation)
        return out

    @property
    def worst_violation(self) -> float:
        """Largest relative violation of any row (0.0 without rows)."""
        return max((r.relative_violation for r in self.rows), default=0.0)

    @property
    def satisfied(self) -> bool:
        """True when every row's relative violation is <= ``rtol``."""
        return self.worst_violation <= self.rtol

    @property
    def binding(self) -> ConstraintRow | None:
        """The row that limits the plan: largest multiplier when multipliers are known, else largest activity."""
        if not self.rows:
            return None
        mult = [r for r in self.rows if r.multiplier is not None]
        if mult and max(r.multiplier for r in mult) > 0:
            return max(mult, key=lambda r: r.multiplier)
        return max(self.rows, key=lambda r: r.activity)

    def row(self, kind: str, index: int) -> ConstraintRow:
        """The row of one constraint (KeyError when it is not declared)."""
        for r in self.rows:
            if r.kind == kind and r.index == index:
                return r
        raise KeyError(f"no constraint {kind}[{index + 1}] in this report")

    def records(self) -> list[dict]:
        """One plain dict per row (for tables): name, kind, index, limits, peak, activity, violations, multiplier."""
        return [{"constraint": r.name, "kind": r.kind, "index": r.index, "lower": r.lower, "upper": r.upper,
                 "unit": r.unit, "peak": r.peak, "t_peak": r.t_peak, "activity": r.activity,
                 "violation": r.violation, "relative_violation": r.relative_violation, "multiplier": r.multiplier}
                for r in self.rows]

    def summary(self) -> dict:
        """Flat scalars for a table row: ``constraints_satisfied``, ``worst_violation``, the binding row
        (``binding_constraint``, ``binding_activity``, ``binding_multiplier``) and ``activity_<kind>_<i>`` per row."""
        b = self.binding
        out = {"constraints_satisfied": bool(self.satisfied), "worst_violation": float(self.worst_violation),
               "binding_constraint": b.name if b is not None else None,
               "binding_activity": float(b.activity) if b is not None else None,
               "binding_multiplier": (float(b.multiplier) if b is not None and b.multiplier is not None else None)}
        for r in self.rows:
            out[f"activity_{r.kind}_{r.index + 1}"] = float(r.activity)
            out[f"peak_{r.kind}_{r.index + 1}"] = float(r.peak)
        return out

    def with_multipliers(self, multipliers: dict | None) -> "ConstraintReport":
        """The same report with ``multiplier`` filled from ``{(kind, index): value}``."""
        if not multipliers:
            return self
        from dataclasses import replace

        rows = tuple(replace(r, multiplier=multipliers.get((r.kind, r.index))) for r in self.rows)
        return replace(self, rows=rows)


def check_constraints(model, recursion, constraints: PathConstraints, n_points: int = 4001,
                      rtol: float = DEFAULT_CONSTRAINT_RTOL) -> ConstraintReport | None:
    """Verify a plan on ``n_points`` uniform times of [t0, tf] by the numeric path (module docstring).

    ``recursion`` is the :class:`~flexopt.control.recursion.RecursionResult`
    of the plan's joint trajectory (its ``desired(t)`` gives Theta_d, Q_d and
    the Eq. (10) feedforward).  Returns None when the recursion failed (there
    is no desired motion to check).
    """
    if recursion is None or not recursion.ok:
        return None
    if int(n_points) < 3:
        raise ValueError(f"n_points must be >= 3, got {n_points}")
    t = np.linspace(recursion.t0, recursion.tf, int(n_points))
    des = recursion.desired(t)
    bnd = constraints.bounds(model)
    sc = constraints.scales(model)
    vals = constraint_quantities(model, des, bnd.keys())
    rows = []
    for kind, (lo, hi) in bnd.items():
        g = vals[kind]
        for i in range(model.n):
            gi = g[:, i]
            dist = np.minimum(hi[i] - gi, gi - lo[i])  # > 0 inside; inf-safe: one side may be infinite
            act = 1.0 - dist / sc[kind][i]
            k = int(np.nanargmax(act))
            viol = float(np.max(np.maximum(np.maximum(gi - hi[i], lo[i] - gi), 0.0)))
            rows.append(ConstraintRow(kind, i, float(lo[i]), float(hi[i]), CONSTRAINT_UNITS[kind], float(gi[k]),
                                      float(t[k]), float(act[k]), viol, viol / float(sc[kind][i])))
    return ConstraintReport(tuple(rows), int(n_points), float(rtol), t)


# ----------------------------------------------------------------------------- Pyomo side
@dataclass(frozen=True)
class PointExpressions:
    """The Pyomo expressions of one mesh point that path constraints need (u only at collocation points)."""

    theta: list
    dtheta: list
    Q: list
    u: list | None


def _element_interpolation(m, dense: int, colloc: set):
    """[(s, [(node, weight), ...]), ...]: ``dense`` extra points in every gap between mesh points, each with
    the Lagrange weights of its element's collocation polynomial (nodes: the element start and the
    element's collocation points, the basis of pyomo.dae's Legendre and Radau schemes)."""
    fe = sorted(m.s.get_finite_elements())
    pts = sorted(m.s)
    out = []
    for a, b in zip(fe[:-1], fe[1:]):
        inner = [p for p in pts if a < p < b]
        nodes = [a] + inner + ([b] if b in colloc else [])
        if len(nodes) < 2:
            nodes = [a, b]
        grid = [a] + inner + [b]
        for lo, hi in zip(grid[:-1], grid[1:]):
            for k in range(1, dense + 1):
                x = lo + (hi - lo) * k / (dense + 1)
                w = []
                for j, pj in enumerate(nodes):
                    lj = 1.0
                    for q, pq in enumerate(nodes):
                        if q != j:
                            lj *= (x - pq) / (pj - pq)
                    w.append((pj, lj))
                out.append((x, w))
    return out


def add_path_constraints(m, model, constraints: PathConstraints, T, point, colloc=None, dense: int = 2) -> None:
    """Ranged constraints ``lo <= g <= hi`` (the :meth:`PathConstraints.nlp_bounds`) on a discretised model.

    ``point(s)`` returns the :class:`PointExpressions` of mesh point ``s``;
    ``T`` is the motion duration (a float, or a Pyomo variable with free t_f);
    ``colloc`` the ordered collocation points (default ``m.colloc``).  theta,
    theta' and the deflection are constrained at every point of ``m.s`` and
    at ``dense`` points in every gap between them, where the states are the
    element's collocation polynomial (a linear combination of its mesh
    values: a peak between mesh points is seen); the torque at the
    collocation points; the torque rate by the difference quotient between
    consecutive collocation points.  The rows are recorded
    in ``m.path_rows`` ({(kind, i): [(constraint data, d rhs / d limit)]}) for
    :func:`constraint_multipliers`, and an IMPORT ``dual`` suffix is declared.
    """
    import pyomo.environ as pyo

    bnd = constraints.nlp_bounds(model)
    if not bnd:
        return
    colloc = list(m.colloc if colloc is None else colloc)
    cset = set(colloc)
    pts = sorted(m.s)
    tipM = model.tip_matrix
    rows: dict[tuple[str, int], list] = {}
    lists = {}
    for kind in bnd:
        lists[kind] = pyo.ConstraintList()
        m.add_component(f"path_{kind}", lists[kind])

    def ranged(kind, i, expr, per=1.0):
        """lo per <= expr <= hi per; ``per`` converts the quantity's unit into expr's (a float or an expression)."""
        lo, hi = bnd[kind][0][i], bnd[kind][1][i]
        for side, lim in (("lo", lo), ("hi", hi)):
            if np.isfinite(lim):
                rhs = float(lim) * per
                c = lists[kind].add(expr - rhs >= 0 if side == "lo" else expr - rhs <= 0)
                rows.setdefault((kind, i), []).append((c, per))

    state_kinds = [k for k in ("theta", "dtheta", "deflection") if k in bnd]
    cache = {}

    def state_exprs(s):
        """kind -> n expressions of the state kinds at mesh point s."""
        if s not in cache:
            p = point(s)
            e = {"theta": p.theta, "dtheta": p.dtheta}
            if "deflection" in bnd:
                e["deflection"] = [sum(float(tipM[i, j]) * p.Q[j] for j in range(model.ne) if tipM[i, j] != 0.0)
                                   for i in range(model.n)]
            cache[s] = (e, p)
        return cache[s]

    for s in pts:
        e, p = state_exprs(s)
        for i in range(model.n):
            for kind in state_kinds:
                ranged(kind, i, e[kind][i])
            if "torque" in bnd and s in cset:
                ranged("torque", i, p.u[i])
    if state_kinds and dense > 0:
        for _, weights in _element_interpolation(m, int(dense), cset):
            for kind in state_kinds:
                for i in range(model.n):
                    ranged(kind, i, sum(w * state_exprs(pj)[0][kind][i] for pj, w in weights))
    if "torque_rate" in bnd:
        us = [point(s).u for s in colloc]
        for a in range(len(colloc) - 1):
            ds = float(colloc[a + 1] - colloc[a])
            per = float(ds * T) if isinstance(T, (int, float)) else ds * T
            for i in range(model.n):
                ranged("torque_rate", i, us[a + 1][i] - us[a][i], per)
    m.path_rows = rows
    if not hasattr(m, "dual"):
        m.dual = pyo.Suffix(direction=pyo.Suffix.IMPORT)


def constraint_multipliers(m, objective_scale: float = 1.0) -> dict[tuple[str, int], float] | None:
    """{(kind, i): sum over the mesh of |multiplier|} x ``objective_scale`` after a solve, None without duals.

    With the objective ``cost / objective_scale`` handed to Ipopt, the values
    are in the cost's own units per unit of the constrained quantity: how
    much the optimum would improve per unit of relaxation of that limit at
    every point (first order).
    """
    import pyomo.environ as pyo

    rows = getattr(m, "path_rows", None)
    dual = getattr(m, "dual", None)
    if not rows or dual is None or len(dual) == 0:
        return None
    out = {}
    for key, cons in rows.items():
        tot = 0.0
        for c, per in cons:  # d(rhs)/d(limit) = per (1, or ds T for the torque rate)
            tot += abs(dual.get(c, 0.0) or 0.0) * abs(float(pyo.value(per)))
        out[key] = float(objective_scale) * tot
    return out


def unenforced_limit_kinds(limits) -> tuple[str, ...]:
    """The kinds of a :class:`~flexopt.control.limits.JointLimits` that :meth:`PathConstraints.from_limits` does not
    turn into path constraints (acceleration, jerk): the export checks them, the planners do not."""
    if limits is None:
        return ()
    return tuple(k for k in limits.kinds if k not in ("torque", "velocity"))
