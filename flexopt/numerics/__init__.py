"""Generic compiled numerics (no physics): numba DOP853 integrator with dense output, the on-disk
kernel cache (:mod:`~flexopt.numerics.jitcache`: every flexopt kernel is defined through its ``njit``, which
installs the cache locator on import) and per-structure kernel modules (:mod:`~flexopt.numerics.specialise`).

The names are imported on first use (:func:`flexopt.lazy_exports`): ``import flexopt.numerics.paths`` (the
cache directories) loads neither numba nor the integrator.
"""

from typing import TYPE_CHECKING

from .. import lazy_exports

__getattr__, __dir__ = lazy_exports(__name__, {
    ".ode": ("STATUS_BLOW_UP", "STATUS_MAX_STEPS", "STATUS_NAMES", "STATUS_STEP_UNDERFLOW", "STATUS_SUCCESS",
             "OdeSolution", "OdeStats", "dense_eval", "dense_eval_many", "dop853_advance", "dop853_hold",
             "dop853_hold_many", "dop853_solve", "hold_many_workspace", "hold_workspace", "integrate"),
})

if TYPE_CHECKING:
    from .ode import (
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
