"""The closed loop's shared pieces: options, results and the steps of a run (used by both loops).

:func:`~flexopt.simulation.closed_loop.simulate` (continuous control, and the
entry point) and :class:`~flexopt.simulation.prepared.ClosedLoop` (the sampled
controller prepared once for many plants) build their runs from the same
steps here, so that a sampled run and a continuous run end, measure and
report alike:

* the records: :class:`SimulationOptions`, :class:`SimulationStats`,
  :class:`SimulationResult`, :class:`RunSummary`;
* the controller's velocity estimate (:func:`velocity_estimate`) and the
  compiled sample loop for a model's structure (:func:`sample_loop`);
* what a desired source offers (:func:`source_ok`, :func:`goal`,
  :func:`desired_tip`) and the controller grid (:func:`sample_grid`,
  :func:`gain_samples`);
* how a run ends (:class:`Stop`, :data:`SUCCESS`, :func:`blow_up`,
  :func:`integrator_failed`) and what it reports (:func:`run_metrics`,
  :func:`finish_result`, :func:`empty_metrics`, :func:`empty_result`).

The module docstring of :mod:`~flexopt.simulation.closed_loop` describes the
controller, the sampling period and the desired sources.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:  # pandas is imported by the functions that build tables
    import pandas as pd

from ..diagnostics import (BLOW_UP, INTEGRATOR_FAILED, SAMPLED_LOOP_UNSTABLE, SOURCE_FAILED, TORQUE_SATURATED,
                           ZOH_GAIN_BOUND, WarningRecord)
from ..control.linear import LinearFeedback, LinearSchedule
from ..model.dynamics import ArmModel
from ..numerics.jitcache import njit
from ..trajectories.base import JointTrajectory
from . import compiled
from .compiled import filtered_difference
from .metrics import Metrics, compute_metrics
from .options import (GAUGE_SIGNALS, IDEAL, LOOPS, MAX_DELAY_SAMPLES, MAX_SAMPLE_PERIOD, TESTBED, TESTBED_FRICTION,
                      VELOCITY_ESTIMATES, JointFriction, SimulationOptions, StrainGauges, check_setup,
                      filter_coefficient, positive)
from .perturbation import Perturbation

__all__ = ["MAX_SAMPLE_PERIOD", "SimulationOptions", "SimulationStats", "SimulationResult", "RunSummary",
           "velocity_estimate", "StrainGauges", "JointFriction", "FeedbackChain", "TESTBED", "TESTBED_FRICTION",
           "IDEAL", "LOOPS", "GAUGE_SIGNALS", "MAX_DELAY_SAMPLES",
           "zoh_velocity_gain_limit", "check_setup", "VELOCITY_ESTIMATES", "SIMULATION_STATUSES", "sample_loop",
           "zoh_gain_ratio", "source_ok", "sample_grid", "desired_tip", "gain_samples", "goal", "empty_metrics",
           "empty_result", "Stop", "SUCCESS", "blow_up", "integrator_failed", "run_metrics", "finish_result"]

#: how a run ends (``SimulationResult.status``, ``RunSummary.status``): reached t_f + t_after, blew up
#: (max|x| exceeded ``max_norm``; ``blowup_time``), the integrator failed (step underflow, non-finite
#: state, step limit), or nothing was simulated because the desired source is not usable
SIMULATION_STATUSES = ("success", "blow_up", "integrator_failed", "skipped")


# ---------------------------------------------------------------------------- result
@dataclass(frozen=True)
class SimulationStats:
    """Work of one simulation: samples, integrator steps, RHS evaluations, saturated samples, wall time."""

    n_samples: int
    n_steps: int
    n_rhs: int
    n_saturated: int
    seconds: float


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Time series and metrics of one closed-loop run.

    Arrays are on the output grid ``t`` (k,): ``theta``, ``dtheta``, ``theta_d``,
    ``dtheta_d``, ``u`` (applied torque, N m) have shape (k, n); ``Q``, ``dQ``
    (plant modal coordinates) (k, ne); ``tip`` and ``tip_d`` (simulated and
    desired tip deflection w_i(L_i), m) (k, n); ``work`` (k,) is the work done
    by the joint torques since t0 (J).  ``theta_meas`` and ``dtheta_meas`` (k, n)
    are what the controller fed back at each sample (noisy, quantised angles
    and the velocity signal of ``options.velocity``); for continuous control
    they equal ``theta`` and ``dtheta``.  ``status`` is one of
    :data:`SIMULATION_STATUSES`; ``message`` says why a run stopped early (for
    people) and ``blowup_time`` is when it blew up (s; None otherwise).
    """

    t: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    Q: np.ndarray
    dQ: np.ndarray
    u: np.ndarray
    theta_d: np.ndarray
    dtheta_d: np.ndarray
    tip: np.ndarray
    tip_d: np.ndarray
    work: np.ndarray
    metrics: Metrics
    status: str
    stats: SimulationStats
    t0: float
    tf: float
    theta_f: np.ndarray
    options: SimulationOptions
    perturbation: Perturbation | None = None
    plant_name: str = ""
    theta_meas: np.ndarray | None = None
    dtheta_meas: np.ndarray | None = None
    message: str = ""
    blowup_time: float | None = None

    def __repr__(self) -> str:
        m = self.metrics
        plant = f", plant={self.plant_name!r}" if self.plant_name else ""
        return (f"SimulationResult(status={self.status!r}, tf={self.tf:g}, samples={self.t.size}{plant}, "
                f"residual_peak={m.residual_peak:.4g} m, final_joint_error={m.final_joint_error:.4g} rad)")

    @property
    def ok(self) -> bool:
        """True when the run reached t_f + t_after without failure."""
        return self.status == "success"

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.theta_f.size)

    def state(self) -> np.ndarray:
        """Plant state x = (Theta, Q, Theta', Q') on the output grid, (k, 2N)."""
        return np.hstack([self.theta, self.Q, self.dtheta, self.dQ])

    def to_frame(self) -> pd.DataFrame:
        """Tidy long-format frame: columns ``t`` (s), ``variable``, ``index`` (1-based joint,
        link or mode number), ``value`` (SI).

        Variables: ``theta``, ``theta_d``, ``dtheta``, ``dtheta_d``, ``u``, ``tip``,
        ``tip_d`` (index = joint/link), ``q``, ``dq`` (index = elastic coordinate)
        and, when the controller's signals differ from the plant's, ``theta_meas``,
        ``dtheta_meas`` (index = joint).
        """
        import pandas as pd

        parts = []
        series = [("theta", self.theta), ("theta_d", self.theta_d), ("dtheta", self.dtheta),
                  ("dtheta_d", self.dtheta_d), ("u", self.u), ("tip", self.tip),
                  ("tip_d", self.tip_d), ("q", self.Q), ("dq", self.dQ)]
        for name, arr, plant in (("theta_meas", self.theta_meas, self.theta),
                                 ("dtheta_meas", self.dtheta_meas, self.dtheta)):
            if arr is not None and not np.array_equal(arr, plant):
                series.append((name, arr))
        for name, arr in series:
            k, m = arr.shape
            if m == 0 or k == 0:
                continue
            parts.append(pd.DataFrame({
                "t": np.repeat(self.t, m),
                "variable": name,
                "index": np.tile(np.arange(1, m + 1), k),
                "value": arr.reshape(-1),
            }))
        if not parts:
            return pd.DataFrame({"t": [], "variable": [], "index": [], "value": []})
        return pd.concat(parts, ignore_index=True)


