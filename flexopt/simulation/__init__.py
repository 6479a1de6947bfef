"""Closed-loop simulation of the flexible arm under Eq. (13) (paper Sec. 4.2).

:func:`simulate` runs the plant (possibly perturbed, :class:`Perturbation`)
under feedforward plus joint PD with a zero-order-hold digital controller;
:class:`Metrics` and :func:`metrics_table` summarise runs.
"""

from .closed_loop import SimulationOptions, SimulationResult, SimulationStats, simulate
from .metrics import Metrics, compute_metrics, metrics_table
from .perturbation import InitialError, MeasurementNoise, Perturbation

__all__ = [
    "InitialError", "MeasurementNoise", "Metrics", "Perturbation", "SimulationOptions",
    "SimulationResult", "SimulationStats", "compute_metrics", "metrics_table", "simulate",
]
