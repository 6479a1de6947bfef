"""Optimal joint trajectories for fast rest-to-rest motion (paper Sec. 3.3, Eq. 14-16).

* :mod:`.result` -- :class:`PlannerResult`, the result contract every planner shares;
* :mod:`.cost` -- Eq. (14) ``initial_elastic_cost`` and Sec. 4.2's torque term;
* :mod:`.shooting` -- the paper's formulation: B -> backward recursion -> J,
  minimised by Nelder-Mead (or L-BFGS-B, SLSQP, Gauss-Newton least squares);
* :mod:`.collocation` -- the same problem by direct collocation (pyomo.dae + Ipopt), the cross-check;
* :mod:`.free_trajectory` -- beyond the paper: the joint motion itself collocated
  (jerk-driven), a lower bound for every polynomial planner.
"""

from .result import FAILED_STATUSES, PLAN_STATUSES, SUCCESS_STATUSES, USABLE_STATUSES, PlannerResult
from .collocation import CollocationPlanProblem, CollocationResult, collocation_options
from .free_trajectory import BoundGap, FreeTrajectoryProblem, FreeTrajectoryResult, hermite_trajectory
from .cost import elastic_weights, initial_elastic_cost, torque_cost, torque_quadrature, torque_scale
from .shooting import METHODS, IterationInfo, OptimalPlanProblem, PlanResult, compare_m, plan_optimal, search_basis

__all__ = [
    "PlannerResult",
    "PLAN_STATUSES",
    "SUCCESS_STATUSES",
    "USABLE_STATUSES",
    "FAILED_STATUSES",
    "initial_elastic_cost",
    "torque_cost",
    "torque_quadrature",
    "elastic_weights",
    "torque_scale",
    "METHODS",
    "IterationInfo",
    "PlanResult",
    "OptimalPlanProblem",
    "plan_optimal",
    "compare_m",
    "search_basis",
    "CollocationPlanProblem",
    "CollocationResult",
    "collocation_options",
    "FreeTrajectoryProblem",
    "FreeTrajectoryResult",
    "BoundGap",
    "hermite_trajectory",
]