@dataclass(frozen=True, eq=False)
class RunSummary:
    """One closed-loop run without its time series: how it ended and its :class:`Metrics`.

    Attributes
    ----------
    status : str
        One of :data:`SIMULATION_STATUSES` (as :attr:`SimulationResult.status`).
    message : str
        Why the run stopped early, for people ("" on success).
    blowup_time : float or None
        When the run blew up (s), else None.
    t_stop : float
        Time the run reached (t_f + t_after on success; NaN when skipped).
    metrics : Metrics
        Residual peak/RMS tip deflection per link, final joint errors, peak
        torques, validity, sampled-loop checks, work counters.
    stats : SimulationStats
        Samples, steps, RHS evaluations, saturated samples, loop time.
    perturbation : Perturbation or None
        What the plant was run with.
    plant_name : str
        Name of the (perturbed) arm.
    """

    status: str
    message: str
    blowup_time: float | None
    t_stop: float
    metrics: Metrics
    stats: SimulationStats
    perturbation: Perturbation | None = None
    plant_name: str = ""

    @property
    def ok(self) -> bool:
        """True when the run reached t_f + t_after without failure."""
        return self.status == "success"

    def as_row(self) -> dict:
        """Flat dict: ``status``, ``message``, ``blowup_time_s``, ``t_stop_s``, the metrics'
        columns (:meth:`Metrics.as_row`) and the perturbation's scalar fields (``pert_*``)."""
        row: dict[str, Any] = {"status": self.status, "message": self.message, "blowup_time_s": self.blowup_time,
                               "t_stop_s": self.t_stop}
        row.update(self.metrics.as_row())
        if self.perturbation is not None:
            for f in fields(self.perturbation):
                v = getattr(self.perturbation, f.name)
                row[f"pert_{f.name}"] = v if v is None or np.isscalar(v) else str(v)
        return row


