"""The path-constraint keys shared by the planners that plan within limits (not a planner kind).

One declaration: the study's ``[limits]`` section (a
:class:`~flexopt.control.limits.JointLimits`, also what ``flexopt export``
checks) gives the torque and velocity limits; a planner entry adds what only a
planner can enforce -- the model-validity limit on the tip deflection
(``deflection_ratio``, default the 10 % validity threshold), the torque rate
and the joint-angle range.  :meth:`LimitsKeys.path_constraints` builds the
:class:`~flexopt.planners.constraints.PathConstraints` from both
(:meth:`PathConstraints.from_limits`).  ``[limits]`` acceleration and jerk are
checked by the export only, not by the planners.
"""

from __future__ import annotations

from typing import Annotated, ClassVar


from ...planners.constraints import PathConstraints
from ...simulation.metrics import VALIDITY_THRESHOLD
from ..errors import Issue
from ..specs import Numbers, Pos, PosBound, Section, Unit

__all__ = ["LimitsKeys"]


class LimitsKeys(Section):
    """``within_limits``, ``deflection_ratio``, ``torque_rate``, ``theta_min``, ``theta_max``: the plan's path constraints."""

    always_within_limits: ClassVar[bool] = False
    """True for a planner kind that always plans within limits (min_time); else ``within_limits`` decides."""

    within_limits: bool = False
    """``true``: plan within the study's ``[limits]`` (torque, velocity) and the keys below."""
    deflection_ratio: Pos | None = VALIDITY_THRESHOLD
    """|w_i(L_i)| <= deflection_ratio L_i along the desired motion (the small-deflection validity limit)."""
    torque_rate: Annotated[PosBound, Unit("N m/s")] = None
    """|u_i'| <= torque_rate_i (N m/s), one value or one per joint."""
    theta_min: Annotated[Numbers, Unit("rad")] = None
    """Lower joint-angle bound(s) (rad)."""
    theta_max: Annotated[Numbers, Unit("rad")] = None
    """Upper joint-angle bound(s) (rad)."""

    @property
    def constrained(self) -> bool:
        """True when the plan respects path constraints."""
        return self.always_within_limits or self.within_limits

    def path_constraints(self, limits) -> PathConstraints | None:
        """The :class:`PathConstraints` of ``[limits]`` (a JointLimits or None) and this entry; None when unconstrained."""
        if not self.constrained:
            return None
        t = lambda v: tuple(v) if isinstance(v, list) else v  # noqa: E731
        return PathConstraints.from_limits(limits, deflection_ratio=self.deflection_ratio, du_max=t(self.torque_rate),
                                           theta_min=t(self.theta_min), theta_max=t(self.theta_max))

    def limits_issues(self, study, n: int) -> list[Issue]:
        """Sizes of the entry's limit lists against n joints, and a constrained entry with nothing to respect."""
        issues = []
        for key in ("torque_rate", "theta_min", "theta_max"):
            v = getattr(self, key)
            if isinstance(v, list) and len(v) not in (1, n):
                issues.append(Issue(key, f"{len(v)} values for {n} joints", v, f"one value or {n} values"))
        if self.constrained and not issues:
            try:
                self.path_constraints(study.limits.build()).bounds(_Sized(n, study))
            except ValueError as exc:
                issues.append(Issue("within_limits", str(exc), True, "limits that fit the arm"))
        return issues


class _Sized:
    """What PathConstraints.bounds needs of a model for its size checks (n; unit link lengths)."""

    def __init__(self, n: int, study=None):
        import numpy as np

        self.n = n
        self.link_lengths = np.ones(n)
