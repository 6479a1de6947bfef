"""One plan prepared for many closed-loop runs: Monte Carlo, sensitivity curves, robust planning.

:class:`ClosedLoop` samples a desired source and its gains ONCE on the
zero-order-hold grid of :class:`~flexopt.simulation.closed_loop.SimulationOptions`,
then runs the compiled sample loop of Eq. (13) on plant after plant::

    loop = ClosedLoop(plan, ConstantGain.paper(), SimulationOptions())
    res = loop.simulate(model, Perturbation.paper())       # SimulationResult, with time series
    one = loop.summary(model, Perturbation.paper())        # RunSummary: status + Metrics only
    runs = loop.summaries(model, [Perturbation(EI_scale=s) for s in np.linspace(0.6, 1.4, 41)])
    summary_table(runs)                                    # one row per plant (pandas)

:func:`~flexopt.simulation.closed_loop.simulate` is ``ClosedLoop(...).simulate(...)``
with the preparation memoised per (source, gain, options) (:func:`prepared_loop`).

What a run costs, and what is done once:

* once per ClosedLoop: the desired motion, feedforward and gains on every
  sample (``source.desired(t)``), the desired tip deflection, the 5
  configurations and gains of the sampled-loop stability check;
* once per plant (memoised per ClosedLoop on the plant's parameters): the
  zero-order-hold gain ratio and the spectral radius of the linearised
  sampled loop (:func:`~flexopt.simulation.stability.sampled_loop_radii`);
  the perturbed ArmModel itself is memoised by
  :func:`~flexopt.simulation.perturbation.perturbed_model` (an EI change
  reuses the mode shapes);
* every run: the noise draw, the compiled loop, the metrics from the samples.

A ClosedLoop holds plain arrays only (no source, no model), so it pickles:
:func:`summarise_plants` is a top-level task that a process pool or a
backend ships to its workers with the nominal arm as plain data, and
:func:`run_plants` maps it over chunks of plants with any ``map``.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
import weakref
from functools import lru_cache
from typing import TYPE_CHECKING, Callable, Iterable, NamedTuple, Sequence

import numpy as np

if TYPE_CHECKING:  # pandas is imported by the functions that build tables
    import pandas as pd

from ..control.linear import ControlLaw, LinearFeedback, LinearSchedule, gauge_prefilter
from ..diagnostics import OptionError
from ..model.dynamics import ArmModel
from ..model.links import Arm
from ..numerics.ode import STATUS_NAMES
from .loop import (SUCCESS, FeedbackChain, RunSummary, SimulationOptions, SimulationResult, SimulationStats, blow_up,
                   empty_metrics, empty_result, finish_result, gain_samples, goal, integrator_failed, run_metrics,
                   sample_grid, sample_loop, source_ok, zoh_gain_ratio)
from . import compiled
from .perturbation import Perturbation
from .stability import check_points, gains_at, sampled_loop_radii

__all__ = ["ClosedLoop", "TrackingError", "BATCH_PLANTS", "batch_loop", "prepared_loop", "summary_table",
           "summarise_plants", "run_plants"]

#: number of linearisation points of the per-run sampled-loop check (as ``check_sampled_loop``)
CHECK_POINTS = 5
_PLANT_CHECKS_MAX = 256
#: plants per compiled call of :meth:`ClosedLoop.summaries` (:func:`~flexopt.simulation.compiled.zoh_batch`): enough
#: to keep every core busy, few enough that a block's samples (B x samples x 2N floats) stay small
BATCH_PLANTS = 32


def _c(a, rows: int, cols: int) -> np.ndarray:
    """A fresh writable C-contiguous float array (rows, cols): one compiled signature for the loop."""
    return np.array(np.asarray(a, float).reshape(rows, cols), dtype=float, order="C")


class TrackingError(NamedTuple):
    """:meth:`ClosedLoop.tracking_error`: samples t (k,), tip - tip_d (k, n), Theta - Theta_d (k, n) and the status
    ("success", "blow_up", "integrator_failed" or "skipped")."""

    t: np.ndarray
    tip: np.ndarray
    joint: np.ndarray
    status: str


class ClosedLoop:
    """Eq. (13) under a zero-order hold, prepared once for one plan and run on many plants.

    Parameters
    ----------
    desired_source
        ``t0``, ``tf`` and ``desired(t) -> DesiredMotion``: a RecursionResult
        or a baseline source (see :mod:`~flexopt.simulation.closed_loop`).  A
        failed source (``ok`` false) gives "skipped" runs.
    gain
        ``sample(t_grid)`` (and ``at(t)``): ConstantGain or ScheduledGain.
    options : SimulationOptions
        Must have a ``sample_period`` (continuous control runs through
        :func:`~flexopt.simulation.closed_loop.simulate` only).

    Notes
    -----
    The loop, the measurement model and the results are exactly those of
    :func:`~flexopt.simulation.closed_loop.simulate` (which calls this
    class).  The object keeps no reference to the source or the gain: only
    their samples.
    """

    def __repr__(self) -> str:
        o = self.options
        state = f", skipped={self.skip_reason!r}" if self.skip_reason else ""
        return (f"ClosedLoop(t0={self.t0:g}, tf={self.tf:g}, t_after={o.t_after:g}, "
                f"sample_period={self.sample_period:g}, velocity={o.velocity!r}{state})")

    def __init__(self, desired_source, gain, options: SimulationOptions = SimulationOptions()):
        if not isinstance(options, SimulationOptions):
            raise TypeError(f"options must be SimulationOptions, got {type(options).__name__}")
        if options.sample_period is None:
            raise ValueError("ClosedLoop needs a sampled controller (SimulationOptions.sample_period); "
                             "continuous control runs through simulate()")
        self.options = options
        self.sample_period: float = options.sample_period  #: the controller period Ts (s)
        self.t0, self.tf = float(desired_source.t0), float(desired_source.tf)
        ok, why = source_ok(desired_source)
        self.skip_reason = "" if ok else why
        self.e2 = getattr(desired_source, "e2", None)
        self.peak_ratio_desired = getattr(desired_source, "peak_deflection_ratio", None)
        self._theta_f = goal(desired_source, ok)
        self._checks: dict = {}
        self._checks_lock = threading.Lock()
        law = gain if isinstance(gain, ControlLaw) else ControlLaw(gain)
        self.law_name = law.name or (law.linear.name if law.linear is not None else "")
        n = self._theta_f.size if self._theta_f.size else int(law.n)
        gauges = options.gauges
        self.n_s = n if gauges is not None else 0
        linear = law.linear if law.linear is not None else LinearFeedback.none(n, self.n_s)
        if (linear.n, linear.n_s) != (n, self.n_s):
            raise OptionError("gauges", f"the controller's linear part reads {linear.n_s} strain-gauge signal(s), "
                              f"the loop declares {self.n_s} (SimulationOptions.gauges)",
                              "declare the gauges of the loop, or a controller without strain feedback")
        if gauges is not None and gauges.filter_hz is not None and not linear.is_zero:
            linear = linear.after(gauge_prefilter(options.sample_period, n, self.n_s, gauges.filter_hz))
        self.linear = linear
        self.friction_feedforward = bool(law.friction_feedforward)
        if ok:
            self._sample(desired_source, law.gain)

    def _sample(self, source, gain) -> None:
        Ts = self.sample_period
        t = sample_grid(self.t0, self.tf + self.options.t_after, Ts)
        n = self._theta_f.size
        d = source.desired(t)
        self.t = t
        self.theta_d = _c(d.theta, t.size, n)
        self.dtheta_d = _c(d.dtheta, t.size, n)
        self.u_ff = _c(d.u_ff, t.size, n)
        Q_d = np.asarray(d.Q, float).reshape(t.size, -1)
        model = getattr(source, "model", None)
        if self.friction_feedforward:  # the declared friction at the desired velocity (Sec. 4.3's static torque)
            if self.options.friction is not None:
                self.u_ff += self.options.friction.torque(self.dtheta_d, n)
            elif isinstance(model, ArmModel):
                self.u_ff += np.array([model.joint_friction(v) for v in self.dtheta_d])
        self._Q_d_all = np.ascontiguousarray(Q_d)
        # the desired gauge signals with the planning model's modes (else per plant, with the plant's)
        self._s_d = (Q_d @ model.gauge_matrix(self.options.gauges.signal).T
                     if self.options.gauges is not None and isinstance(model, ArmModel) else None)
        self._law_chain = FeedbackChain.of(self.linear, t, self.options.delay_samples, self.n_s, n + Q_d.shape[1])
        self._tip_d: np.ndarray | None  # the desired tip deflection, or (no planning model) the desired Q
        self._Q_d: np.ndarray | None
        if isinstance(model, ArmModel):
            if Q_d.shape[1] != model.ne:
                raise ValueError(f"desired elastic coordinates have {Q_d.shape[1]} entries, "
                                 f"the planning model has {model.ne}")
            self._tip_d, self._Q_d = model.tip_deflection(Q_d), None
        else:  # no planning model: the tip deflection is taken with the simulated plant's modes
            self._tip_d, self._Q_d = None, Q_d
        self.Kp, self.Kd = gain_samples(gain, t, n)
        self._zeros = np.zeros((t.size, n))
        tc = check_points(source, CHECK_POINTS)
        self._check_theta = _c(source.desired(tc).theta, tc.size, n)
        g = [gains_at(gain, tk, n) for tk in tc]
        self._check_Kp = np.array([k[0] for k in g])
        self._check_Kd = np.array([k[1] for k in g])
        lin = self.linear
        at = [lin.at(tk) if isinstance(lin, LinearSchedule) else lin for tk in tc]
        # the check points grouped by the law in force there: one batched check per law
        self._check_groups = [(law, np.array([i for i, a in enumerate(at) if a is law]))
                              for law in dict.fromkeys(at)]

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_checks"] = {}  # per-process memo
        del state["_checks_lock"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._checks_lock = threading.Lock()

    # ------------------------------------------------------------------ properties
    @property
    def ok(self) -> bool:
        """False when the desired source failed (every run is "skipped")."""
        return not self.skip_reason

    @property
    def n_samples(self) -> int:
        """Samples per run (t0 to t_f + t_after at the sample period); 0 for a failed source."""
        return int(self.t.size) if self.ok else 0

    def theta_f(self, n: int) -> np.ndarray:
        """Theta_f (n,) (NaN for a failed source without a trajectory)."""
        th = self._theta_f
        if th.size == 0:
            th = np.full(n, np.nan)
        if th.size != n:
            raise ValueError(f"desired motion has {th.size} joints, the plant has {n}")
        return th

    # ------------------------------------------------------------------ per-plant checks
    def plant_checks(self, plant: ArmModel, stability: bool = True) -> tuple[float | None, float | None]:
        """(zoh_gain_ratio, sampled_spectral_radius) of ``plant`` (already perturbed) under this plan.

        The radius is the largest over :data:`CHECK_POINTS` points of [t0, tf]
        (as :func:`~flexopt.simulation.stability.check_sampled_loop`; None when
        ``stability`` is False or the linearisation fails).  Memoised per plant
        parameters (params, K, D).
        """
        key = (plant.arm.modes, plant.params.tobytes(), plant.K.tobytes(), plant.D.tobytes())
        with self._checks_lock:
            hit = self._checks.get(key)
        if hit is not None and (hit[2] or not stability):
            return hit[0], hit[1] if stability else None
        ratio = zoh_gain_ratio(plant, self.sample_period, self.Kd,
                                (self.theta_d[0], self.theta_f(plant.n)))
        rho, tried = None, False
        if stability:
            tried = True
            try:
                G = self.gauge_rows(plant)
                rho = float(max(np.max(sampled_loop_radii(plant, self._check_theta[idx], self._check_Kp[idx],
                                                          self._check_Kd[idx], self.options, law, G))
                                for law, idx in self._check_groups))
            except (FloatingPointError, np.linalg.LinAlgError):
                rho = None
        with self._checks_lock:
            if len(self._checks) >= _PLANT_CHECKS_MAX:
                self._checks.pop(next(iter(self._checks)))
            self._checks[key] = (ratio, rho, tried)
        return ratio, rho

    # ------------------------------------------------------------------ runs
    def _initial(self, plant_p: ArmModel, pert: Perturbation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The run's initial state y0 (2N,) and joint measurement noise (ns, n) x 2 (the shared zeros without)."""
        n, N = plant_p.n, plant_p.N
        ns = self.t.size
        err = pert.initial_error(plant_p)
        if pert.has_noise:
            noise = pert.noise(ns, n)
            nth, ndth = _c(noise.theta, ns, n), _c(noise.dtheta, ns, n)
        else:
            nth = ndth = self._zeros
        y0 = np.zeros(2 * N)
        y0[:n] = self.theta_d[0] + err.dtheta0
        y0[n:N] = plant_p.static_equilibrium(y0[:n]) + err.dq0  # at rest: Q = Q_eq (0 without gravity)
        return y0, nth, ndth

    def _plant_params(self, plant_p: ArmModel) -> np.ndarray:
        """The parameter vector the loop integrates (with the options' joint friction, if any)."""
        friction = self.options.friction
        return plant_p.params if friction is None else friction.params(plant_p)

    def _plan_args(self) -> tuple:
        """The plan's samples, the compiled loop's arguments after (t0, Ts, y0) (:func:`~.compiled.zoh_loop`)."""
        return (self.theta_d, self.dtheta_d, self.u_ff, self.Kp, self.Kd)

    def _option_args(self, n: int) -> tuple:
        """The options' arguments of the compiled loop after the joint noise (:func:`~.compiled.zoh_loop`)."""
        opts = self.options
        return (opts.torque_limits(n), opts.quantisation_steps(n), opts.velocity == "difference",
                opts.filter_coefficient)

    def _stopped(self, code: int, k_last: int, Y, U, TM, VM, n_rhs, n_steps, n_sat, seconds: float):
        """The samples of a finished loop, how it stopped, t_stop and its stats."""
        opts = self.options
        t = self.t
        if code == 0:
            stop, t_stop = SUCCESS, float(t[-1])
        elif code == 2:
            t_stop = float(t[k_last + 1])
            stop = blow_up(t_stop, opts.max_norm)
        else:
            t_stop = float(t[k_last])
            stop = integrator_failed(f"integrator {STATUS_NAMES[code - 10]} at t = {t_stop:.4g} s", t_stop)
        m = k_last + 1
        stats = SimulationStats(int(m), int(n_steps), int(n_rhs), int(n_sat), float(seconds))
        return Y[:m], U[:m], TM[:m], VM[:m], stop, t_stop, stats

    def _integrate(self, plant_p: ArmModel, pert: Perturbation):
        """The compiled sample loop on the perturbed plant: samples, how it stopped, t_stop, stats."""
        opts = self.options
        n = plant_p.n
        y0, nth, ndth = self._initial(plant_p, pert)
        loop = sample_loop(plant_p)
        chain = self.chain(plant_p, pert)
        params = self._plant_params(plant_p)
        start = time.perf_counter()
        code, k_last, Y, U, TM, VM, _, n_rhs, n_steps, n_sat = loop(
            self.t0, opts.sample_period, y0, *self._plan_args(), nth, ndth, *self._option_args(n), params,
            plant_p.K, plant_p.D, opts.rtol, opts.atol, opts.max_norm, *chain.args())
        return self._stopped(code, k_last, Y, U, TM, VM, n_rhs, n_steps, n_sat, time.perf_counter() - start)

    def _integrate_many(self, plants: Sequence[ArmModel], perts: Sequence[Perturbation]) -> list:
        """:meth:`_integrate` on each (perturbed plant, perturbation), the plants of one structure in blocks of
        :data:`BATCH_PLANTS` through one compiled call each (:func:`~flexopt.simulation.compiled.zoh_batch`,
        parallel over the plants); ``stats.seconds`` of a batched run is its block's wall time / block size."""
        out: list = [None] * len(plants)
        groups: dict = {}
        for i, pl in enumerate(plants):
            groups.setdefault((pl.specialised(compiled).__name__, pl.params.size, pl.N), []).append(i)
        for idx in groups.values():
            for s in range(0, len(idx), BATCH_PLANTS):
                block = idx[s:s + BATCH_PLANTS]
                if len(block) == 1:
                    out[block[0]] = self._integrate(plants[block[0]], perts[block[0]])
                    continue
                for i, run in zip(block, self._integrate_block([plants[i] for i in block],
                                                               [perts[i] for i in block])):
                    out[i] = run
        return out

    def _integrate_block(self, plants: Sequence[ArmModel], perts: Sequence[Perturbation]) -> list:
        """One :func:`~flexopt.simulation.compiled.zoh_batch` call on plants of one structure."""
        opts = self.options
        first = plants[0]
        inits = [self._initial(pl, p) for pl, p in zip(plants, perts)]
        chains = [self.chain(pl, p) for pl, p in zip(plants, perts)]
        law = chains[0].args()
        stack = lambda rows: np.ascontiguousarray(np.stack(rows))  # noqa: E731
        args = (self.t0, opts.sample_period, stack([a[0] for a in inits]), *self._plan_args(),
                stack([a[1] for a in inits]), stack([a[2] for a in inits]), *self._option_args(first.n),
                stack([self._plant_params(pl) for pl in plants]), stack([pl.K for pl in plants]),
                stack([pl.D for pl in plants]), opts.rtol, opts.atol, opts.max_norm, law[0],
                stack([c.G for c in chains]), stack([c.s_d for c in chains]), stack([c.noise for c in chains]),
                stack([c.bias for c in chains]), *law[5:])
        batch = batch_loop(first)
        with _BATCH_LOCK:  # one parallel call at a time (the workqueue threading layer: numerics.jitcache)
            start = time.perf_counter()
            res = batch(*args)
            seconds = (time.perf_counter() - start) / len(plants)
        status, k_last, Y, U, TM, VM, _, n_rhs, n_steps, n_sat = res
        return [self._stopped(int(status[b]), int(k_last[b]), Y[b], U[b], TM[b], VM[b], n_rhs[b], n_steps[b],
                              n_sat[b], seconds) for b in range(len(plants))]

    def gauge_rows(self, plant: ArmModel) -> np.ndarray:
        """The plant's gauge rows on q, (n_s, N): what the strain gauges read, s = G q (zero columns on Theta)."""
        G = np.zeros((self.n_s, plant.N))
        if self.n_s:
            G[:, plant.n:] = plant.gauge_matrix(self.options.gauges.signal)  # type: ignore[union-attr]
        return G

    def chain(self, plant_p: ArmModel, pert: Perturbation) -> FeedbackChain:
        """The loop's delay, gauges (their desired signals from Q_d, noise drawn from the perturbation's seed,
        bias) and linear law for one (perturbed) plant."""
        if self.n_s == 0:
            return self._law_chain
        gauges = self.options.gauges
        assert gauges is not None
        ns, n = self.t.size, plant_p.n
        s_d = self._s_d if self._s_d is not None else self._Q_d_all @ plant_p.gauge_matrix(gauges.signal).T
        level = gauges.noise_levels(n)
        if np.any(level > 0):
            rng = np.random.default_rng([int(pert.seed), 22])  # its own stream: the joints' noise is unchanged
            noise = rng.uniform(-1.0, 1.0, size=(ns, n)) * level
        else:
            noise = np.zeros((ns, n))
        return self._law_chain.reading(self.gauge_rows(plant_p), s_d, noise, gauges.biases(n))

    def _tip_desired(self, plant_p: ArmModel, m: int | None = None) -> np.ndarray:
        if self._tip_d is not None:
            return self._tip_d if m is None else self._tip_d[:m]
        if self._Q_d is None:
            raise ValueError("no desired motion: the desired source failed")
        Q_d = self._Q_d if m is None else self._Q_d[:m]
        if Q_d.shape[1] != plant_p.ne:
            raise ValueError(f"desired elastic coordinates have {Q_d.shape[1]} entries, "
                             f"the planning model has {plant_p.ne}")
        return plant_p.tip_deflection(Q_d)

    def simulate(self, plant: ArmModel, perturbation: Perturbation | None = None) -> SimulationResult:
        """One run with its time series: the same result as :func:`~flexopt.simulation.closed_loop.simulate`.

        Parameters
        ----------
        plant : ArmModel
            The NOMINAL plant (the perturbation's parameter errors are applied here).
        perturbation : Perturbation or None
            Parameter errors, initial-state errors and measurement noise.
        """
        pert = perturbation if perturbation is not None else Perturbation()
        plant_p = pert.plant(plant)
        theta_f = self.theta_f(plant.n)
        if not self.ok:
            return empty_result(plant_p, self.options, perturbation, self.skip_reason, theta_f, self.t0,
                                 self.tf, self.e2)
        Y, U, TM, VM, stop, _, stats = self._integrate(plant_p, pert)
        m = stats.n_samples
        n = plant_p.n
        # zero-order hold: the work of u_k over [t_k, t_{k+1}] is exactly u_k . (theta_{k+1} - theta_k)
        dW = np.einsum("ij,ij->i", U[:-1], np.diff(Y[:, :n], axis=0))
        work = np.concatenate([[0.0], np.cumsum(dW)])
        decim = int(round(self.options.effective_output_period / self.sample_period))
        ratio, rho = self.plant_checks(plant_p)
        return finish_result(plant_p, self.options, perturbation, self.t[:m], Y, U, self.theta_d[:m],
                       self.dtheta_d[:m], self._tip_desired(plant_p, m), work, stop, stats, self.t0,
                       self.tf, theta_f, decim, self.e2, self.peak_ratio_desired, ratio, rho, TM, VM)

    def summary(self, plant: ArmModel, perturbation: Perturbation | None = None,
                stability: bool = True) -> RunSummary:
        """One run without time series: its status and :class:`~flexopt.simulation.metrics.Metrics`.

        The metrics equal those of :meth:`simulate` (same samples, same
        :func:`~flexopt.simulation.metrics.compute_metrics`).  ``stability=False``
        skips the sampled-loop spectral radius (``sampled_spectral_radius`` None).
        """
        return self.summaries(plant, [perturbation], stability)[0]

    def _skipped(self, plant_p: ArmModel, perturbation: Perturbation | None) -> RunSummary:
        metrics = empty_metrics(plant_p, self.options, self.skip_reason, self.theta_f(plant_p.n), self.tf, self.e2)
        return RunSummary("skipped", self.skip_reason, None, float("nan"), metrics,
                          SimulationStats(0, 0, 0, 0, 0.0), perturbation, plant_p.arm.name)

    def _summary_of(self, plant_p: ArmModel, perturbation: Perturbation | None, run, stability: bool) -> RunSummary:
        """The :class:`RunSummary` of one integrated run (:meth:`_integrate`'s tuple)."""
        Y, U, _, _, stop, t_stop, stats = run
        m = stats.n_samples
        n = plant_p.n
        tip = plant_p.tip_deflection(Y[:, n:plant_p.N])
        ratio, rho = self.plant_checks(plant_p, stability)
        metrics = run_metrics(plant_p, self.options, self.t[:m], Y[:, :n], U, tip, self._tip_desired(plant_p, m),
                               self.theta_f(plant_p.n), self.tf, self.e2, self.peak_ratio_desired, stop, stats,
                               ratio, rho)
        return RunSummary(stop.status, stop.message, stop.blowup_time, t_stop, metrics, stats, perturbation,
                          plant_p.arm.name)

    def tracking_error(self, plant: ArmModel, perturbation: Perturbation | None = None) -> "TrackingError":
        """One run's tracking errors only, on every sample: the cheapest run (no metrics, no stability check).

        What a closed-loop objective over many plants needs
        (:mod:`flexopt.planners.robust`): the tip-deflection error and the joint
        error Theta - Theta_d.  A run that stops early returns its samples so far.
        """
        return self.tracking_errors(plant, [perturbation])[0]

    def tracking_errors(self, plant: ArmModel, perturbations: Iterable[Perturbation | None]) -> list["TrackingError"]:
        """:meth:`tracking_error` for each perturbation, in order; the plants integrated in blocks as
        :meth:`summaries` does."""
        perts = [p if p is not None else Perturbation() for p in perturbations]
        if not self.ok:
            return [TrackingError(np.zeros(0), np.zeros((0, plant.n)), np.zeros((0, plant.n)), "skipped")
                    for _ in perts]
        out = []
        for s in range(0, len(perts), BATCH_PLANTS):
            block = perts[s:s + BATCH_PLANTS]
            plants = [p.plant(plant) for p in block]
            for plant_p, (Y, _, _, _, stop, _, stats) in zip(plants, self._integrate_many(plants, block)):
                m = stats.n_samples
                n = plant_p.n
                tip = plant_p.tip_deflection(Y[:, n:plant_p.N])
                out.append(TrackingError(self.t[:m], tip - self._tip_desired(plant_p, m),
                                         Y[:m, :n] - self.theta_d[:m], stop.status))
        return out

    def tip_error(self, plant: ArmModel, perturbation: Perturbation | None = None
                  ) -> tuple[np.ndarray, np.ndarray, str]:
        """(t (k,), tip - tip_d (k, n), status) of :meth:`tracking_error`."""
        r = self.tracking_error(plant, perturbation)
        return r.t, r.tip, r.status

    def summaries(self, plant: ArmModel, perturbations: Iterable[Perturbation | None],
                  stability: bool = True, progress: Callable[[int, RunSummary], None] | None = None
                  ) -> list[RunSummary]:
        """:meth:`summary` for each perturbation, in order (``progress(i, summary)`` after each).

        The plants are integrated in blocks of :data:`BATCH_PLANTS`, one compiled call per block
        (:func:`~flexopt.simulation.compiled.zoh_batch`, parallel over the plants): the same samples as one
        :meth:`summary` per plant.  With several blocks the compiled calls run in a helper thread (they release
        the GIL), so that this thread builds the next block's plants and the last block's metrics and checks
        meanwhile: one compiled call at a time, the results in order.
        """
        perts = list(perturbations)
        self.theta_f(plant.n)
        starts = list(range(0, len(perts), BATCH_PLANTS))

        def given_of(s: int) -> list[Perturbation | None]:
            return perts[s:s + BATCH_PLANTS]

        def prepare(s: int) -> tuple[list[Perturbation], list[ArmModel]]:
            block = [p if p is not None else Perturbation() for p in given_of(s)]
            return block, [p.plant(plant) for p in block]

        out: list[RunSummary] = []

        def finish(s: int, plants: list[ArmModel], runs: list) -> None:
            for given, plant_p, run in zip(given_of(s), plants, runs):
                one = self._skipped(plant_p, given) if run is None else self._summary_of(plant_p, given, run,
                                                                                          stability)
                out.append(one)
                if progress is not None:
                    progress(len(out) - 1, one)

        if not self.ok or len(starts) < 2:
            for s in starts:
                block, plants = prepare(s)
                finish(s, plants, self._integrate_many(plants, block) if self.ok else [None] * len(block))
            return out
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="flexopt-loop") as pool:
            block, plants = prepare(starts[0])
            pending = pool.submit(self._integrate_many, plants, block)
            for i, s in enumerate(starts):
                nxt = prepare(starts[i + 1]) if i + 1 < len(starts) else None
                runs = pending.result()
                if nxt is not None:
                    pending = pool.submit(self._integrate_many, nxt[1], nxt[0])
                finish(s, plants, runs)
                if nxt is not None:
                    block, plants = nxt
        return out


