"""``kind = "optimal"``: Eq. (15)-(16) by shooting -- the paper's Nelder-Mead (or L-BFGS-B, SLSQP, least squares)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field

from ...planners.options import METHODS
from .base import PlannerSpec, PlanProblem, register_planner
from .cost import CostSpec
from .limits import LimitsKeys

if TYPE_CHECKING:
    from ...planners.shooting import OptimalPlanProblem, PlanResult

__all__ = ["OptimalPlanner"]


@register_planner(role="method")
class OptimalPlanner(PlannerSpec, CostSpec, LimitsKeys):
    """Eq. (15)-(16): polynomial with m free coefficients per joint minimising Eq. (14) (shooting).

    ``within_limits = true``: the best motion at this t_f within ``[limits]`` and the
    validity limit, by an exterior penalty (``penalty_weight``) verified on the fine grid.
    """

    bookkeeping: ClassVar[frozenset[str]] = PlannerSpec.bookkeeping | {"compare_m"}

    kind: Literal["optimal"]
    m: Annotated[int, Field(ge=1, le=12)] = 5
    optimizer: Literal[METHODS] = "nelder-mead"
    maxiter: Annotated[int, Field(ge=1, le=100000)] | None = None
    target_ratio: Annotated[float, Field(gt=0, lt=1)] | None = None
    """Stop as soon as J~ <= target_ratio x J~ of the quintic (e.g. 1e-6)."""
    compare_m: list[Annotated[int, Field(ge=1, le=12)]] = Field(default_factory=list, max_length=8)
    """Further m values planned (no simulation) for the Fig. 18 comparison."""
    penalty_weight: Annotated[float, Field(gt=0)] = 1e3
    """``within_limits`` only: weight of the constraint penalty (raised x10 while the fine-grid check fails)."""

    def problem(self, p: PlanProblem) -> OptimalPlanProblem:
        """The :class:`~flexopt.planners.OptimalPlanProblem` of this entry at the study's tolerances."""
        from ...planners.shooting import OptimalPlanProblem

        pc = self.path_constraints(p.limits)
        extra = {} if pc is None else {"constraints": pc, "penalty_weight": float(self.penalty_weight)}
        return OptimalPlanProblem(p.model, p.theta0, p.thetaf, p.tf, m=self.m, rtol=p.rtol, atol=p.atol,
                                  **self.cost_options(), **extra)

    def plan(self, problem: PlanProblem) -> PlanResult:
        """Minimise J~ from the quintic with the entry's optimiser (stopping at the target when given)."""
        prob = self.problem(problem)
        kw: dict = {"method": self.optimizer}
        if self.maxiter:
            kw["maxiter"] = int(self.maxiter)
        if self.target_ratio:
            kw["target"] = float(self.target_ratio) * float(prob.cost(np.zeros(prob.shape)))
        return prob.solve(**kw)

    def cost_hint(self, n: int, ne: int) -> float:
        """Recursions of the search (measured on the paper study; orders tasks only).

        Least squares: ~10 per free coefficient.  Nelder-Mead: ~120 per coefficient when a target
        J ~ 0 is reachable (n m >= 2 ne coefficients for the 2 ne initial elastic states), else it
        runs to convergence: ~60 per coefficient squared.
        """
        dim = n * self.m
        if self.optimizer == "least-squares":
            return 1.0 + 10.0 * dim
        if self.optimizer == "nelder-mead":
            return 1.0 + (120.0 * dim if self.target_ratio and dim >= 2 * ne else 60.0 * dim**2)
        return 1.0 + 50.0 * dim

    def variants(self) -> list[PlannerSpec]:
        """The same entry at each ``compare_m`` (other than ``m``)."""
        return [self.model_copy(update={"m": int(m)}) for m in self.compare_m if m != self.m]

    def check(self, study, n: int, ne: int):
        """K1, K2, u_max against the arm (the planner's own checks), the limit keys."""
        return self.cost_issues(n, ne) + self.limits_issues(study, n)
