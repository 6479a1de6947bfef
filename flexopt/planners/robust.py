"""Robust (ensemble) planning: Eq. (15) shaped for the closed loop over an ensemble of plants (issue 11, part 1).

The paper's plan minimises the initial elastic state of the backward recursion
on ONE model (Eq. 14).  On a plant that differs from the model the feedforward
of Eq. (10) is wrong and the weak joint PD of Eq. (13) does not hold the joints
on Theta_d: the residual vibration grows 10-100x.  The robust plan keeps the
paper's structure -- the Eq. (15) polynomial, its backward recursion on the
planning model, the feedforward of Eq. (10), the study's controller -- and
chooses B for the CLOSED LOOP over an ensemble of plants:

    J_R(B) = S_k [ (1/W) int_{t_f}^{t_f + t_w} ( |tip_k(t) - tip_d(t)|^2 / (1 mm)^2
                                                  + w_j |Theta_k(t) - Theta_f|^2 / (1 mrad)^2 ) dt ]
             + torque_weight (1/t_f) int sum_i (u_ff,i / u_max,i)^2 dt

where tip_k is the tip deflection of plant k (:class:`Ensemble`, corner points
or Gauss-Hermite nodes of declared parameter ranges, with weights) under the
sampled closed loop (:meth:`~flexopt.simulation.ClosedLoop.tracking_error`), the
residual window is the simulation's ``t_after`` and S is the weighted mean
(``statistic="mean"``) or the worst case (``"worst"``).  The joint term
(``joint_weight`` w_j, default 0) keeps the joints on their goal: with a soft
joint servo (:func:`design_gains`) a plan can otherwise trade tip vibration
for joints that end far from Theta_f.

Shooting over Eq. (15) in the orthonormalised coordinates of
:func:`~flexopt.planners.shooting.search_basis`, started from the nominal
optimal plan (Eq. 16).  "mean": J_R is half a sum of squares, solved by
Gauss-Newton (:func:`scipy.optimize.least_squares`, trust region); "worst":
the epigraph form min s subject to J_k(B) <= s, solved by SLSQP.  The
Jacobian is a forward difference of the residual vector (one closed loop per
plant and coefficient) refreshed every few iterates, with Broyden secant
updates between (:class:`SecantJacobian`): most iterations then cost one
evaluation instead of 1 + n m.  No adjoint yet.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping, Sequence

import numpy as np
import scipy.optimize as so

from ..control.recursion import backward_recursion
from ..diagnostics import OptionError
from ..model.dynamics import ArmModel
from ..simulation.closed_loop import SimulationOptions, simulate
from ..simulation.perturbation import perturbed_model
from ..simulation.prepared import ClosedLoop, TrackingError
from .cost import initial_elastic_cost, torque_quadrature, torque_scale
from .ensemble import ENSEMBLE_PARAMETERS, Ensemble
from .options import (DESIGN_JOINT_TOL, DESIGN_KD_FRACTIONS, DESIGN_KP_SCALES, ENSEMBLE_RULES, PROX_WEIGHT,
                      STATISTICS)
from .result import PlannerResult
from .shooting import GN_ATOL, GN_RTOL, OptimalPlanProblem

__all__ = ["ENSEMBLE_RULES", "STATISTICS", "ENSEMBLE_PARAMETERS", "PROX_WEIGHT", "START_RTOL", "START_ATOL",
           "ROBUST_DIFF_STEP", "START_TORQUE_WEIGHT", "Ensemble", "RobustPlanProblem",
           "RobustPlanResult", "SecantJacobian", "GAIN_DESIGN_STATUSES", "DESIGN_KP_SCALES",
           "DESIGN_KD_FRACTIONS", "DESIGN_JOINT_TOL", "GainCandidate", "GainDesign",
           "design_gains", "LawCandidate", "LawDesign", "design_law"]

START_RTOL, START_ATOL = GN_RTOL, GN_ATOL
"""Recursion tolerances of the start plan's Gauss-Newton (:data:`~flexopt.planners.shooting.GN_RTOL`)."""

START_TORQUE_WEIGHT = 1e-3
"""Weight of the Sec. 4.2 torque term in the start plan's J~ (u_max: the quintic's peak feedforward torques).
J alone has a manifold of J = 0 optima (m n > 2 n_e); with the term the optimum is isolated and the torques stay
near the method's (measured at t_f = 3 s on the Table-1 arm: the closed loop's peak torque 1.24x the method's with
it, 2.0x from the J = 0 plan closest to the quintic)."""

ROBUST_DIFF_STEP = 1e-4
"""Forward-difference step of the robust Jacobian in units of accel_scale.  The closed loops run at
rtol 1e-8: a 1e-6 step left a ~1 % error in the Jacobian from the integrator alone, enough to move the
Gauss-Newton path, and so the plan, from one machine's arithmetic to another's."""