# ---------------------------------------------------------------------------- the batched loop
_BATCH_WARM: set[str] = set()
_BATCH_LOCK = threading.Lock()


def batch_loop(model: ArmModel):
    """The compiled many-plant loop for the model's structure (:func:`~flexopt.simulation.compiled.zoh_batch`,
    compiled once and cached on disk), loaded on a two-plant, one-sample problem first (run timings exclude it)."""
    mod = model.specialised(compiled)
    with _BATCH_LOCK:
        if mod.__name__ not in _BATCH_WARM:
            n, N = model.n, model.N
            one = np.zeros((1, n))
            two = np.zeros((2, 1, n))
            chain = FeedbackChain.none(n, N, 1).args()
            pair = lambda a: np.ascontiguousarray(np.stack([a, a]))  # noqa: E731
            mod.zoh_batch(0.0, 1.0, np.zeros((2, 2 * N)), one, one, one, one, one, two, two, np.full(n, np.inf),
                          np.zeros(n), False, 0.0, pair(model.params), pair(model.K), pair(model.D), 1e-8, 1e-10,
                          1e4, chain[0], pair(chain[1]), pair(chain[2]), pair(chain[3]), pair(chain[4]), *chain[5:])
            _BATCH_WARM.add(mod.__name__)
    return mod.zoh_batch


