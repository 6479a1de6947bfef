"""Planner kinds of the study layer: one module per kind, each registered once (see :mod:`.base`).

=================  ========  ====================================================
kind               role      module
=================  ========  ====================================================
``quintic``        method    :mod:`.quintic` (Sec. 3.2 + backward recursion)
``optimal``        method    :mod:`.optimal` (Eq. 15-16 by shooting)
``collocation``    method    :mod:`.collocation` (Eq. 16 by pyomo.dae + Ipopt)
``robust``         method    :mod:`.robust` (Eq. 15 over an ensemble of closed loops)
``robust_collocation`` method :mod:`.robust_collocation` (the same by multi-scenario collocation)
``rigid``          baseline  :mod:`.rigid` (rigid computed torque)
``shaped``         baseline  :mod:`.shaped` (ZV/ZVD/EI input shaping)
``min_time``       method    :mod:`.min_time` (shortest t_f within [limits], issue 12)
=================  ========  ====================================================

A new kind is one module with one :func:`register_planner` class, imported here
(or anywhere before the study is read).
"""

from .base import (ROLES, STUDY_ROLES, PlannerEntry, PlannerSpec, PlanNotApplicable, PlanProblem, planner_class,
                   planner_from_data, planner_kinds, register_planner, study_planner, study_role_issues)
from . import quintic, optimal, collocation, robust, robust_collocation, rigid, shaped, min_time  # noqa: E402,F401  (registration order = docs order)
from .collocation import CollocationPlanner
from .limits import LimitsKeys
from .min_time import MinTimePlanner
from .optimal import OptimalPlanner
from .quintic import QuinticPlanner
from .rigid import RigidPlanner
from .robust import RobustPlanner
from .robust_collocation import RobustCollocationPlanner
from .shaped import ShapedPlan, ShapedPlanner

__all__ = [
    "ROLES", "STUDY_ROLES", "study_planner", "study_role_issues", "PlannerEntry", "PlannerSpec", "PlanNotApplicable", "PlanProblem", "planner_class", "planner_from_data",
    "planner_kinds", "register_planner", "QuinticPlanner", "OptimalPlanner", "CollocationPlanner", "RigidPlanner",
    "ShapedPlanner", "ShapedPlan", "MinTimePlanner", "LimitsKeys", "RobustPlanner", "RobustCollocationPlanner",
]
