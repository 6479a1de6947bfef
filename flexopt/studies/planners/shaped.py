"""``kind = "shaped"``: baseline 2, a ZV/ZVD/EI input-shaped quintic with the rigid computed torque (refs. [4], [15])."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import Field, model_validator

from ...planners.result import PlannerResult
from ...trajectories.kinds import SHAPER_KINDS
from .base import PlannerSpec, PlanNotApplicable, PlanProblem, register_planner

__all__ = ["ShapedPlanner", "ShapedPlan"]


@dataclass(frozen=True)
class ShapedPlan(PlannerResult):
    """A shaped quintic: the :class:`PlannerResult` plus the shaper's name and duration (s)."""

    shaper: str
    shaper_duration: float


@register_planner(role="baseline")
class ShapedPlanner(PlannerSpec):
    """Baseline 2: ZV/ZVD/EI input-shaped quintic tuned to the first locked mode at Theta_f.

    ``shaper = "ei"`` (extra-insensitive) takes ``v_tol``, the vibration it
    accepts at the design frequency (a fraction, default 0.05 = 5 %).
    """

    kind: Literal["shaped"]
    shaper: Literal[SHAPER_KINDS] = "zvd"
    v_tol: Annotated[float, Field(gt=0, lt=1)] | None = None
    """EI shaper only: the residual vibration accepted at the design frequency (fraction, default 0.05)."""

    @model_validator(mode="after")
    def _v_tol_is_ei(self):
        if self.v_tol is not None and self.shaper != "ei":
            raise ValueError(f"v_tol is the EI shaper's option; shaper {self.shaper!r} takes none "
                             "(set shaper = \"ei\" or remove v_tol)")
        return self

    def plan(self, problem: PlanProblem) -> ShapedPlan:
        """The shaped quintic ending at t_f; not applicable when the shaper is longer than the motion."""
        from ...simulation.baselines import shaped_desired

        start = time.perf_counter()
        options = {"v_tol": float(self.v_tol)} if self.v_tol is not None else {}
        try:
            src = shaped_desired(problem.model, problem.theta0, problem.thetaf, problem.tf, kind=self.shaper,
                                 **options)
        except ValueError as exc:  # the shaper leaves no time for the base motion at this t_f
            raise PlanNotApplicable(str(exc)) from None
        sh = src.shaper
        return ShapedPlan("planned", src.name, float("nan"), float("nan"), src.trajectory, None,
                          time.perf_counter() - start, shaper=sh.name, shaper_duration=float(sh.duration))