# ---------------------------------------------------------------------------- compiled loop
@njit
def _estimate_series(theta_meas, alpha, Ts, out):
    ns, n = theta_meas.shape
    for j in range(n):
        v = 0.0
        prev = theta_meas[0, j]
        for k in range(ns):
            v = filtered_difference(theta_meas[k, j], prev, v, alpha, Ts)
            prev = theta_meas[k, j]
            out[k, j] = v


def velocity_estimate(theta_measured, sample_period: float, cutoff_hz: float | None = None) -> np.ndarray:
    """The controller's ``velocity="difference"`` estimate of a series of measured angles (k, n) -> (k, n).

    Backward difference ``d_k = (theta_k - theta_{k-1}) / Ts`` through the
    first-order low-pass ``v_k = alpha v_{k-1} + (1 - alpha) d_k``,
    ``alpha = exp(-2 pi f_c Ts)`` (None: alpha = 0, the raw difference), started
    at rest (``d_0 = 0``, ``v_{-1} = 0``); the same compiled step as the
    sample loop of :func:`simulate`.  DC gain 1: a ramp ``c t`` gives
    ``v_k = c (1 - alpha^k)`` for k >= 1.
    """
    Ts = positive("sample_period", sample_period)
    if cutoff_hz is not None:
        positive("velocity_filter_hz", cutoff_hz)
    raw = np.asarray(theta_measured, float)
    if raw.ndim not in (1, 2):
        raise ValueError(f"theta_measured must be (k,) or (k, n), got shape {raw.shape}")
    th = np.array(raw.reshape(raw.shape[0], -1), dtype=float, order="C")
    out = np.empty_like(th)
    if th.shape[0]:
        _estimate_series(th, filter_coefficient(Ts, cutoff_hz), Ts, out)
    return out.reshape(raw.shape)


@dataclass(frozen=True, eq=False)
class FeedbackChain:
    """The arrays the compiled sample loop takes beyond Eq. (13)'s: the computation delay (samples), the gauge
    rows G (n_s, N) on q, the desired gauge signals s_d (k, n_s), their noise (k, n_s) and bias (n_s,), the
    linear laws stacked (A (m, nz, nz), B (m, nz, ny), C (m, n, nz), D (m, n, ny)), Z0 (nz, ny) and the law in
    force at each sample ``seg`` (k,) (:class:`~flexopt.control.linear.LinearFeedback`, ``LinearSchedule``)."""

    delay: int
    G: np.ndarray
    s_d: np.ndarray
    noise: np.ndarray
    bias: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Z0: np.ndarray
    seg: np.ndarray

    @classmethod
    def none(cls, n: int, N: int, n_samples: int) -> "FeedbackChain":
        """No delay, no gauges, no linear part: the loop of Eq. (13) alone."""
        z = np.zeros((1, 0, n))
        return cls(0, np.zeros((0, N)), np.zeros((n_samples, 0)), np.zeros((n_samples, 0)), np.zeros(0),
                   np.zeros((1, 0, 0)), z, np.zeros((1, n, 0)), np.zeros((1, n, n)), np.zeros((0, n)),
                   np.zeros(n_samples, dtype=np.int64))

    @classmethod
    def of(cls, linear: LinearFeedback | LinearSchedule, t: np.ndarray, delay: int, n_s: int,
           N: int) -> "FeedbackChain":
        """The chain of a linear law on the sample times ``t``, without gauge readings yet (:meth:`reading`):
        the law's matrices stacked once per plan, not per run."""
        laws = linear.laws if isinstance(linear, LinearSchedule) else (linear,)
        seg = (np.asarray(linear.index(t), dtype=np.int64) if isinstance(linear, LinearSchedule)
               else np.zeros(t.size, dtype=np.int64))
        A, B, C, D = (np.ascontiguousarray(np.stack([getattr(lw, k) for lw in laws])) for k in ("A", "B", "C", "D"))
        return cls(int(delay), np.zeros((n_s, N)), np.zeros((t.size, n_s)), np.zeros((t.size, n_s)), np.zeros(n_s),
                   A, B, C, D, np.ascontiguousarray(laws[0].Z0), seg)

    def reading(self, G, s_d, noise, bias) -> "FeedbackChain":
        """The same chain with one plant's gauge rows, the desired signals, the noise draw and the bias."""
        return replace(self, G=np.ascontiguousarray(G, dtype=float), s_d=np.ascontiguousarray(s_d, dtype=float),
                       noise=np.ascontiguousarray(noise, dtype=float), bias=np.ascontiguousarray(bias, dtype=float))

    def args(self) -> tuple:
        """The loop's trailing arguments, in order."""
        return (self.delay, self.G, self.s_d, self.noise, self.bias, self.A, self.B, self.C, self.D, self.Z0,
                self.seg)


