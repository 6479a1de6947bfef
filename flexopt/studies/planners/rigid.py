"""``kind = "rigid"``: baseline 1, the quintic followed with the rigid computed torque (Q_d = 0) and the same PD."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Literal

from .base import PlannerSpec, PlanProblem, register_planner

if TYPE_CHECKING:
    from ...planners.result import PlannerResult

__all__ = ["RigidPlanner"]


@register_planner(role="baseline")
class RigidPlanner(PlannerSpec):
    """Baseline 1: quintic with the rigid computed torque (Q_d = 0) plus the same PD."""

    kind: Literal["rigid"]

    def plan(self, problem: PlanProblem) -> PlannerResult:
        """The quintic Theta0 -> Theta_f in t_f (its desired source is the baseline role's rigid computed torque)."""
        from ...planners.result import PlannerResult
        from ...trajectories.polynomial import quintic

        start = time.perf_counter()
        traj = quintic(problem.theta0, problem.thetaf, problem.tf)
        return PlannerResult.planned(traj, seconds=time.perf_counter() - start)