@dataclass(frozen=True)
class RobustPlanResult(PlannerResult):
    """Robust Eq. (15) plan (the :class:`~flexopt.planners.result.PlannerResult` contract).

    ``J`` is Eq. (14) of the plan on its planning model; ``J_robust`` the
    minimised statistic (mm^2) and ``J_robust_start`` the same at the start
    (the nominal optimal plan); ``per_plant_mm`` the RMS residual tip (mm) of
    each ensemble plant at the optimum, ``per_plant_start_mm`` at the start;
    ``per_plant_joint_mrad`` the RMS joint error Theta - Theta_d (mrad) of each
    plant at the optimum (NaN when ``joint_weight`` is 0);
    ``n_fd_jacobians`` / ``n_secant_updates`` count the search's Jacobians
    (:class:`SecantJacobian`); ``Kp``, ``Kd`` are the closed loop's gains and
    ``gain_status`` "given", or a :data:`GAIN_DESIGN_STATUSES` value when
    :func:`design_gains` chose them at the start plan (:meth:`planned_gain`
    carries them to the runs: a ``designed`` controller of the same keys uses
    them instead of designing anew on the final plan).  ``status`` "converged"
    means the search met its own convergence test; "max_iterations" that it
    was cut at its budget (``success`` is then False: the plan depends on
    where it was cut, so its figures are not reproducible).
    """

    B: np.ndarray = None
    recursion: object = None
    statistic: str = "mean"
    J_robust: float = float("nan")
    J_robust_start: float = float("nan")
    per_plant_mm: np.ndarray = field(default=None, repr=False)
    per_plant_start_mm: np.ndarray = field(default=None, repr=False)
    per_plant_joint_mrad: np.ndarray = field(default=None, repr=False)
    joint_weight: float = 0.0
    n_recursions: int = 0
    n_closed_loops: int = 0
    start_seconds: float = 0.0
    m: int = 5
    n_fd_jacobians: int = 0
    n_secant_updates: int = 0
    Kp: np.ndarray = None
    Kd: np.ndarray = None
    gain_status: str = "given"
    design_signature: str = ""
    start_status: str = "given"
    """Status of the start plan's search (:meth:`RobustPlanProblem.start_plan`), "given" for a given B0."""

    def planned_gain(self) -> dict | None:
        """The designed gains the plan was shaped for (Kp, Kd, the design's signature), None for given gains."""
        if self.gain_status == "given" or self.Kp is None:
            return None
        return {"Kp": np.asarray(self.Kp, float).tolist(), "Kd": np.asarray(self.Kd, float).tolist(),
                "design": self.design_signature}


class SecantJacobian:
    """Jacobian of ``fun`` for the Gauss-Newton / SLSQP searches: forward differences, Broyden between.

    Every ``refresh``-th call (and the first) the Jacobian is the forward
    difference with step ``h`` (one closed loop per plant and coefficient);
    at the calls between, it is the previous one corrected by Broyden's
    rank-one secant update from the step between the two iterates,

        J <- J + ((r - r_prev) - J dx) dx^T / (dx^T dx),

    which costs no extra evaluation (the searches call the Jacobian only at
    accepted iterates, where ``fun`` has just been evaluated).  ``n_fd`` counts
    the finite-difference Jacobians, ``n_secant`` the updates.
    """

    def __init__(self, fun, h: float, refresh: int = 4):
        self.fun, self.h, self.refresh = fun, float(h), max(1, int(refresh))
        self.x = self.r = self.J = None
        self.n_fd = self.n_secant = 0
        self._since = 0

    def __call__(self, b) -> np.ndarray:
        """The Jacobian of ``fun`` at ``b``: a forward difference or a secant update (see the class docstring)."""
        b = np.asarray(b, float)
        r = np.asarray(self.fun(b), float)
        if self.J is not None and self._since < self.refresh - 1:
            dx = b - self.x
            nn = float(dx @ dx)
            if nn > 0.0:
                self.J = self.J + np.outer((r - self.r) - self.J @ dx, dx) / nn
                self.n_secant += 1
            self._since += 1
        else:
            cols = []
            for i in range(b.size):
                bi = b.copy()
                bi[i] += self.h
                cols.append((np.asarray(self.fun(bi), float) - r) / self.h)
            self.J = np.stack(cols, axis=1)
            self.n_fd += 1
            self._since = 0
        self.x, self.r = b, r
        return self.J.copy()

    @property
    def fresh(self) -> bool:
        """True when the last Jacobian was a forward difference (not a secant update)."""
        return self.J is not None and self._since == 0

    def expire(self) -> None:
        """Make the next call a forward difference."""
        self._since = self.refresh


