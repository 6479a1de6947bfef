"""``kind = "robust_collocation"``: the robust plan by multi-scenario collocation (flexopt.planners.robust_collocation).

The cross-check of a ``kind = "robust"`` entry: ``cross_check = "<robust entry>"``
names it, and the entry declares the same problem (the keys of
:data:`~flexopt.studies.planners.robust.ROBUST_PROBLEM_KEYS`: m, the ensemble,
statistic, feedforward, gains, window, torque terms).  Its closed loop is
continuous (no sample period: the plant copies are collocated); the mesh is
``nfe`` elements on the motion and ``window_nfe`` on the residual window.
The runner writes the pair to ``crosschecks.csv`` (with the J_R columns: the
collocation's own ensemble objective, its shooting re-evaluation and the
partner's) and flies the plan like any method::

    [[planners]]
    name = "robust-colloc"
    kind = "robust_collocation"
    cross_check = "robust"
    m = 5
    ranges = { m_tip_scale = [1.0, 1.2], EI_scale = [0.8, 1.0] }
    nfe = 30
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar, Literal

from pydantic import field_validator

from ...planners.options import COLLOCATED_STATISTICS, SCHEMES
from ..errors import Issue
from .base import PlanProblem, register_planner
from .collocation import Ncp, Nfe, ipopt_solver_options
from .robust import ROBUST_PROBLEM_KEYS, RobustKeys, RobustPlanner

if TYPE_CHECKING:
    from ...planners.robust_collocation import RobustCollocationProblem, RobustCollocationResult

__all__ = ["RobustCollocationPlanner"]


@register_planner(role="method")
class RobustCollocationPlanner(RobustKeys):
    """The robust (ensemble) plan by multi-scenario direct collocation: K plant copies sharing Theta_d, u_ff."""

    bookkeeping: ClassVar[frozenset[str]] = RobustKeys.bookkeeping | {"cross_check"}

    kind: Literal["robust_collocation"]
    nfe: Nfe = 30
    """Finite elements on the motion."""
    window_nfe: Nfe | None = None
    """Finite elements on the residual window (default: nfe scaled by window / t_f, at least 4)."""
    ncp: Ncp = 3
    scheme: Literal[SCHEMES] | None = None
    cross_check: str | None = None
    """Name of the ``kind = "robust"`` entry of the same problem (crosschecks.csv)."""
    solver_options: dict[str, Any] | None = None
    """Ipopt options, checked as the collocation entry's."""

    @field_validator("solver_options", mode="before")
    @classmethod
    def _ipopt(cls, v):
        return ipopt_solver_options(v)  # the collocation entry's check of [planners.solver_options]

    def problem(self, p: PlanProblem) -> RobustCollocationProblem:
        """The :class:`~flexopt.planners.robust_collocation.RobustCollocationProblem` of this entry."""
        from ...planners.robust_collocation import RobustCollocationProblem

        opts: dict[str, Any] = {"nfe": int(self.nfe), "ncp": int(self.ncp), "rtol": p.rtol, "atol": p.atol}
        if self.scheme:
            opts["scheme"] = self.scheme
        if self.solver_options:
            opts["ipopt_options"] = dict(self.solver_options)
        return RobustCollocationProblem(p.model, p.theta0, p.thetaf, p.tf, self.m, self.ensemble(), self.gain(),
                                        window=self.window, statistic=self.statistic, feedforward=self.feedforward,
                                        torque_weight=self.torque_weight, u_max=self.u_max, u_limit=self.u_limit,
                                        u_limit_ratio=self.u_limit_ratio, window_nfe=self.window_nfe, **opts)

    def plan(self, problem: PlanProblem) -> RobustCollocationResult:
        """Solve from the nominal optimal plan (Eq. 16), then re-evaluate by the shooting objective."""
        return self.problem(problem).solve()

    def cost_hint(self, n: int, ne: int) -> float:
        """Build, solve and the continuous closed loops of the check, in recursions (orders tasks only)."""
        return 200.0 * self.nfe * self.ncp / 3 * len(self.ensemble().plants)

    def check(self, study, n: int, ne: int) -> list[Issue]:
        """The ensemble's rules, the vector lengths; ``cross_check`` names a robust entry of the same problem."""
        issues = self.robust_issues(n)
        if self.statistic not in COLLOCATED_STATISTICS:
            issues.append(Issue("statistic", f"the robust collocation solves the {' and '.join(COLLOCATED_STATISTICS)} "
                                "statistic only", self.statistic, " or ".join(COLLOCATED_STATISTICS)))
        partner, bad = self.cross_check_partner(study, 'the name of a kind = "robust" planner of the same problem')
        if partner is None:
            return issues + bad
        if not isinstance(partner, RobustPlanner):
            return issues + [Issue("cross_check", f"planner {partner.label!r} is not a kind = \"robust\" planner",
                                   self.cross_check, 'the name of a kind = "robust" planner')]
        if partner.gains != "given" or partner.joint_weight != 0:
            return issues + [Issue("cross_check", f"planner {partner.label!r} designs its gains or weighs the joint "
                                   "error; the collocation solves the tip-only problem with given gains",
                                   self.cross_check, 'a robust entry with gains = "given" and joint_weight = 0')]
        differ = [k for k in ROBUST_PROBLEM_KEYS if getattr(partner, k) != getattr(self, k)]
        if differ:
            issues.append(Issue("cross_check", f"planner {partner.label!r} does not plan the same robust problem: "
                                f"{', '.join(differ)} differ", self.cross_check,
                                "the same " + ", ".join(differ)))
        else:
            issues += self.common_tf_issues(study, partner)
        return issues
