"""``kind = "quintic"``: the Sec. 3.2 quintic with the backward recursion (the paper's method for slow motion)."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Literal

from .base import PlannerSpec, PlanProblem, register_planner

if TYPE_CHECKING:
    from ...planners.result import PlannerResult

__all__ = ["QuinticPlanner"]


@register_planner(role="method")
class QuinticPlanner(PlannerSpec):
    """The Sec. 3.2 quintic with the backward recursion (the method for slow motion)."""

    kind: Literal["quintic"]

    def plan(self, problem: PlanProblem) -> PlannerResult:
        """The quintic Theta0 -> Theta_f in t_f, with its J (Eq. 14, identity weights) from the backward recursion."""
        from ...control.recursion import backward_recursion
        from ...planners.cost import initial_elastic_cost
        from ...planners.result import PlannerResult
        from ...trajectories.polynomial import quintic

        start = time.perf_counter()
        traj = quintic(problem.theta0, problem.thetaf, problem.tf)
        rec = backward_recursion(problem.model, traj, rtol=problem.rtol, atol=problem.atol)
        J = initial_elastic_cost(*rec.elastic_error) if rec.ok else math.nan
        return PlannerResult.planned(traj, J=J, seconds=time.perf_counter() - start)