# ---------------------------------------------------------------------------- memo for simulate()
_PREPARED_LOCK = threading.Lock()
_PREPARED: "weakref.WeakKeyDictionary[object, list]" = weakref.WeakKeyDictionary()
_PREPARED_PER_SOURCE = 4


def prepared_loop(desired_source, gain, options: SimulationOptions) -> ClosedLoop:
    """The :class:`ClosedLoop` of (source, gain, options), memoised while the source lives.

    Keyed by the source object (weakly) and the gain object (by identity) and
    the options (by value); sources that cannot be weakly referenced or
    hashed are prepared afresh.
    """
    with _PREPARED_LOCK:
        try:
            entries = _PREPARED.get(desired_source)
        except TypeError:  # unhashable or not weak-referenceable
            return ClosedLoop(desired_source, gain, options)
        for g, o, loop in entries or ():
            if g is gain and o == options:
                return loop
    loop = ClosedLoop(desired_source, gain, options)
    with _PREPARED_LOCK:
        try:
            entries = _PREPARED.setdefault(desired_source, [])
        except TypeError:
            return loop
        entries.append((gain, options, loop))
        del entries[:-_PREPARED_PER_SOURCE]
    return loop


# ---------------------------------------------------------------------------- many plants
def summary_table(summaries: Iterable[RunSummary], labels: Iterable[dict] | None = None) -> pd.DataFrame:
    """One row per run (:meth:`RunSummary.as_row`), with optional label columns first (one dict per run)."""
    import pandas as pd

    rows = []
    summaries = list(summaries)
    label_rows = list(labels) if labels is not None else [{}] * len(summaries)
    if len(label_rows) != len(summaries):
        raise ValueError(f"{len(label_rows)} label rows for {len(summaries)} runs")
    for lab, s in zip(label_rows, summaries):
        rows.append({**lab, **s.as_row()})
    return pd.DataFrame(rows)