class RobustPlanProblem:
    """min over B of the ensemble statistic of the closed-loop residual (module docstring).

    Parameters
    ----------
    model : ArmModel
        The nominal model: the ensemble's plants perturb it.
    theta0, thetaf, tf, m
        The motion and the Eq. (15) family.
    ensemble : Ensemble
        The plants and their weights.
    gain, options
        The study's Eq. (13) controller and sampled loop (``options.t_after`` is
        the residual window).  ``sample_period=None``: continuous control
        (scipy solve_ivp, slow), the loop of the collocation cross-check
        (:mod:`~flexopt.planners.robust_collocation`); the window is then sampled
        on ``options.output_period``.
    statistic : {"mean", "worst"}
    feedforward : {"nominal", "mean"}
        The planning model of the recursion and feedforward: the nominal model
        or the ensemble's mean plant.
    torque_weight, u_max
        The torque penalty (as Sec. 4.2's term, on u_ff).
    u_limit : None, scalar or (n,)
        Soft bound on the feedforward torque |u_ff,i(t)| <= u_limit_i (N m): the
        squared excess (|u_ff,i| / u_limit_i - 1)_+ at the quadrature nodes is
        penalised with ``limit_weight`` (keeps the peak torques near the method's).
    u_limit_ratio : float or None
        Instead of ``u_limit``: the bound is this factor on the start plan's peak
        feedforward torques (e.g. 1.4: at most 1.4x the method's peaks).
    stride : int
        Residual-window samples used (every ``stride``-th).
    joint_weight : float
        Weight of the joint error (mrad^2 against mm^2 of tip) in J_k.
    gain_design : mapping or None
        Keyword arguments of :func:`design_gains`: the gains are then designed
        on the ensemble for the start plan (``gain`` is the base), and the plan
        is shaped for them.
    """

    def __init__(self, model: ArmModel, theta0, thetaf, tf: float, m: int, ensemble: Ensemble, gain,
                 options: SimulationOptions = SimulationOptions(), statistic: str = "mean",
                 feedforward: str = "nominal", torque_weight: float = 0.0, u_max=None, u_limit=None,
                 u_limit_ratio: float | None = None, limit_weight: float = 1e5, stride: int = 5,
                 joint_weight: float = 0.0, gain_design: Mapping | None = None,
                 rtol: float = 1e-8, atol: float = 1e-10, n_torque_points: int = 100,
                 law_design: Callable | None = None):
        if statistic not in STATISTICS:
            raise OptionError("statistic", f"statistic must be one of {STATISTICS}, got {statistic!r}",
                              " or ".join(STATISTICS))
        if feedforward not in ("nominal", "mean"):
            raise OptionError("feedforward", f"feedforward must be 'nominal' or 'mean', got {feedforward!r}",
                              "nominal or mean")
        self.model = model
        self.ensemble = ensemble
        self.gain = gain
        # sampled control: every sample of the loop; continuous control (sample_period None, scipy
        # solve_ivp, the cross-check of :mod:`flexopt.planners.robust_collocation`): the output grid declared
        self.options = replace(options, output_period=None) if options.sample_period is not None else options
        self.statistic = statistic
        self.feedforward = feedforward
        self.plan_model = (model if feedforward == "nominal"
                           else ensemble.mean_plant().plant(model))
        self.stride = max(1, int(stride))
        self.rtol, self.atol = float(rtol), float(atol)
        self.torque_weight = float(torque_weight)
        self.u_max = torque_scale(u_max, model.n, self.torque_weight)
        self.u_limit = None if u_limit is None else np.broadcast_to(np.asarray(u_limit, float), (model.n,)).copy()
        if self.u_limit is not None and not np.all(self.u_limit > 0):
            raise OptionError("u_limit", f"u_limit must be positive torques, got {u_limit!r}", "torques > 0 (N m)")
        self.limit_weight = float(limit_weight)
        if not (float(joint_weight) >= 0):
            raise OptionError("joint_weight", f"joint_weight must be >= 0, got {joint_weight!r}", "a weight >= 0")
        self.joint_weight = float(joint_weight)
        self._sqrt_jw = float(np.sqrt(self.joint_weight))
        self.gain_design = None if gain_design is None else dict(gain_design)
        if law_design is not None and gain_design is not None:
            raise OptionError("gain_design", "give gain_design (joint PD) or law_design (any law), not both")
        self.law_design = law_design
        self.design: GainDesign | None = None
        if u_limit_ratio is not None and not (float(u_limit_ratio) > 0):
            raise OptionError("u_limit_ratio", f"u_limit_ratio must be > 0, got {u_limit_ratio!r}", "a factor > 0")
        self.u_limit_ratio = None if u_limit_ratio is None else float(u_limit_ratio)
        self.shooting = OptimalPlanProblem(self.plan_model, theta0, thetaf, tf, m, rtol=rtol, atol=atol)
        self.family = self.shooting.family
        self._tq_t, w = torque_quadrature(self.family.t0, self.family.tf, n_torque_points)
        self._tq_w = w / self.family.T
        self._plants = [(p, perturbed_model(model, p.apply(model.arm)) if p.changes_parameters else model)
                        for p in ensemble.plants]
        self.n_recursions = 0
        self.n_closed_loops = 0
        self._memo: dict = {}

    @property
    def shape(self) -> tuple[int, int]:
        """Shape (n, m) of B."""
        return self.shooting.shape

    @property
    def plants(self) -> list:
        """The ensemble's plants, in order: (perturbation, its plant ArmModel) pairs (a copy of the list)."""
        return list(self._plants)

    @property
    def torque_times(self) -> np.ndarray:
        """Times (s) of the torque quadrature on which the torque terms are evaluated."""
        return self._tq_t

    def runs(self, B):
        """(recursion, ok, per-plant residual vectors, torque residuals or None) of B, memoised per B."""
        return self._runs(B)

    def clear_memo(self) -> None:
        """Forget the memoised :meth:`runs` (after the gain or the torque bound changed)."""
        self._memo.clear()

    # -- evaluation ---------------------------------------------------------------
    def _runs(self, B):
        key = np.asarray(B, float).tobytes()
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        self.n_recursions += 1
        rec = backward_recursion(self.plan_model, self.shooting.trajectory(B), rtol=self.rtol, atol=self.atol)
        per, ok = [], bool(rec.ok)
        if ok:
            track = self._tracking(rec)
            for run in track([pert for pert, _ in self._plants]):
                self.n_closed_loops += 1
                if run.status != "success":
                    ok = False
                    break
                sel = run.t >= self.family.tf - 1e-12
                tip, joint = run.tip[sel][::self.stride], run.joint[sel][::self.stride]
                c = 1e3 / np.sqrt(max(tip.shape[0], 1))  # mm, mrad; (1/W) sum -> time average
                per.append((tip.ravel() * c, joint.ravel() * (c * self._sqrt_jw)))
        torque = None
        if ok and (self.torque_weight > 0 or self.u_limit is not None):
            uff = np.asarray(rec.desired(self._tq_t).u_ff, float)
            parts = []
            if self.torque_weight > 0:
                w = np.sqrt(2 * self.torque_weight * self._tq_w)[:, None]
                parts.append((uff / self.u_max[None, :] * w).ravel())
            if self.u_limit is not None:
                over = np.maximum(np.abs(uff) / self.u_limit[None, :] - 1.0, 0.0)
                parts.append((over * np.sqrt(2 * self.limit_weight * self._tq_w)[:, None]).ravel())
            torque = np.concatenate(parts)
        out = (rec, ok, per, torque)
        if len(self._memo) > 64:
            self._memo.clear()
        self._memo[key] = out
        return out

    def _tracking(self, rec):
        """perts -> an iterator of :class:`~flexopt.simulation.prepared.TrackingError` of the closed loop of
        ``rec``: the prepared sampled loop (:meth:`ClosedLoop.tracking_errors`, the plants in compiled blocks)
        or, with continuous control, :func:`simulate` (solve_ivp) plant by plant (stopped early when not
        iterated further)."""
        if self.options.sample_period is not None:
            loop = ClosedLoop(rec, self.gain, self.options)
            return lambda perts: iter(loop.tracking_errors(self.model, perts))

        self.last_simulations = []  # the runs themselves (the collocation's start guess)

        def run(pert):
            res = simulate(self.model, rec, self.gain, self.options, pert)
            self.last_simulations.append(res)
            return TrackingError(res.t, res.tip - res.tip_d, res.theta - res.theta_d, res.status)
        return lambda perts: (run(pert) for pert in perts)

    def per_plant(self, B) -> np.ndarray:
        """J_k (mm^2): each plant's mean-square residual tip plus joint_weight x its mean-square joint error
        (mrad^2) over the window (inf where a run failed)."""
        _, ok, per, _ = self._runs(B)
        if not ok:
            return np.full(self.ensemble.size, np.inf)
        return np.array([float(a @ a + b @ b) for a, b in per])

    def per_plant_rms(self, B) -> tuple[np.ndarray, np.ndarray]:
        """(RMS residual tip (mm), RMS joint error (mrad)) of each plant over the window (inf where a run failed)."""
        _, ok, per, _ = self._runs(B)
        if not ok:
            return np.full(self.ensemble.size, np.inf), np.full(self.ensemble.size, np.inf)
        w = self._sqrt_jw if self._sqrt_jw > 0 else 1.0
        tip = np.array([np.sqrt(float(a @ a)) for a, _ in per])
        joint = (np.array([np.sqrt(float(b @ b)) / w for _, b in per]) if self._sqrt_jw > 0
                 else np.full(len(per), np.nan))
        return tip, joint

    def torque_term(self, B) -> float:
        """torque_weight x (1/t_f) int sum (u_ff/u_max)^2 dt plus the soft torque bound's penalty (0 without)."""
        _, ok, _, tq = self._runs(B)
        return 0.0 if tq is None else 0.5 * float(tq @ tq)

    def cost(self, B) -> float:
        """The statistic of :meth:`per_plant` plus the torque term."""
        J = self.per_plant(B)
        if not np.all(np.isfinite(J)):
            return 1e12
        s = float(np.dot(self.ensemble.weights, J)) if self.statistic == "mean" else float(np.max(J))
        return s + self.torque_term(B)

    def residuals(self, B) -> np.ndarray:
        """r with (mean statistic + torque term) = 1/2 |r|^2 (large finite on a failed run)."""
        _, ok, per, tq = self._runs(B)
        n_tq = self._tq_t.size * self.model.n * ((self.torque_weight > 0) + (self.u_limit is not None))
        size = sum(self._window_size() for _ in self._plants) + n_tq
        if not ok:
            return np.full(size, 1e3)
        parts = [np.sqrt(2 * w) * np.concatenate([a, b]) for w, (a, b) in zip(self.ensemble.weights, per)]
        if tq is not None:
            parts.append(tq)
        return np.concatenate(parts)

    def _window_size(self) -> int:
        Ts = self.options.effective_output_period if self.options.sample_period is None else self.options.sample_period
        k = int(np.floor(self.options.t_after / Ts + 1e-9)) + 1
        return ((k + self.stride - 1) // self.stride) * self.model.n * (1 + (self._sqrt_jw > 0))

    # -- solve ---------------------------------------------------------------
    def start_plan(self):
        """The nominal optimal plan the search starts from: Eq. (16) on J~ by minimum-norm Gauss-Newton.

        J~ = J + :data:`START_TORQUE_WEIGHT` x the Sec. 4.2 torque term with u_max the quintic's peak
        torques (:meth:`OptimalPlanProblem.solve`, method "gauss-newton"), its recursions at
        :data:`START_RTOL` / :data:`START_ATOL`: an isolated optimum defined by the problem, not by where a
        search stopped, so the robust plan starts from the same point on every machine.
        """
        f = self.family
        if START_TORQUE_WEIGHT > 0:  # u_max: the quintic's peak feedforward torques (the term is dimensionless)
            rec = backward_recursion(self.plan_model, self.shooting.trajectory(np.zeros(self.shape)),
                                     rtol=START_RTOL, atol=START_ATOL)
            u_max = np.maximum(np.max(np.abs(np.asarray(rec.desired(self._tq_t).u_ff, float)), axis=0), 1e-9)
            prob = OptimalPlanProblem(self.plan_model, f.theta0, f.thetaf, f.tf, f.m, rtol=START_RTOL, atol=START_ATOL,
                                      torque_weight=START_TORQUE_WEIGHT, u_max=u_max)
        else:
            prob = OptimalPlanProblem(self.plan_model, f.theta0, f.thetaf, f.tf, f.m, rtol=START_RTOL, atol=START_ATOL)
        plan = prob.solve(method="gauss-newton")
        self.n_recursions += prob.n_recursions
        return plan

    def solve(self, B0=None, maxiter: int = 400, refresh: int = 4, ftol: float = 1e-6,
              diff_step: float | None = None, prox_weight: float = PROX_WEIGHT) -> RobustPlanResult:
        """From B0 (default: :meth:`start_plan`) minimise the statistic, to convergence.

        The Jacobian is a forward difference with step ``diff_step`` x accel_scale
        (default :data:`ROBUST_DIFF_STEP`) refreshed every ``refresh``-th call and a
        Broyden secant update between (:class:`SecantJacobian`; ``refresh = 1``:
        forward differences at every iterate).  Every stop is re-checked by a new
        search from a fresh forward difference and a fresh trust region, and the
        plan counts as converged only when that search improves the objective by
        less than ``ftol`` (a search can stop on its own tests in a long valley,
        where its trust region has shrunk: measured at t_f = 5 s, 26.9 against
        24.2 mm^2 between two arithmetics before this re-check).  "mean": the trust-region Gauss-Newton stops on
        its own tests (relative decrease ``ftol``, step 1e-8, gradient 1e-10);
        ``prox_weight`` (mm^2 per unit of |beta - beta_0| / accel_scale squared) adds the
        proximal term prox_weight |beta - beta_0|^2 / accel_scale^2 to the "mean" objective: the
        closed-loop residual has long, nearly flat valleys in B, along which an unregularised search
        stops wherever its tests happen to fire (measured at t_f = 5 s: the same J_R within 0.7 %,
        the nominal residual 6 % apart between two arithmetics); the term makes the optimum a point,
        the same on every machine, at a cost of a fraction of a per cent of J_R (``J_robust`` is
        reported without it).  ``maxiter`` evaluations of the residuals at most, else the status is
        "max_iterations" (a plan that depends on where the search was cut:
        reported, and ``success`` False).
        """
        start = time.perf_counter()
        start_status = "given"
        if B0 is None:
            plan0 = self.start_plan()
            B0, start_status = plan0.B, plan0.status
        t_start = time.perf_counter() - start
        if (self.gain_design is not None or self.law_design is not None
                or self.u_limit_ratio is not None):  # the start plan's recursion, once
            rec0 = backward_recursion(self.plan_model, self.shooting.trajectory(B0), rtol=self.rtol, atol=self.atol)
        if self.law_design is not None:  # any law designed for the start plan (e.g. strain-rate on the loop)
            self.gain = self.law_design(rec0)
            self._memo.clear()
        if self.gain_design is not None:  # robustness-aware Eq. (13) gains for the start plan, then the plan for them
            self.design = design_gains(self.model, rec0, self.ensemble, self.options, base=self.gain,
                                       **self.gain_design)
            self.gain = self.design.gain
            self._memo.clear()
        if self.u_limit_ratio is not None:
            peak = np.max(np.abs(np.asarray(rec0.desired(self._tq_t).u_ff, float)), axis=0)
            self.u_limit = self.u_limit_ratio * np.maximum(peak, 1e-9)
            self._memo.clear()
        C = self.shooting
        beta0 = C.to_beta(B0).ravel()
        J0 = self.per_plant_rms(B0)[0]
        s0 = self.cost(B0)
        h = (ROBUST_DIFF_STEP if diff_step is None else float(diff_step)) * C.accel_scale
        status, message = "failed", ""
        if self.statistic == "mean":
            w_prox = np.sqrt(2.0 * float(prox_weight)) / C.accel_scale

            def fun(b):  # the statistic's residuals, then the proximal term's
                return np.concatenate([self.residuals(C.to_B(b)), w_prox * (np.asarray(b) - beta0)])

            jac = SecantJacobian(fun, h, refresh)
            beta, iters = beta0, 0
            while True:  # every stop is re-checked by a new search from a fresh forward difference
                r = so.least_squares(fun, beta, jac=jac, method="trf", x_scale=C.accel_scale, xtol=1e-8,
                                     ftol=float(ftol), gtol=1e-10, max_nfev=max(1, int(maxiter) - iters))
                iters += int(r.nfev)
                improved = float(r.cost) < (1.0 - float(ftol)) * 0.5 * float(fun(beta) @ fun(beta))
                beta = r.x
                if r.status <= 0 or iters >= int(maxiter) or not improved:
                    break
                jac.expire()  # a search that still improved may have stopped on a shrunken trust region
            status = "converged" if (r.status > 0 and not improved) else "max_iterations"
            message = str(r.message) + ("" if improved else "; a new search from a fresh Jacobian did not improve")
        else:
            dim = beta0.size

            def Jvec(b):
                return self.per_plant(C.to_B(b)) + self.torque_term(C.to_B(b))

            Jjac = jac = SecantJacobian(Jvec, h, refresh)

            x0 = np.concatenate([beta0, [float(np.max(Jvec(beta0)))]])
            cons = {"type": "ineq", "fun": lambda x: x[-1] - Jvec(x[:-1]),
                    "jac": lambda x: np.hstack([-Jjac(x[:-1]), np.ones((self.ensemble.size, 1))])}
            r = so.minimize(lambda x: x[-1], x0, jac=lambda x: np.r_[np.zeros(dim), 1.0], constraints=[cons],
                            method="SLSQP", options={"maxiter": int(maxiter), "ftol": 1e-6 * max(x0[-1], 1e-9)})
            beta = r.x[:-1]
            status = "converged" if r.success else ("max_iterations" if r.nit >= int(maxiter) else "failed")
            message, iters = str(r.message), int(r.nit)
        B = C.to_B(beta)
        if self.cost(B) > s0:  # never worse than the start
            B, message = np.asarray(B0, float), message + " (kept the start: no improvement)"
        rec, ok, _, _ = self._runs(B)
        tip_rms, joint_rms = self.per_plant_rms(B)
        gain_status = "given" if self.design is None else self.design.status
        eQ, edQ = rec.elastic_error if rec.ok else (np.full(self.model.ne, np.nan),) * 2
        J14 = initial_elastic_cost(eQ, edQ, np.eye(self.model.ne), np.eye(self.model.ne)) if rec.ok else float("nan")
        if not ok:
            status, message = "failed", "the closed loop failed at the best B"
        return RobustPlanResult(
            status=status, message=message, J=float(J14), J_tilde=float(J14), trajectory=rec.trajectory,
            iterations=iters, seconds=time.perf_counter() - start, B=B, recursion=rec, statistic=self.statistic,
            J_robust=self.cost(B), J_robust_start=s0, per_plant_mm=tip_rms,
            per_plant_start_mm=J0, per_plant_joint_mrad=joint_rms, joint_weight=self.joint_weight,
            n_recursions=self.n_recursions, n_closed_loops=self.n_closed_loops,
            start_seconds=t_start, m=self.family.m, n_fd_jacobians=jac.n_fd, n_secant_updates=jac.n_secant,
            Kp=np.asarray(self.gain.Kp, float), Kd=np.asarray(self.gain.Kd, float),
            gain_status=gain_status, start_status=start_status)


# ----------------------------------------------------------------------------- robustness-aware PD design
GAIN_DESIGN_STATUSES = ("designed", "no_feasible_gain")
"""Outcomes of :func:`design_gains`: a candidate met the joint tolerance, or none did (the base gain is kept)."""


@dataclass(frozen=True)
class GainCandidate:
    """One candidate of :func:`design_gains`: its gains and what the ensemble's closed loops measured.

    ``residual_mm`` is the ensemble's weighted mean peak residual tip (mm),
    ``worst_residual_mm`` its largest; ``end_joint_error`` the largest
    |Theta(t_f + t_after) - Theta_f| (rad) over the plants;
    ``spectral_radius`` the largest radius of the sampled loop
    (:func:`~flexopt.simulation.stability.check_sampled_loop`) over the
    plants; ``feasible``: stable, every run a success and the joint error
    within the tolerance.
    """

    Kp: np.ndarray
    Kd: np.ndarray
    residual_mm: float
    worst_residual_mm: float
    end_joint_error: float
    spectral_radius: float
    feasible: bool


@dataclass(frozen=True)
class GainDesign:
    """Outcome of :func:`design_gains` (``status`` in :data:`GAIN_DESIGN_STATUSES`)."""

    status: str
    gain: object
    base: object
    best: GainCandidate | None
    candidates: tuple[GainCandidate, ...]
    kd_bound: np.ndarray
    seconds: float

    def rows(self) -> list[dict]:
        """The candidates as table rows (one dict each)."""
        return [{"Kp": c.Kp.tolist(), "Kd": c.Kd.tolist(), "residual_mm": c.residual_mm,
                 "worst_residual_mm": c.worst_residual_mm, "end_joint_error_rad": c.end_joint_error,
                 "spectral_radius": c.spectral_radius, "feasible": c.feasible} for c in self.candidates]


def design_gains(model: ArmModel, desired_source, ensemble: Ensemble, options: SimulationOptions, base=None,
                 kp_scales: Sequence[float] = DESIGN_KP_SCALES, kd_fractions: Sequence[float] = DESIGN_KD_FRACTIONS,
                 joint_tol: float = DESIGN_JOINT_TOL) -> GainDesign:
    """Robustness-aware Eq. (13) gains for a plan: the candidate with the least mean residual over an ensemble.

    Candidates: Kp = s x base.Kp for s in ``kp_scales``, Kd = f x the
    sampled-loop bound 2 J_j / Ts (:func:`~flexopt.simulation.closed_loop.zoh_velocity_gain_limit`,
    smallest over the motion's check points) for f in ``kd_fractions`` (< 1:
    inside the bound).  Each is run on every plant of ``ensemble`` (with its
    initial errors and noise, if declared) along ``desired_source``; it is
    feasible when the sampled loop is stable on every plant
    (:func:`~flexopt.simulation.stability.check_sampled_loop`), every run
    succeeds, and the joints settle within ``joint_tol`` rad by
    t_f + t_after: a softer servo lowers the tip residual but leaves the
    joints off their goal, which the tolerance keeps honest.
    """
    from ..control.feedback import ConstantGain
    from ..simulation.closed_loop import zoh_velocity_gain_limit
    from ..simulation.stability import check_points, check_sampled_loop

    start = time.perf_counter()
    if options.sample_period is None:
        raise OptionError("sample_period", "the gain design bounds Kd by the sampled loop: set a sample period")
    if not (float(joint_tol) > 0):
        raise OptionError("joint_tol", f"joint_tol must be > 0 rad, got {joint_tol!r}", "an angle > 0 (rad)")
    if any(not (0 < float(f) < 1) for f in kd_fractions):
        raise OptionError("kd_fractions", f"Kd fractions of the sampled-loop bound must be in (0, 1), got "
                          f"{list(kd_fractions)!r}", "fractions in (0, 1)")
    base = ConstantGain.paper() if base is None else base
    t_chk = check_points(desired_source)
    theta = np.asarray(desired_source.desired(t_chk).theta, float)
    plants = [(p, w, p.plant(model)) for p, w in zip(ensemble.plants, ensemble.weights)]
    bound = np.min([zoh_velocity_gain_limit(pm, options.sample_period, th) for _, _, pm in plants for th in theta],
                   axis=0)
    cands = []
    for s in kp_scales:
        for f in kd_fractions:
            g = ConstantGain(np.asarray(base.Kp, float) * float(s), bound * float(f))
            rho = max(check_sampled_loop(pm, desired_source, g, options).max_spectral_radius for _, _, pm in plants)
            loop = ClosedLoop(desired_source, g, options)
            res, err, ok = [], [], rho < 1.0
            for run in loop.summaries(model, [p for p, _, _ in plants], stability=False):
                m = run.metrics
                ok = ok and run.status == "success"
                res.append(float(m.residual_peak) * 1e3)
                err.append(float(m.end_joint_error))
            res_a, err_a = np.array(res), np.array(err)
            cands.append(GainCandidate(g.Kp.copy(), g.Kd.copy(), float(np.dot(ensemble.weights, res_a)),
                                       float(np.max(res_a)), float(np.max(err_a)), float(rho),
                                       bool(ok and np.all(np.isfinite(res_a)) and np.max(err_a) <= joint_tol)))
    feas = [c for c in cands if c.feasible]
    best = min(feas, key=lambda c: c.residual_mm) if feas else None
    gain = ConstantGain(best.Kp, best.Kd) if best is not None else base
    return GainDesign("designed" if best is not None else "no_feasible_gain", gain, base, best, tuple(cands), bound,
                      time.perf_counter() - start)


@dataclass(frozen=True, eq=False)
class LawCandidate:
    """One candidate of :func:`design_law`: its label, the ensemble's weighted mean and worst peak residual
    (mm), the largest joint error at t_f + t_after (rad), the largest sampled-loop radius (the estimator, the
    filters, the law and the delay included) and whether it is feasible (stable on every plant, every run a
    success, the joints within the tolerance)."""

    label: str
    residual_mm: float
    worst_residual_mm: float
    end_joint_error: float
    spectral_radius: float
    feasible: bool


@dataclass(frozen=True, eq=False)
class LawDesign:
    """Outcome of :func:`design_law`: ``status`` ("designed" or "no_feasible_gain"), the chosen law (the
    least unstable candidate when none is feasible), its index, every candidate, the seconds spent."""

    status: str
    law: object
    index: int
    candidates: tuple[LawCandidate, ...]
    seconds: float

    def rows(self) -> list[dict]:
        """The candidates as table rows (one dict each)."""
        return [{"label": c.label, "residual_mm": c.residual_mm, "worst_residual_mm": c.worst_residual_mm,
                 "end_joint_error_rad": c.end_joint_error, "spectral_radius": c.spectral_radius,
                 "feasible": c.feasible} for c in self.candidates]


def design_law(model: ArmModel, desired_source, ensemble: Ensemble, options: SimulationOptions, candidates,
               labels=None, joint_tol: float = DESIGN_JOINT_TOL) -> LawDesign:
    """The control law (any gain or :class:`~flexopt.control.linear.ControlLaw`) with the least mean residual
    over an ensemble, among candidates stable on every plant of it under the declared loop (``options``:
    delay, estimator, gauges, friction) whose runs succeed with the joints settled within ``joint_tol``;
    the generalisation of :func:`design_gains` to laws with a linear part."""
    start = time.perf_counter()
    if not (float(joint_tol) > 0):
        raise OptionError("joint_tol", f"joint_tol must be > 0 rad, got {joint_tol!r}", "an angle > 0 (rad)")
    cands = list(candidates)
    if not cands:
        raise ValueError("design_law needs at least one candidate")
    labels = [str(i) for i in range(len(cands))] if labels is None else [str(x) for x in labels]
    out = []
    for law, label in zip(cands, labels):
        loop = ClosedLoop(desired_source, law, options)
        res, err, rho, ok = [], [], 0.0, True
        for run in loop.summaries(model, list(ensemble.plants)):
            r = run.metrics.sampled_spectral_radius
            rho = max(rho, np.inf if r is None else float(r))
            ok = ok and run.status == "success"
            res.append(float(run.metrics.residual_peak) * 1e3)
            err.append(float(run.metrics.end_joint_error))
        res_a, err_a = np.array(res), np.array(err)
        feasible = bool(ok and rho < 1.0 and np.all(np.isfinite(res_a)) and np.max(err_a) <= joint_tol)
        out.append(LawCandidate(label, float(np.dot(ensemble.weights, res_a)), float(np.max(res_a)),
                                float(np.max(err_a)), rho, feasible))
    feas = [i for i, c in enumerate(out) if c.feasible]
    if feas:
        i = min(feas, key=lambda j: out[j].residual_mm)
        status = "designed"
    else:
        i = min(range(len(out)), key=lambda j: out[j].spectral_radius)
        status = "no_feasible_gain"
    return LawDesign(status, cands[i], i, tuple(out), time.perf_counter() - start)
