"""``kind = "collocation"``: Eq. (16) by direct collocation (pyomo.dae + Ipopt), or the free joint motion.

``cross_check = "<planner name>"`` pairs the entry with another planner of
the same Eq. (15) problem (typically the shooting one, ``kind = "optimal"``) (same m, K1, K2, torque_weight, u_max, and a common
t_f): the runner writes ``crosschecks.csv`` (J, J~, the B difference, the
trajectory difference) and the report draws both plans on one figure.

``solver`` picks a Pyomo Ipopt interface (default: the first that really
solves, :func:`flexopt.solvers.default_solver`); ``solver_options`` sets Ipopt
options, validated against their declarations in
:data:`flexopt.solvers.IPOPT_OPTIONS` (name, type, range)::

    [[planners]]
    kind = "collocation"
    m = 2

    [planners.solver_options]      # this entry's Ipopt options
    max_iter = 200
    tol = 1e-9
    mu_strategy = "adaptive"

A solve that does not converge is a failure (status ``solver_failed``, Ipopt's
termination condition recorded): the run exits with code 1 and the point is
recomputed next time.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from ...planners.options import NCP_RANGE, NFE_MIN, SCHEMES
from ...solvers import DEFAULT_SOLVERS, IPOPT_OPTIONS, check_ipopt_option
from ..errors import Issue, did_you_mean
from ..specs import Pos, PosBound
from .base import PlannerSpec, PlanProblem, register_planner
from .cost import CostSpec
from .limits import LimitsKeys

if TYPE_CHECKING:
    from ...planners.result import PlannerResult

__all__ = ["CollocationPlanner", "Nfe", "Ncp", "MAX_NFE", "ipopt_solver_options"]

MAX_NFE = 400
"""The most finite elements a study entry asks for (a bound of the study's size; the domain's rule is ``NFE_MIN``)."""
Nfe = Annotated[int, Field(ge=NFE_MIN, le=MAX_NFE)]
"""Finite elements of a transcription (:data:`flexopt.planners.options.NFE_MIN` up to :data:`MAX_NFE`)."""
Ncp = Annotated[int, Field(ge=NCP_RANGE[0], le=NCP_RANGE[1])]
"""Collocation points per element (:data:`flexopt.planners.options.NCP_RANGE`)."""


def ipopt_solver_options(v):
    """[planners.solver_options]: each Ipopt option checked against IPOPT_OPTIONS (the one check every
    Pyomo planner entry uses); errors at the option's key with the expected values."""
    if v is None:
        return v
    if not isinstance(v, dict):
        raise ValueError("solver_options must be a table of Ipopt options")
    out = {}
    for name, value in v.items():
        why = check_ipopt_option(name, value)
        if why is None:
            out[name] = float(value) if IPOPT_OPTIONS[name].kind is float else value
            continue
        opt = IPOPT_OPTIONS.get(name)
        hint = (did_you_mean(name, IPOPT_OPTIONS) if opt is None else
                did_you_mean(value, opt.choices) if opt.choices and isinstance(value, str) else None)
        why += f"; did you mean {hint!r}?" if hint else ""
        expected = "one of: " + ", ".join(IPOPT_OPTIONS) if opt is None else opt.expected
        raise PydanticCustomError("option_error", "{message}",
                                  {"message": why, "key": name, "expected": expected})
    return out



