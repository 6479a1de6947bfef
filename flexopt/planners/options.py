"""The planners' closed vocabularies and option defaults, declared once (the standard library only).

The study schema (``[[planners]]``, ``[[controllers]]``) reads them without loading the planners themselves,
their numba kernels, scipy's optimisers or Pyomo (``flexopt validate``); each planner module re-exports the
names it owns (``flexopt.planners.shooting.METHODS`` is this ``METHODS``).
"""

from __future__ import annotations

__all__ = ["METHODS", "SCHEMES", "NFE_MIN", "NCP_RANGE", "DEFAULT_STARTS", "PROX_WEIGHT", "ENSEMBLE_RULES",
           "STATISTICS", "COLLOCATED_STATISTICS", "DESIGN_KP_SCALES", "DESIGN_KD_FRACTIONS", "DESIGN_JOINT_TOL"]

# ----------------------------------------------------------------------------- shooting (Eq. 15-16)
METHODS = ("nelder-mead", "l-bfgs-b", "slsqp", "least-squares", "gauss-newton")
"""The optimisers of :class:`~flexopt.planners.shooting.OptimalPlanProblem`."""

# ----------------------------------------------------------------------------- collocation (pyomo.dae)
SCHEMES = ("LAGRANGE-RADAU", "LAGRANGE-LEGENDRE")
"""The collocation schemes of a transcription (:mod:`~flexopt.planners.collocation`)."""
NFE_MIN = 2
"""The fewest finite elements of a transcription (the rule of ``nfe``, declared once)."""
NCP_RANGE = (1, 10)
"""The collocation points per element a transcription accepts, [low, high] (the rule of ``ncp``)."""

# ----------------------------------------------------------------------------- minimum time
DEFAULT_STARTS = ("fixed-tf", "eq15", "fixed-tf-short")
"""The starts of :func:`~flexopt.planners.min_time.multistart_min_time`: the fixed-t_f free-trajectory optimum at
``tf_guess`` (the single solve's start), the Eq. (15) plan of least |B| with J = 0 at ``tf_guess`` (minimum-norm
Gauss-Newton, m = 5), and the fixed-t_f optimum at 0.8 ``tf_guess`` (moved up x ``guess_growth`` while
infeasible)."""

# ----------------------------------------------------------------------------- robust plans
PROX_WEIGHT = 1e-2
"""Default proximal weight of :meth:`~flexopt.planners.robust.RobustPlanProblem.solve` (mm^2 per unit of
|beta - beta_0| / accel_scale)."""
ENSEMBLE_RULES = ("corners", "gauss-hermite")
"""How the plants of an ensemble are placed in the declared ranges."""
STATISTICS = ("mean", "worst")
"""The statistic of the per-plant residuals that the robust plan minimises."""
COLLOCATED_STATISTICS = ("mean",)
"""The statistics the multi-scenario transcription solves reliably ("worst": see
:mod:`~flexopt.planners.robust_collocation`)."""

# ----------------------------------------------------------------------------- robustness-aware PD design
DESIGN_KP_SCALES = (0.05, 0.1, 0.25, 0.5, 1.0)
"""Default Kp candidates of :func:`~flexopt.planners.robust.design_gains`: factors on the base gain's Kp."""
DESIGN_KD_FRACTIONS = (0.1, 0.25, 0.5, 0.9)
"""Default Kd candidates of :func:`~flexopt.planners.robust.design_gains`: fractions of the sampled-loop bound
2 J_j / Ts."""
DESIGN_JOINT_TOL = 0.02
"""Default joint tolerance (rad) of :func:`~flexopt.planners.robust.design_gains`."""
