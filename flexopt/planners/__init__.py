"""Optimal joint trajectories for fast rest-to-rest motion (paper Sec. 3.3, Eq. 14-16).

* :mod:`.result` -- :class:`PlannerResult`, the result contract every planner shares;
* :mod:`.cost` -- Eq. (14) ``initial_elastic_cost`` and Sec. 4.2's torque term;
* :mod:`.shooting` -- the paper's formulation: B -> backward recursion -> J,
  minimised by Nelder-Mead (or L-BFGS-B, SLSQP, Gauss-Newton least squares);
* :mod:`.collocation` -- the same problem by direct collocation (pyomo.dae + Ipopt), the cross-check;
* :mod:`.free_trajectory` -- beyond the paper: the joint motion itself collocated
  (jerk-driven), a lower bound for every polynomial planner;
* :mod:`.constraints` -- path constraints (torque, tip deflection, joint angle and
  velocity, torque rate): declared once, transcribed for Pyomo, penalised for
  shooting, checked on a fine grid by the numeric path;
* :mod:`.min_time` -- the minimum-time rest-to-rest motion within those limits: collocation
  with a free t_f, cross-checked by bisection with the Eq. (15) planner;
* :mod:`.mesh` -- mesh refinement driven by the re-run's rest-to-rest error.

The names are imported on first use (:func:`flexopt.lazy_exports`): ``import flexopt.planners.result`` or
``from flexopt.planners import PlannerResult`` does not load Pyomo; ``from flexopt.planners import
MinTimeProblem`` does.
"""

from typing import TYPE_CHECKING

from .. import lazy_exports

__getattr__, __dir__ = lazy_exports(__name__, {
    ".result": ("FAILED_STATUSES", "PLAN_STATUSES", "SUCCESS_STATUSES", "USABLE_STATUSES", "PlannerResult"),
    ".collocation": ("CollocationPlanProblem", "CollocationResult", "collocation_options"),
    ".constraints": ("CONSTRAINT_KINDS", "DEFAULT_CONSTRAINT_RTOL", "ConstraintReport", "ConstraintRow",
                     "PathConstraints", "check_constraints"),
    ".free_trajectory": ("BoundGap", "FreeTrajectoryProblem", "FreeTrajectoryResult", "hermite_trajectory"),
    ".cost": ("elastic_weights", "initial_elastic_cost", "torque_cost", "torque_quadrature", "torque_scale"),
    ".mesh": ("MeshRefinement", "MeshStep", "refine_mesh"),
    ".min_time": ("DEFAULT_J_TOL", "BisectionStep", "MinTimeProblem", "MinTimeResult", "PolynomialMinTimeResult",
                  "plan_min_time", "polynomial_min_time", "rest_to_rest_error"),
    ".shooting": ("METHODS", "IterationInfo", "OptimalPlanProblem", "PlanResult", "compare_m", "plan_optimal",
                  "search_basis"),
})

if TYPE_CHECKING:
    from .result import FAILED_STATUSES, PLAN_STATUSES, SUCCESS_STATUSES, USABLE_STATUSES, PlannerResult
    from .collocation import CollocationPlanProblem, CollocationResult, collocation_options
    from .constraints import (
        CONSTRAINT_KINDS,
        DEFAULT_CONSTRAINT_RTOL,
        ConstraintReport,
        ConstraintRow,
        PathConstraints,
        check_constraints,
    )
    from .free_trajectory import BoundGap, FreeTrajectoryProblem, FreeTrajectoryResult, hermite_trajectory
    from .cost import elastic_weights, initial_elastic_cost, torque_cost, torque_quadrature, torque_scale
    from .mesh import MeshRefinement, MeshStep, refine_mesh
    from .min_time import (
        DEFAULT_J_TOL,
        BisectionStep,
        MinTimeProblem,
        MinTimeResult,
        PolynomialMinTimeResult,
        plan_min_time,
        polynomial_min_time,
        rest_to_rest_error,
    )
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
    "CONSTRAINT_KINDS",
    "DEFAULT_CONSTRAINT_RTOL",
    "PathConstraints",
    "ConstraintRow",
    "ConstraintReport",
    "check_constraints",
    "DEFAULT_J_TOL",
    "MinTimeProblem",
    "MinTimeResult",
    "plan_min_time",
    "BisectionStep",
    "PolynomialMinTimeResult",
    "polynomial_min_time",
    "rest_to_rest_error",
    "MeshStep",
    "MeshRefinement",
    "refine_mesh",
]