@register_planner(role="method")
class CollocationPlanner(PlannerSpec, CostSpec, LimitsKeys):
    """Eq. (16) by direct collocation (pyomo.dae + Ipopt); ``free = true``: free joint trajectory.

    ``within_limits = true``: hard path constraints (``[limits]`` torque and velocity,
    ``deflection_ratio``, ``torque_rate``, joint range) in the transcription, checked on the
    fine grid after the solve.
    """

    bookkeeping: ClassVar[frozenset[str]] = PlannerSpec.bookkeeping | {"cross_check"}

    kind: Literal["collocation"]
    m: Annotated[int, Field(ge=1, le=12)] = 5
    nfe: Nfe = 20
    ncp: Ncp = 3
    scheme: Literal[SCHEMES] | None = None
    free: bool = False
    """``true``: the joint motion itself is collocated (jerk-driven), a bound for every polynomial planner."""
    jerk_weight: Pos | None = None
    """Free trajectory only: jerk regularisation relative to the quintic's J~."""
    u_bound: PosBound = None
    """Free trajectory only: hard torque bounds |u_i| <= u_bound_i (N m)."""
    cross_check: str | None = None
    """Name of the shooting planner of the same problem this entry cross-checks (crosschecks.csv)."""
    solver: Literal[DEFAULT_SOLVERS] | None = None
    """Pyomo Ipopt interface (default: the first that really solves)."""
    solver_options: dict[str, Any] | None = None
    """Ipopt options (``[planners.solver_options]``), checked against :data:`flexopt.solvers.IPOPT_OPTIONS`."""

    @field_validator("solver_options", mode="before")
    @classmethod
    def _ipopt(cls, v):
        return ipopt_solver_options(v)

    @model_validator(mode="after")
    def _free_only(self):
        if not self.free and (self.jerk_weight is not None or self.u_bound is not None):
            raise ValueError("jerk_weight and u_bound apply to the free trajectory only (free = true)")
        if self.free and self.cross_check is not None:
            raise ValueError("cross_check pairs an Eq. (15) polynomial plan; the free trajectory has no B")
        return self

    def problem(self, p: PlanProblem):
        """The :class:`~flexopt.planners.CollocationPlanProblem` (or, with ``free``, the
        :class:`~flexopt.planners.FreeTrajectoryProblem`) of this entry at the study's tolerances."""
        opts: dict[str, Any] = {"nfe": int(self.nfe), "ncp": int(self.ncp), "rtol": p.rtol, "atol": p.atol}
        if self.scheme:
            opts["scheme"] = self.scheme
        if self.solver:
            opts["solver"] = self.solver
        if self.solver_options:
            opts["ipopt_options"] = dict(self.solver_options)
        common = self.cost_options()
        pc = self.path_constraints(p.limits)
        if pc is not None:
            common["constraints"] = pc
        if self.free:
            from ...planners.free_trajectory import FreeTrajectoryProblem

            if self.jerk_weight is not None:
                common["jerk_weight"] = float(self.jerk_weight)
            if self.u_bound is not None:
                common["u_bound"] = self.u_bound
            return FreeTrajectoryProblem(p.model, p.theta0, p.thetaf, p.tf, **common, **opts)
        from ...planners.collocation import CollocationPlanProblem

        return CollocationPlanProblem(p.model, p.theta0, p.thetaf, p.tf, m=int(self.m), **common, **opts)

    def cost_hint(self, n: int, ne: int) -> float:
        """Building and solving the NLP: ~20 recursions' worth per finite element."""
        return 20.0 * self.nfe * self.ncp / 3

    def plan(self, problem: PlanProblem) -> PlannerResult:
        """Solve the collocation problem with Ipopt from the quintic (one retry on failure)."""
        return self.problem(problem).solve()

    def check(self, study, n: int, ne: int) -> list[Issue]:
        """K1, K2, u_max against the arm; ``cross_check`` names a planner of the same problem and a common t_f."""
        issues = self.cost_issues(n, ne) + self.limits_issues(study, n)
        partner, bad = self.cross_check_partner(study, 'the name of a shooting planner (kind = "optimal") of the '
                                                       'same problem')
        if partner is None:
            return issues + bad
        same = (isinstance(partner, CostSpec) and getattr(partner, "m", None) == self.m
                and not getattr(partner, "free", False) and partner.same_cost(self))
        if not same:
            issues.append(Issue("cross_check", f"planner {partner.label!r} does not plan the same Eq. (15) problem",
                                self.cross_check, f"a planner with m = {self.m} and the same K1, K2, torque_weight, "
                                "u_max (e.g. kind = \"optimal\")"))
        else:
            issues += self.common_tf_issues(study, partner)
        return issues
