"""Joint trajectories on scipy PPoly: quintic (Sec. 3.2), Eq. (15) polynomial family, input shapers."""

from typing import TYPE_CHECKING

from .. import lazy_exports

__getattr__, __dir__ = lazy_exports(__name__, {
    ".base": ("JointTrajectory", "TrajectorySample", "eval_ppoly"),
    ".polynomial": ("PolynomialFamily", "optimal_polynomial", "quintic", "quintic_coefficients", "quintic_correction"),
    ".shaping": ("SHAPERS", "Shaper", "design_shaper", "ei_shaper", "insensitivity_band", "insensitivity_width",
                 "shape_trajectory", "shaped", "shaped_quintic", "zv_shaper", "zvd_shaper"),
})

if TYPE_CHECKING:
    from .base import JointTrajectory, TrajectorySample, eval_ppoly
    from .polynomial import (
        PolynomialFamily,
        optimal_polynomial,
        quintic,
        quintic_coefficients,
        quintic_correction,
    )
    from .shaping import (
        SHAPERS,
        Shaper,
        design_shaper,
        ei_shaper,
        insensitivity_band,
        insensitivity_width,
        shape_trajectory,
        shaped,
        shaped_quintic,
        zv_shaper,
        zvd_shaper,
    )

__all__ = [
    "JointTrajectory",
    "TrajectorySample",
    "eval_ppoly",
    "PolynomialFamily",
    "optimal_polynomial",
    "quintic",
    "quintic_coefficients",
    "quintic_correction",
    "Shaper",
    "SHAPERS",
    "design_shaper",
    "ei_shaper",
    "insensitivity_band",
    "insensitivity_width",
    "shape_trajectory",
    "shaped",
    "shaped_quintic",
    "zv_shaper",
    "zvd_shaper",
]
