"""Generic compiled numerics (no physics): numba DOP853 integrator with dense output, the on-disk
kernel cache (:mod:`~flexopt.numerics.jitcache`, imported first so that every flexopt kernel uses it)
and per-structure kernel modules (:mod:`~flexopt.numerics.specialise`)."""

from flexopt.numerics import jitcache  # noqa: F401  (installs the cache locator before any kernel is defined)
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
    dop853_hold_many,
    dop853_solve,
    hold_many_workspace,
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
    "dop853_hold_many",
    "dop853_solve",
    "hold_many_workspace",
    "hold_workspace",
    "integrate",
]
