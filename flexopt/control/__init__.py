"""Control layer (paper Sec. 3.2): backward recursion (Eq. 11-12), feedforward (Eq. 10), joint feedback (Eq. 13)."""

from typing import TYPE_CHECKING

from .. import lazy_exports

__getattr__, __dir__ = lazy_exports(__name__, {
    ".feedback": ("ConstantGain", "GainAt", "GainSamples", "ScheduledGain", "closed_loop_matrix", "linearise",
                  "schedule_gain", "spectral_abscissa", "zoh_discretise"),
    ".feedforward": ("elastic_acceleration", "feedforward", "rigid_computed_torque"),
    ".recursion": ("DesiredMotion", "RecursionResult", "backward_recursion"),
    ".limits": ("LIMIT_KINDS", "JointLimits"),
    ".reference": ("ReferenceFit", "fit_reference"),
})

if TYPE_CHECKING:
    from .feedback import (
        ConstantGain,
        GainAt,
        GainSamples,
        ScheduledGain,
        closed_loop_matrix,
        linearise,
        schedule_gain,
        spectral_abscissa,
        zoh_discretise,
    )
    from .feedforward import elastic_acceleration, feedforward, rigid_computed_torque
    from .recursion import DesiredMotion, RecursionResult, backward_recursion
    from .limits import LIMIT_KINDS, JointLimits
    from .reference import ReferenceFit, fit_reference

__all__ = [
    "backward_recursion",
    "RecursionResult",
    "DesiredMotion",
    "feedforward",
    "elastic_acceleration",
    "rigid_computed_torque",
    "ConstantGain",
    "ScheduledGain",
    "GainAt",
    "GainSamples",
    "schedule_gain",
    "linearise",
    "closed_loop_matrix",
    "spectral_abscissa",
    "zoh_discretise",
    "JointLimits",
    "LIMIT_KINDS",
    "ReferenceFit",
    "fit_reference",
]
