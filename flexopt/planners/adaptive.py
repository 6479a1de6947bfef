"""Run-to-run adaptation: run, identify the plant, re-plan on the identified model, repeat (issue 11, part 2).

The paper points to "an adaptive version of this scheme" for large
disturbances.  One iteration of :func:`adapt`:

1. plan on the current model: the optimal Eq. (15) trajectory (Eq. 16,
   shooting) and its backward recursion (Eq. 11-12), i.e. the feedforward of
   Eq. (10) on that model -- re-planning re-optimises the trajectory, it does
   not only redo the recursion (on the disturbed plant the nominal optimum
   leaves 13 mm even with the recursion redone);
2. execute it on the true plant under Eq. (13) (:class:`~flexopt.simulation.ClosedLoop`):
   the residual tip is measured;
3. record the run's sensors (:func:`~flexopt.simulation.identification.record_run`:
   noisy quantised angles, commanded torques, strain gauges) and identify the
   plant's scales by output-error least squares with confidence intervals
   (:func:`~flexopt.simulation.identification.identify`); the identified
   model is the next iteration's planning model.

Iteration 0 plans on the nominal model (the paper's method); iteration k >= 1
on the model identified from run k - 1.  Each :class:`AdaptIteration` holds the
identified values against the truth and the residual of its run.

Each plan can also be run, unchanged (the same plan and feedforward, adapted on
the true plant), on the nominal plant (``nominal_check``) and on a list of
further plants (``plants``: e.g. the Monte Carlo plants of a study's
``[robustness.monte_carlo]``), as :func:`~flexopt.simulation.robustness.plant_row`
rows: how the adapted plan does on plants other than the one it adapted to.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

from ..model.dynamics import ArmModel
from ..simulation.closed_loop import SimulationOptions
from ..simulation.identification import IdentificationResult, identify, record_run, true_parameters
from ..simulation.perturbation import Perturbation, perturbed_model
from ..simulation.prepared import ClosedLoop
from ..simulation.robustness import plant_row
from .result import PlannerResult
from .shooting import OptimalPlanProblem

__all__ = ["AdaptIteration", "AdaptResult", "optimal_replanner", "adapt"]


def optimal_replanner(theta0, thetaf, tf: float, m: int = 5, method: str = "least-squares",
                      target_ratio: float | None = 1e-6, rtol: float = 1e-8, atol: float = 1e-10,
                      warm_start: bool = False, maxiter: int | None = None,
                      **cost) -> Callable[[ArmModel], PlannerResult]:
    """``model -> PlanResult``: Eq. (16) by shooting on ``model`` (default: least squares to J <= 1e-6 J_quintic).

    ``cost`` (K1, K2, torque_weight, u_max) goes to the problem: with a torque term the
    optimum is isolated (``target_ratio=None``: run to convergence, at most ``maxiter``).
    Default: every plan starts from the quintic (B = 0), so the nominal plan of iteration 0
    is the method's whatever ran before.  ``warm_start=True`` starts each plan from the
    previous one's B (for m >= 4 the optimum J ~ 0 is a whole family); the closure then
    carries state: make one replanner per adaptation loop.  Measured on the paper's plant
    it does not keep the torques nearer the method's (t_f = 5 s, params only: peak u_1
    18.8 N m warm against 11.6 N m cold), so it is off by default.
    """
    last: dict = {}

    def plan(model: ArmModel) -> PlannerResult:
        prob = OptimalPlanProblem(model, theta0, thetaf, tf, m=m, rtol=rtol, atol=atol, **cost)
        target = float(target_ratio) * float(prob.quintic.J_tilde) if target_ratio else None
        res = prob.solve(method=method, target=target, B0=last.get("B") if warm_start else None, maxiter=maxiter)
        if res.success:
            last["B"] = np.asarray(res.B, float).copy()
        return res

    return plan


@dataclass(frozen=True)
class AdaptIteration:
    """One run of the adaptation loop.

    ``planned_on`` names the planning model's parameter values (nominal scales at
    iteration 0); ``residual_mm`` is the run's largest residual tip deflection on
    the true plant (mm) and ``end_joint_error`` its largest joint error at t_f + t_after (rad);
    ``nominal_residual_mm`` the same plan on the nominal
    plant without errors (None when not asked for) and ``nominal_peak_u`` its
    peak torques; ``identified`` the identification from this run's record (None
    after the last run when ``identify_last`` is False); ``plant_rows`` the
    :func:`~flexopt.simulation.robustness.plant_row` of this plan on each of
    :func:`adapt`'s ``plants`` (empty when none were given or for iteration 0
    unless ``plants_from`` is 0).
    """

    iteration: int
    planned_on: dict
    plan: PlannerResult
    residual_mm: float
    peak_u: np.ndarray
    run_status: str
    nominal_residual_mm: float | None
    identified: IdentificationResult | None
    truth: np.ndarray
    seconds: float
    nominal_peak_u: np.ndarray | None = None
    plant_rows: tuple[dict, ...] = ()
    end_joint_error: float | None = None

    def as_row(self) -> dict:
        """One plain row: iteration, residuals, plan status, identified values, their CI and the truth."""
        row = {"iteration": self.iteration, "residual_mm": self.residual_mm,
               "nominal_residual_mm": self.nominal_residual_mm, "run_status": self.run_status,
               "plan_status": self.plan.status, "plan_J": float(self.plan.J), "seconds": self.seconds}
        for k, v in self.planned_on.items():
            row[f"planned_{k}"] = v
        for i, u in enumerate(self.peak_u, 1):
            row[f"peak_u{i}"] = float(u)
        for i, u in enumerate(self.nominal_peak_u if self.nominal_peak_u is not None else (), 1):
            row[f"nominal_peak_u{i}"] = float(u)
        if self.identified is not None:
            for r in self.identified.as_rows(self.truth):
                p = r["parameter"]
                row[f"{p}"] = r["value"]
                row[f"{p}_ci95"] = r["ci95"]
                row[f"{p}_truth"] = r["truth"]
                row[f"{p}_rel_error"] = r["rel_error"]
            row["id_status"] = self.identified.status
            row["id_reduced_chi2"] = self.identified.reduced_chi2
        return row


@dataclass(frozen=True)
class AdaptResult:
    """The iterations of :func:`adapt` (iteration 0 is the nominal plan)."""

    iterations: tuple[AdaptIteration, ...]
    seconds: float

    @property
    def final(self) -> AdaptIteration:
        """The last run."""
        return self.iterations[-1]

    def table(self):
        """One row per iteration (pandas DataFrame)."""
        import pandas as pd

        return pd.DataFrame([it.as_row() for it in self.iterations])

    @property
    def identified_rel_err(self) -> float:
        """Largest relative error of the scales identified from the FIRST run (the nominal plan's)."""
        first = self.iterations[0].identified
        if first is None:
            return float("nan")
        return float(np.max(first.relative_errors(self.iterations[0].truth)))


def adapt(model: ArmModel, plant: Perturbation, gain, options: SimulationOptions,
          replan: Callable[[ArmModel], PlannerResult], iterations: int = 2,
          kinds: Sequence[str] = ("m_tip", "EI"), per_link: bool = False, tip_noise: float = 1e-4,
          seed: int = 0, nominal_check: bool = True, identify_last: bool = False, max_nfev: int = 30,
          plants: Sequence[Perturbation] = (), plants_from: int = 1,
          on_iteration: Callable[[AdaptIteration], None] | None = None) -> AdaptResult:
    """Run-to-run adaptation: ``iterations`` re-plans after the nominal run (``iterations + 1`` runs).

    Parameters
    ----------
    model : ArmModel
        The nominal model (iteration 0 plans on it; the scales are relative to it).
    plant : Perturbation
        The true plant (parameter errors, initial errors, noise): every run is on it.
    gain, options
        The Eq. (13) controller (a gain, or ``(planning model, recursion) -> gain`` for a gain built
        along each plan) and the sampled loop (the run is recorded at every sample).
    replan : callable
        ``model -> PlannerResult`` with a ``recursion`` (e.g. :func:`optimal_replanner`).
    kinds, per_link
        What is identified (:data:`~flexopt.simulation.identification.IDENTIFIABLE`).
    tip_noise : float
        Half-width (m) of the strain gauges' uniform noise.
    nominal_check : bool
        Also run each plan on the nominal plant without errors (the "stays good on the
        nominal plant" check).
    plants : sequence of Perturbation
        Further plants each plan of iteration >= ``plants_from`` is run on (residuals only,
        no sampled-loop check): ``plant_rows`` of each :class:`AdaptIteration`.
    """
    if int(iterations) < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations!r}")
    start = time.perf_counter()
    opts = replace(options, output_period=None)  # every sample (record_run needs them)
    current = model
    x_prev = None
    out: list[AdaptIteration] = []
    true_arm = plant.apply(model.arm)
    # the recorded run is replayed with the loop's declared joint friction (the plant's, not the planner's)
    ident_model = model if opts.friction is None else perturbed_model(model, opts.friction.apply(model.arm))
    for k in range(int(iterations) + 1):
        t_it = time.perf_counter()
        plan = replan(current)
        rec = getattr(plan, "recursion", None)
        if rec is None:
            raise ValueError("replan must return a plan with its backward recursion (e.g. optimal_replanner)")
        g = gain if hasattr(gain, "sample") else gain(current, rec)
        loop = ClosedLoop(rec, g, opts)
        run = loop.simulate(model, replace(plant, seed=int(plant.seed) + k))
        residual = float(run.metrics.residual_peak) * 1e3
        nominal = nominal_u = None
        if nominal_check:
            nom = loop.summary(model, Perturbation(), stability=False).metrics
            nominal, nominal_u = float(nom.residual_peak) * 1e3, np.asarray(nom.peak_u, float)
        rows = (tuple(plant_row(s) for s in loop.summaries(model, plants, stability=False))
                if k >= int(plants_from) else ())
        ident = None
        specs_truth = np.array([])
        if k < int(iterations) or identify_last:
            record = record_run(run, tip_noise=tip_noise, seed=int(seed) + 1000 + k)
            ident = identify(ident_model, record, kinds=kinds, per_link=per_link, x0=x_prev, max_nfev=max_nfev)
            specs_truth = true_parameters(model.arm, true_arm, ident.specs)
        planned_on = ({} if x_prev is None else dict(zip(out[-1].identified.names, map(float, x_prev))))
        it = AdaptIteration(k, planned_on, plan, residual, np.asarray(run.metrics.peak_u, float), run.status,
                            nominal, ident, specs_truth, time.perf_counter() - t_it, nominal_u, rows,
                            float(run.metrics.end_joint_error))
        out.append(it)
        if on_iteration is not None:
            on_iteration(it)
        if ident is not None:
            x_prev = ident.values.copy()
            current = perturbed_model(model, ident.arm)
    return AdaptResult(tuple(out), time.perf_counter() - start)