@lru_cache(maxsize=8)
def _nominal_model(arm: Arm) -> ArmModel:
    return ArmModel(arm)


def summarise_plants(loop: ClosedLoop, arm: Arm, perturbations: Sequence[Perturbation | None],
                     stability: bool = True) -> list[RunSummary]:
    """Top-level (picklable) task: ``loop.summaries`` on the nominal ``arm`` under each perturbation.

    The ArmModel of ``arm`` is built once per process (memoised), so a worker
    that runs many chunks builds it once; ``loop`` and ``arm`` are plain data.
    """
    return loop.summaries(_nominal_model(arm), perturbations, stability)


def _chunk_task(args) -> list[RunSummary]:
    loop, arm, perts, stability = args
    return summarise_plants(loop, arm, perts, stability)


def run_plants(loop: ClosedLoop, arm: Arm, perturbations: Sequence[Perturbation | None],
               mapper: Callable = map, chunk_size: int = 50, stability: bool = True) -> list[RunSummary]:
    """The plan on every plant, in chunks of ``chunk_size`` through ``mapper(fn, chunks)``, in order.

    ``mapper`` is anything with the signature of the builtin ``map``
    (default: serial in this process): ``ProcessPoolExecutor.map``,
    ``multiprocessing.Pool.map``, or a study backend's ``map``.  Each chunk
    is one :func:`summarise_plants` call.
    """
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
    perts = list(perturbations)
    chunks = [(loop, arm, perts[i:i + chunk_size], stability) for i in range(0, len(perts), chunk_size)]
    out: list[RunSummary] = []
    for part in mapper(_chunk_task, chunks):
        out.extend(part)
    return out