_WARM: set[str] = set()


def sample_loop(model: ArmModel):
    """The compiled sample loop for the model's structure (:func:`flexopt.simulation.compiled.zoh_loop`,
    compiled once and cached on disk), loaded on a one-sample problem first so that run timings exclude it.

    Per sample k: measure (angles with noise and encoder rounding; velocity
    exact or the filtered difference, plus velocity noise), form u_k of
    Eq. (13), saturate, hold it over [t_k, t_{k+1}] (DOP853,
    :func:`~flexopt.numerics.ode.dop853_hold_many` on one plant: one
    12-evaluation step per sample at 2 ms on the Table-1 arm; no allocation
    inside the loop).  It is :func:`~flexopt.simulation.compiled.zoh_block`,
    the lockstep loop of :func:`batch_loop`'s blocks, on one plant.
    """
    mod = model.specialised(compiled)
    if mod.__name__ not in _WARM:
        n, N = model.n, model.N
        one = np.zeros((1, n))
        mod.zoh_loop(0.0, 1.0, np.zeros(2 * N), one, one, one, one, one, one, one, np.full(n, np.inf),
                     np.zeros(n), False, 0.0, model.params, model.K, model.D, 1e-8, 1e-10, 1e4,
                     *FeedbackChain.none(n, N, 1).args())
        _WARM.add(mod.__name__)
    return mod.zoh_loop


# ---------------------------------------------------------------------------- helpers
def zoh_velocity_gain_limit(plant: ArmModel, sample_period: float, theta) -> np.ndarray:
    """Largest joint velocity gains (n,) a zero-order-hold loop of period Ts tolerates at Theta (N m s/rad).

    At high frequency joint j behaves as a single inertia J_j = 1 / (M^-1)_jj
    (the joint inertia with every other coordinate free, at Q = 0): sampled
    velocity feedback on it, v_{k+1} = (1 - Kd Ts / J_j) v_k, is stable only
    for ``Kd < 2 J_j / Ts``.  With the Table-1 arm J_2 is about 4.5e-4 kg m^2
    (the hub plus what the clamped modes leave), so at the testbed's 5 ms the
    bound on Kd_2 is about 0.18 N m s/rad.  A necessary condition (decoupled,
    rigid-body high-frequency limit), not a sufficient one.
    """
    Ts = float(sample_period)
    if not (np.isfinite(Ts) and Ts > 0):
        raise ValueError(f"sample_period must be > 0, got {sample_period!r}")
    q = np.concatenate([np.asarray(theta, float).reshape(plant.n), np.zeros(plant.ne)])
    Minv = np.linalg.inv(plant.mass_matrix(q))
    return 2.0 / (np.diag(Minv)[:plant.n] * Ts)


def zoh_gain_ratio(plant: ArmModel, Ts: float | None, Kd: np.ndarray, thetas) -> float | None:
    """max_j max_t Kd_j(t) / (2 J_j / Ts) over the given joint configurations (None: continuous)."""
    if Ts is None:
        return None
    lim = np.min([zoh_velocity_gain_limit(plant, Ts, th) for th in thetas], axis=0)
    return float(np.max(np.max(np.abs(Kd), axis=0) / lim))


def source_ok(source) -> tuple[bool, str]:
    """(usable, why not): a source with a false ``ok`` is skipped, with its status and message."""
    ok = getattr(source, "ok", True)
    if ok:
        return True, ""
    status = getattr(source, "status", "failed")
    msg = getattr(source, "message", "")
    return False, f"skipped: desired source status {status!r}" + (f" ({msg})" if msg else "")


