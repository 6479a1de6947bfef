"""``kind = "robust"``: Eq. (15) shaped for the closed loop over an ensemble of plants (flexopt.planners.robust).

The entry declares the ensemble (``ranges`` of m_tip_scale, EI_scale, plant_damping;
``rule`` corners or Gauss-Hermite nodes), the statistic (mean or worst case), the
closed loop the objective runs (``Kp``, ``Kd``, ``sample_period``: the controller
the plan will be executed with) and the torque penalty.  The ensemble's rules are
:class:`~flexopt.planners.robust.Ensemble`'s (checked by building it, errors at
the entry's key).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Annotated, Literal

import numpy as np
from pydantic import Field

from ...planners.options import PROX_WEIGHT, STATISTICS
from ..errors import Issue
from ..specs import EnsembleKeys, GainDesignKeys, NonNeg, NonNegList, Pos, PosList
from .base import PlannerSpec, PlanProblem, register_planner

if TYPE_CHECKING:
    from ...control.feedback import ConstantGain
    from ...planners.robust import RobustPlanProblem, RobustPlanResult

__all__ = ["RobustKeys", "RobustPlanner", "ROBUST_PROBLEM_KEYS"]

#: the keys that make the robust problem (a cross-check partner must declare the same)
ROBUST_PROBLEM_KEYS = ("m", "ranges", "rule", "order", "statistic", "feedforward", "Kp", "Kd", "window",
                       "torque_weight", "u_max", "u_limit", "u_limit_ratio")


class RobustKeys(PlannerSpec, EnsembleKeys):
    """The keys of the robust problem (ensemble, statistic, closed loop, torque terms), shared by its solvers."""

    m: Annotated[int, Field(ge=1, le=12)] = 5
    statistic: Literal[STATISTICS] = "mean"
    feedforward: Literal["nominal", "mean"] = "nominal"
    """Planning model of the recursion and feedforward: the nominal model or the ensemble's mean plant."""
    Kp: NonNegList = None
    Kd: NonNegList = None
    """The closed loop's joint gains (default: the paper's 13, 10 and 0.2, 0.2)."""
    window: Pos = 1.0
    """Residual window after t_f (s) of the objective."""
    torque_weight: NonNeg = 0.0
    u_max: PosList = None
    u_limit: PosList = None
    """Soft bound on the feedforward torques (N m per joint)."""
    u_limit_ratio: Pos | None = None
    """Instead of u_limit: the bound as a factor on the method's (the start plan's) peak feedforward torques."""

    def gain(self) -> ConstantGain:
        """The closed loop's constant gains."""
        from ...control.feedback import ConstantGain

        paper = ConstantGain.paper()
        return ConstantGain(np.asarray(paper.Kp if self.Kp is None else self.Kp, float),
                            np.asarray(paper.Kd if self.Kd is None else self.Kd, float))

    def desired_source(self, model, trajectory, rtol: float, atol: float):
        """The recursion and feedforward on the planning model (the ensemble's mean plant for feedforward = "mean")."""
        from ...simulation.baselines import desired_source

        if self.feedforward == "mean":
            model = self.ensemble().mean_plant().plant(model)
        return desired_source(self.role, model, trajectory, rtol=rtol, atol=atol)

    def robust_issues(self, n: int) -> list[Issue]:
        """The ensemble's rules (ranges, rule) and the vector lengths against n."""
        issues = self.ensemble_issues()
        for key in ("Kp", "Kd", "u_max", "u_limit"):
            v = getattr(self, key)
            if v is not None and len(v) != n:
                issues.append(Issue(key, f"has {len(v)} entries but the arm has {n} joints", v, f"{n} values"))
        if self.torque_weight > 0 and self.u_max is None:
            issues.append(Issue("u_max", "torque_weight > 0 needs u_max", None, f"{n} positive torques (N m)"))
        return issues

    def check(self, study, n: int, ne: int) -> list[Issue]:
        """The ensemble's rules (ranges, rule) and the vector lengths against n."""
        return self.robust_issues(n)


