"""Generic compiled numerics (no physics): numba DOP853 integrator with dense output."""

from flexopt.numerics.ode import (
    STATUS_BLOW_UP,
    STATUS_MAX_STEPS,
    STATUS_NAMES,
    STATUS_STEP_UNDERFLOW,
    STATUS_SUCCESS,
    OdeSolution,
    OdeStats,
    dense_eval,
    dense_eval_many,
    dop853_advance,
    dop853_hold,
    dop853_solve,
    hold_workspace,
    integrate,
)

__all__ = [
    "STATUS_BLOW_UP",
    "STATUS_MAX_STEPS",
    "STATUS_NAMES",
    "STATUS_STEP_UNDERFLOW",
    "STATUS_SUCCESS",
    "OdeSolution",
    "OdeStats",
    "dense_eval",
    "dense_eval_many",
    "dop853_advance",
    "dop853_hold",
    "dop853_solve",
    "hold_workspace",
    "integrate",
]
