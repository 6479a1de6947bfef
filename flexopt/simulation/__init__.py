"""Closed-loop simulation of the flexible arm under Eq. (13) (paper Sec. 4.2).

:func:`simulate` runs the plant (possibly perturbed, :class:`Perturbation`)
under feedforward plus joint PD with a zero-order-hold digital controller;
:class:`ClosedLoop` prepares one plan for many plants (Monte Carlo,
sensitivity curves: :meth:`ClosedLoop.summaries`, :func:`run_plants`);
:class:`Metrics` and :func:`metrics_table` summarise runs;
:mod:`~flexopt.simulation.baselines` gives the desired sources compared
(the method, rigid computed torque, input shaping) and
:mod:`~flexopt.simulation.sweep` the t_f sweeps (Fig. 3), and
:mod:`~flexopt.simulation.robustness` the sensitivity curves, insensitivity
widths and Monte Carlo over uncertain plants.
"""

from typing import TYPE_CHECKING

from .. import lazy_exports

__getattr__, __dir__ = lazy_exports(__name__, {
    ".baselines": ("DESIRED_SOURCES", "PLANNERS", "ROLES", "SHAPERS", "desired_source", "RigidDesired", "make_shaper",
                   "method_desired", "method_planner", "rigid_desired", "rigid_planner", "shaped_desired",
                   "shaped_planner"),
    ".closed_loop": ("SIMULATION_STATUSES", "VELOCITY_ESTIMATES", "RunSummary", "SimulationOptions", "check_setup",
                     "SimulationResult", "SimulationStats", "simulate", "velocity_estimate", "zoh_velocity_gain_limit"),
    ".prepared": ("ClosedLoop", "prepared_loop", "run_plants", "summarise_plants", "summary_table"),
    ".stability": ("SampledLoop", "check_sampled_loop", "sampled_closed_loop", "sampled_loop_radii",
                   "sampled_loop_spectral_radius"),
    ".metrics": ("VALIDITY_THRESHOLD", "Metrics", "compute_metrics", "metrics_table"),
    ".perturbation": ("PRESETS", "InitialError", "MeasurementNoise", "Perturbation", "perturbed_model"),
    ".robustness": ("PARAMETER_KINDS", "Distribution", "MonteCarloResult", "PlantRuns", "RobustnessResult",
                    "SensitivityCurve", "SensitivityMap", "draw_plants", "monte_carlo", "plant_parameter",
                    "sensitivity_curve", "sensitivity_map"),
    ".replay": ("ReplayGain", "ReplaySource"),
    ".sweep": ("DEFAULT_TF_GRID", "SweepPoint", "SweepResult", "closed_loop_point", "closed_loop_sweep",
               "critical_tf", "paper_gain", "scheduled_gain", "tf_sweep", "tf_sweep_point", "upper_envelope"),
})

if TYPE_CHECKING:
    from .baselines import (
        DESIRED_SOURCES,
        PLANNERS,
        ROLES,
        SHAPERS,
        desired_source,
        RigidDesired,
        make_shaper,
        method_desired,
        method_planner,
        rigid_desired,
        rigid_planner,
        shaped_desired,
        shaped_planner,
    )
    from .closed_loop import (
        SIMULATION_STATUSES,
        VELOCITY_ESTIMATES,
        RunSummary,
        SimulationOptions,
        check_setup,
        SimulationResult,
        SimulationStats,
        simulate,
        velocity_estimate,
        zoh_velocity_gain_limit,
    )
    from .prepared import ClosedLoop, prepared_loop, run_plants, summarise_plants, summary_table
    from .stability import (
        SampledLoop,
        check_sampled_loop,
        sampled_closed_loop,
        sampled_loop_radii,
        sampled_loop_spectral_radius,
    )
    from .metrics import VALIDITY_THRESHOLD, Metrics, compute_metrics, metrics_table
    from .perturbation import PRESETS, InitialError, MeasurementNoise, Perturbation, perturbed_model
    from .robustness import (
        PARAMETER_KINDS,
        Distribution,
        MonteCarloResult,
        PlantRuns,
        RobustnessResult,
        SensitivityCurve,
        SensitivityMap,
        draw_plants,
        monte_carlo,
        plant_parameter,
        sensitivity_curve,
        sensitivity_map,
    )
    from .replay import ReplayGain, ReplaySource
    from .sweep import (
        DEFAULT_TF_GRID,
        SweepPoint,
        SweepResult,
        closed_loop_point,
        closed_loop_sweep,
        critical_tf,
        paper_gain,
        scheduled_gain,
        tf_sweep,
        tf_sweep_point,
        upper_envelope,
    )

__all__ = [
    "DEFAULT_TF_GRID", "VALIDITY_THRESHOLD", "InitialError", "MeasurementNoise", "Metrics", "PLANNERS", "Perturbation",
    "RigidDesired", "SimulationOptions", "SimulationResult", "SimulationStats", "SweepPoint", "SweepResult",
    "closed_loop_point", "closed_loop_sweep", "compute_metrics", "critical_tf", "make_shaper",
    "method_desired", "method_planner", "metrics_table", "paper_gain", "rigid_desired", "rigid_planner",
    "scheduled_gain", "shaped_desired", "shaped_planner", "simulate", "tf_sweep", "tf_sweep_point",
    "upper_envelope", "zoh_velocity_gain_limit", "velocity_estimate", "SampledLoop", "check_sampled_loop",
    "sampled_closed_loop", "sampled_loop_spectral_radius", "DESIRED_SOURCES", "ROLES", "SHAPERS", "desired_source",
    "SIMULATION_STATUSES", "VELOCITY_ESTIMATES", "check_setup", "PRESETS",
    "sampled_loop_radii", "ClosedLoop", "RunSummary", "prepared_loop", "run_plants", "summarise_plants",
    "summary_table", "perturbed_model", "ReplaySource", "ReplayGain", "PARAMETER_KINDS", "Distribution",
    "MonteCarloResult", "PlantRuns", "RobustnessResult", "SensitivityCurve", "SensitivityMap", "draw_plants",
    "monte_carlo", "plant_parameter", "sensitivity_curve", "sensitivity_map",
]