@register_planner(role="method")
class RobustPlanner(RobustKeys, GainDesignKeys):
    """Eq. (15) minimising the mean or worst closed-loop residual over an ensemble of plants (shooting).

    ``gains = "design"``: the closed loop's gains are first chosen for the start plan by
    :func:`~flexopt.planners.robust.design_gains` (``Kp`` the base, ``kp_scales``,
    ``kd_fractions``, ``joint_tol``); run the plan with a ``kind = "designed"``
    controller of the same keys.
    """

    kind: Literal["robust"]
    gains: Literal["given", "design", "strain_rate"] = "given"
    """The closed loop's gains: Kp, Kd as given, or designed on the ensemble for the start plan (joint PD), or a
    strain-rate law designed on the ensemble under ``loop`` for the start plan (``kind = "strain_rate"``,
    ``design = true``; run the plan with such a controller)."""
    loop: Literal["ideal", "testbed"] | None = None
    """The declared loop of the objective's closed loops (default: exact velocity, no delay, no gauges)."""
    sample_period: Pos = 0.002
    """The sampled closed loop of the objective (s)."""
    joint_weight: NonNeg = 0.0
    """Weight of the mean-square joint error (mrad^2) against the tip's (mm^2) over the window."""
    refresh: Annotated[int, Field(ge=1, le=100)] = 4
    """Forward-difference Jacobian every ``refresh``-th iterate, Broyden updates between."""
    maxiter: Annotated[int, Field(ge=1, le=2000)] = 400
    """Evaluations of the ensemble's closed loops at most: the search runs to its convergence test; a plan cut
    at this budget has status ``max_iterations`` (a ``not_converged`` warning in plans.csv and the report)."""
    prox_weight: NonNeg = PROX_WEIGHT
    """Proximal weight of the search (mm^2 per unit of |beta - beta_0| / accel_scale squared; see
    :meth:`flexopt.planners.robust.RobustPlanProblem.solve`): the optimum is a point, the same on every machine."""

    def problem(self, p: PlanProblem) -> RobustPlanProblem:
        """The :class:`~flexopt.planners.robust.RobustPlanProblem` of this entry."""
        from ...planners.robust import RobustPlanProblem
        from ...simulation.options import LOOPS, SimulationOptions

        opts = SimulationOptions(sample_period=self.sample_period, t_after=self.window, rtol=p.rtol, atol=p.atol)
        if self.loop is not None:
            opts = SimulationOptions(**{**LOOPS[self.loop], "sample_period": self.sample_period,
                                        "t_after": self.window, "rtol": p.rtol, "atol": p.atol})
        law_design = None
        if self.gains == "strain_rate":
            from ..controllers.strain_rate import StrainRateController

            sr = StrainRateController(kind="strain_rate", name="robust", design=True, Kp=self.Kp,
                                      Kd=self.Kd if self.Kd is not None else [0.4, 0.03][:p.model.n],
                                      ranges=self.ranges, rule=self.rule, order=self.order)
            law_design = lambda rec: sr.build_law(p.model, rec, opts)  # noqa: E731
        return RobustPlanProblem(p.model, p.theta0, p.thetaf, p.tf, self.m, self.ensemble(), self.gain(), opts,
                                 law_design=law_design,
                                 statistic=self.statistic, feedforward=self.feedforward,
                                 torque_weight=self.torque_weight, u_max=self.u_max, u_limit=self.u_limit,
                                 u_limit_ratio=self.u_limit_ratio, joint_weight=self.joint_weight,
                                 gain_design=self.design_kwargs() if self.gains == "design" else None,
                                 rtol=p.rtol, atol=p.atol)

    def check(self, study, n: int, ne: int) -> list[Issue]:
        """The robust keys' rules; a strain-rate objective reads the testbed loop's gauges."""
        issues = self.robust_issues(n)
        if self.gains == "strain_rate" and self.loop != "testbed":
            issues.append(Issue("loop", "gains = \"strain_rate\" runs the objective on a loop with strain gauges",
                                self.loop, "\"testbed\""))
        return issues

    def plan(self, problem: PlanProblem) -> RobustPlanResult:
        """Shoot from the nominal optimal plan (Eq. 16) to the ensemble optimum."""
        res = self.problem(problem).solve(maxiter=self.maxiter, refresh=self.refresh, prox_weight=self.prox_weight)
        if self.gains == "design":  # what a ``designed`` controller of the same keys recognises
            res = replace(res, design_signature=self.design_signature(self.gain().Kp, self.window))
        return res

    def cost_hint(self, n: int, ne: int) -> float:
        """Closed loops of the search, in recursions (orders tasks only)."""
        return 1.0 + 60.0 * n * self.m + 50.0 * min(self.maxiter, 150) * (n * self.m + 1) * 3