def sample_grid(t0: float, t_end: float, Ts: float) -> np.ndarray:
    """The controller grid t0, t0 + Ts, ... up to the first sample at or after t_end (at least one sample)."""
    ns = int(math.ceil((t_end - t0) / Ts - 1e-9)) + 1
    return t0 + Ts * np.arange(max(ns, 1))


def desired_tip(source, plant: ArmModel, Q_d: np.ndarray) -> np.ndarray:
    """Desired tip deflection (k, n) of Q_d with the planning model's modes (``source.model``, else the plant's)."""
    model = getattr(source, "model", None)
    model = model if isinstance(model, ArmModel) else plant
    if Q_d.shape[1] != model.ne:
        raise ValueError(f"desired elastic coordinates have {Q_d.shape[1]} entries, "
                         f"the planning model has {model.ne}")
    return model.tip_deflection(Q_d)


def gain_samples(gain, t: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(Kp, Kd), each (len(t), n), of ``gain.sample(t)`` as fresh writable C arrays."""
    gs = gain.sample(t)
    # fresh writable C arrays: one compiled signature whatever the gain object returns
    Kp = np.array(np.broadcast_to(np.asarray(gs.Kp, float), (t.size, n)), dtype=float, order="C")
    Kd = np.array(np.broadcast_to(np.asarray(gs.Kd, float), (t.size, n)), dtype=float, order="C")
    return Kp, Kd


def goal(source, ok: bool, n: int | None = None) -> np.ndarray:
    """Theta_f of a desired source: its trajectory's end, else desired(tf); NaN (n,) for a failed source."""
    tf = float(source.tf)
    traj = getattr(source, "trajectory", None)
    if isinstance(traj, JointTrajectory):
        return np.asarray(traj(tf), float).reshape(-1)
    if ok:
        return np.asarray(source.desired(np.array([tf])).theta, float).reshape(-1)
    return np.full(n, np.nan) if n is not None else np.zeros(0)


def empty_metrics(plant, options, why, theta_f, tf, e2) -> Metrics:
    """The metrics of a run that was not simulated (no samples; a ``SOURCE_FAILED`` warning saying why)."""
    n = plant.n
    z = np.zeros((0, n))
    return compute_metrics(np.zeros(0), z, z, z, z, theta_f, [l.length for l in plant.arm.links], tf=tf,
                           t_after=options.t_after, e2=e2, threshold=options.validity_threshold, ok=False,
                           extra_warnings=(WarningRecord(SOURCE_FAILED, text=why),))


def empty_result(plant, options, perturbation, why, theta_f, t0, tf, e2) -> SimulationResult:
    """The "skipped" result of a run that was not simulated: empty series, :func:`empty_metrics`."""
    n, ne = plant.n, plant.ne
    z = lambda m: np.zeros((0, m))  # noqa: E731
    metrics = empty_metrics(plant, options, why, theta_f, tf, e2)
    return SimulationResult(z(n)[:, 0], z(n), z(n), z(ne), z(ne), z(n), z(n), z(n), z(n), z(n),
                            np.zeros(0), metrics, "skipped", SimulationStats(0, 0, 0, 0, 0.0), t0, tf,
                            theta_f, options, perturbation, plant.arm.name, z(n), z(n), message=why)


# ---------------------------------------------------------------------------- how a run ends
class Stop(NamedTuple):
    """How a run ended: a status of SIMULATION_STATUSES, its message, the blow-up time, its warning."""

    status: str
    message: str = ""
    blowup_time: float | None = None
    warning: WarningRecord | None = None


SUCCESS = Stop("success")


def blow_up(t_blow: float, max_norm: float) -> Stop:
    """The end of a run whose state left max|x| <= ``max_norm`` at ``t_blow``."""
    msg = f"blow-up at t = {t_blow:.4g} s (max|x| > {max_norm:g})"
    return Stop("blow_up", msg, t_blow, WarningRecord(BLOW_UP, t_blow, max_norm, msg))


def integrator_failed(msg: str, t_stop: float | None) -> Stop:
    """The end of a run whose integrator failed (at ``t_stop`` when known)."""
    return Stop("integrator_failed", msg, None, WarningRecord(INTEGRATOR_FAILED, t_stop, None, msg))


def run_metrics(plant, options, t, theta, U, tip, tip_d, theta_f, tf, e2, peak_ratio_desired, stop: Stop,
                 stats, zoh_ratio=None, rho=None) -> Metrics:
    """Metrics of one run from its samples (every sample, whatever the output decimation)."""
    metrics = compute_metrics(
        t, theta, U, tip, tip_d, theta_f, [l.length for l in plant.arm.links], tf=tf,
        t_after=options.t_after, e2=e2, peak_ratio_desired=peak_ratio_desired,
        threshold=options.validity_threshold, ok=stop.status == "success", n_steps=stats.n_steps,
        n_rhs=stats.n_rhs, seconds=stats.seconds,
        extra_warnings=() if stop.warning is None else (stop.warning,),
        tip_rest=plant.tip_deflection(plant.static_equilibrium(theta_f)) if plant.gravity_on else None)
    if stats.n_saturated:
        metrics = _with_warning(metrics, WarningRecord(TORQUE_SATURATED, stats.n_saturated, None,
                                                       f"torque saturated at {stats.n_saturated} joint samples"))
    return _stability_warnings(metrics, options, zoh_ratio, rho)


def finish_result(plant, options, perturbation, t, Y, U, theta_d, dtheta_d, tip_d, work, stop: Stop,
            stats, t0, tf, theta_f, decim, e2, peak_ratio_desired, zoh_ratio=None, rho=None,
            theta_meas=None, dtheta_meas=None) -> SimulationResult:
    """The result of a run from its samples: tip deflections, :func:`run_metrics`, the series decimated by ``decim``."""
    n, N = plant.n, plant.N
    theta, Q = Y[:, :n], Y[:, n:N]
    dtheta, dQ = Y[:, N:N + n], Y[:, N + n:]
    tip = plant.tip_deflection(Q)
    metrics = run_metrics(plant, options, t, theta, U, tip, tip_d, theta_f, tf, e2, peak_ratio_desired,
                           stop, stats, zoh_ratio, rho)
    sl = slice(None, None, decim)
    theta_meas = theta if theta_meas is None else theta_meas
    dtheta_meas = dtheta if dtheta_meas is None else dtheta_meas
    return SimulationResult(
        t=t[sl], theta=theta[sl], dtheta=dtheta[sl], Q=Q[sl], dQ=dQ[sl], u=U[sl], theta_d=theta_d[sl],
        dtheta_d=dtheta_d[sl], tip=tip[sl], tip_d=tip_d[sl], work=work[sl], metrics=metrics, status=stop.status,
        stats=stats, t0=t0, tf=tf, theta_f=theta_f, options=options, perturbation=perturbation,
        plant_name=plant.arm.name, theta_meas=theta_meas[sl], dtheta_meas=dtheta_meas[sl], message=stop.message,
        blowup_time=stop.blowup_time)


def _with_warning(m: Metrics, record: WarningRecord) -> Metrics:
    return replace(m, warnings=m.warnings + (record,))


def _stability_warnings(metrics: Metrics, options: SimulationOptions, zoh_ratio, rho) -> Metrics:
    """Record the sampled-loop checks; warn when the linearised sampled loop is unstable (rho >= 1)."""
    if zoh_ratio is None and rho is None:
        return metrics
    metrics = replace(metrics, zoh_gain_ratio=zoh_ratio, sampled_spectral_radius=rho)
    Ts = options.sample_period
    hint = (f"; the velocity gain is {zoh_ratio:.3g} x the bound 2 J/Ts" if zoh_ratio is not None
            and zoh_ratio >= 1.0 else "")
    if rho is not None and rho >= 1.0:
        return _with_warning(metrics, WarningRecord(
            SAMPLED_LOOP_UNSTABLE, rho, 1.0, f"the sampled closed loop (Ts = {Ts:g} s, velocity {options.velocity!r}) "
            f"is unstable at the linearisation: spectral radius {rho:.6g} >= 1{hint}; "
            "shorten sample_period or lower the gains"))
    if rho is None and zoh_ratio is not None and zoh_ratio >= 1.0:
        return _with_warning(metrics, WarningRecord(
            ZOH_GAIN_BOUND, zoh_ratio, 1.0, f"velocity gain is {zoh_ratio:.3g} x the zero-order-hold stability "
            f"bound 2 J/Ts (Ts = {Ts:g} s): the sampled loop is expected to be unstable; shorten sample_period"))
    return metrics
