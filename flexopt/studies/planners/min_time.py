"""``kind = "min_time"``: the shortest rest-to-rest motion within ``[limits]`` and the validity limit (issue 12).

The entry's ``tf`` does not fix the duration: with ``method = "collocation"``
(free t_f over scaled time, free joint motion, :class:`~flexopt.planners.MinTimeProblem`
with mesh refinement, :func:`~flexopt.planners.refine_mesh`) it is the
duration of the fixed-t_f warm start; with ``method = "polynomial"`` (bisection
with the Eq. (15) planner, :func:`~flexopt.planners.polynomial_min_time`) the top
of the bisection bracket.  The plan's own duration is t_f,min (``tf_min`` in
``plans``/``mintime.csv``); the closed loop runs that plan.  Limits: the
study's ``[limits]`` torque and velocity, plus the entry's
``deflection_ratio`` (default 10 %), ``torque_rate`` and joint-angle range
(:class:`.limits.LimitsKeys`).  Infeasible limits are a status
(``infeasible``, ``restoration_failure``), never an error.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, ClassVar, Literal

from pydantic import Field, model_validator

from ...planners.options import DEFAULT_STARTS, NFE_MIN, SCHEMES
from ..specs import Pos
from .base import PlannerSpec, PlanProblem, register_planner
from .collocation import MAX_NFE, Ncp, Nfe
from .limits import LimitsKeys

if TYPE_CHECKING:
    from ...planners.result import PlannerResult

__all__ = ["MinTimePlanner"]


@register_planner(role="method")
class MinTimePlanner(PlannerSpec, LimitsKeys):
    """Minimum-time rest-to-rest motion within [limits] and the 10 % validity limit (t_f is the result)."""

    always_within_limits: ClassVar[bool] = True

    kind: Literal["min_time"]
    method: Literal["collocation", "polynomial"] = "collocation"
    """``collocation``: free t_f, free joint motion (Ipopt); ``polynomial``: bisection with Eq. (15)."""
    nfe: Nfe = 20
    """Collocation: finite elements of the first mesh."""
    max_nfe: Annotated[int, Field(ge=NFE_MIN, le=2 * MAX_NFE)] = 80
    """Collocation: the refinement stops beyond this many elements."""
    ncp: Ncp = 3
    scheme: Literal[SCHEMES] | None = None
    tf_lower: Pos = 0.5
    """Lower bound of t_f (s): of the t_f variable, or the bottom of the bisection bracket."""
    tf_upper: Pos = 20.0
    """Upper bound of the t_f variable (s; collocation)."""
    smoothness_weight: Pos = 1e-4
    """eps of the collocation objective t_f + eps R (module docstring of flexopt.planners.min_time)."""
    m: Annotated[int, Field(ge=1, le=12)] = 5
    """Polynomial: free coefficients per joint of Eq. (15)."""
    tf_tol: Pos = 0.01
    """Polynomial: width of the final bisection bracket (s)."""
    J_tol: Pos = 1e-6
    """Rest-to-rest tolerance of the re-run (J of Eq. 14 by backward recursion)."""
    starts: list[Literal[DEFAULT_STARTS]] = Field(default_factory=lambda: list(DEFAULT_STARTS), min_length=1)
    """Collocation: the starts of the multi-start (each mesh-refined; the verified optimum of least objective is
    the answer, every start's t_f is in mintime.csv): ``fixed-tf`` (the fixed-t_f optimum at the entry's tf),
    ``eq15`` (the Eq. 15 plan with J = 0 closest to the quintic at tf), ``fixed-tf-short`` (at 0.8 tf)."""
    lower_bound: bool = True
    """Collocation: test t_f 1 % below the answer for a rest-to-rest motion within the limits (the bound)."""

    @model_validator(mode="after")
    def _bounds(self):
        if not self.tf_lower < self.tf_upper:
            raise ValueError(f"tf_lower ({self.tf_lower}) must be below tf_upper ({self.tf_upper})")
        if self.max_nfe < self.nfe:
            raise ValueError(f"max_nfe ({self.max_nfe}) must be >= nfe ({self.nfe})")
        return self

    def plan(self, problem: PlanProblem) -> PlannerResult:
        """t_f,min by the entry's method, its plan verified on the fine grid (statuses, never raised)."""
        pc = self.path_constraints(problem.limits)
        if self.method == "polynomial":
            from ...planners.min_time import polynomial_min_time

            return polynomial_min_time(problem.model, problem.theta0, problem.thetaf, pc, m=int(self.m),
                                       tf_bracket=(float(self.tf_lower), float(problem.tf)), tf_tol=float(self.tf_tol),
                                       J_tol=float(self.J_tol), rtol=problem.rtol, atol=problem.atol)
        from ...planners.mesh import refine_mesh
        from ...planners.min_time import MinTimeProblem, multistart_min_time

        guess = min(max(float(problem.tf), float(self.tf_lower)), float(self.tf_upper))
        opts = {"ncp": int(self.ncp), "rtol": problem.rtol, "atol": problem.atol}
        if self.scheme:
            opts["scheme"] = self.scheme

        def make(nfe: int):
            return MinTimeProblem(problem.model, problem.theta0, problem.thetaf, pc,
                                  tf_bounds=(float(self.tf_lower), float(self.tf_upper)), tf_guess=guess,
                                  smoothness_weight=float(self.smoothness_weight), J_tol=float(self.J_tol),
                                  nfe=nfe, **opts)

        if len(self.starts) == 1 and not self.lower_bound:
            return refine_mesh(make, nfe=int(self.nfe), max_nfe=int(self.max_nfe), J_tol=float(self.J_tol)).result
        return multistart_min_time(make, starts=tuple(self.starts), nfe=int(self.nfe), max_nfe=int(self.max_nfe),
                                   J_tol=float(self.J_tol), lower_bound=self.lower_bound).result

    def cost_hint(self, n: int, ne: int) -> float:
        """Several NLPs (warm start, continuation, refinement) or ~8 bisection searches."""
        if self.method == "polynomial":
            return 8 * (1.0 + 10.0 * n * self.m)
        return 80.0 * self.nfe * self.ncp / 3 * (len(self.starts) + self.lower_bound)

    def check(self, study, n: int, ne: int):
        """The limit keys against the arm."""
        return self.limits_issues(study, n)
