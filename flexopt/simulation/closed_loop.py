"""Closed-loop simulation of the plant under Eq. (13), u = u_ff + K(t) e (paper Sec. 4.2).

The controller is digital with a zero-order hold.  At each sample instant t_k
it measures the joint angles (plus optional uniform noise, optionally
rounded to the encoder resolution) and a joint velocity (the exact plant
velocity, or the testbed's filtered backward difference of the measured
angles, Sec. 4.1), computes

    u_k = u_ff(t_k) + Kp(t_k) (theta_d(t_k) - theta_k) + Kd(t_k) (theta_d'(t_k) - v_k),

optionally saturates it, and holds it while the plant ``M q'' + h + D q' + K q = W u``
(Eq. 2) is integrated over [t_k, t_{k+1}] with the compiled DOP853
(:func:`flexopt.numerics.ode.dop853_hold`).  The whole sample loop runs in
numba (:mod:`flexopt.simulation.compiled`, compiled once and cached on disk).  With
``sample_period=None`` the control is continuous in time and the
plant is integrated by :func:`scipy.integrate.solve_ivp` with a Python
callback (slow; for checks).

Sampling period. The testbed sampled at 5 ms, but in this model the paper's
constant gains (Kp = 13, 10; Kd = 0.2, 0.2) are unstable at 5 ms with ANY of
the velocity signals offered here: at high frequency joint 2 is a small
inertia J_2 = 1/(M^-1)_22 ~ 4.5e-4 kg m^2 (Table 1's hub plus what two
clamped modes leave), sampled PD on it needs Kp Ts / 2 < Kd < 2 J_2 / Ts
(0.025 < Kd_2 < 0.18 at 5 ms for a pure inertia; 0.03-0.155 in the full
model), and a low-pass filtered difference only adds lag (spectral radius
1.12-1.34 at 5 ms for cutoffs 1 Hz-inf, against 1.56 with the exact
velocity, and no Kd_2 at all works with Kp_2 = 10; see
:mod:`~flexopt.simulation.stability`). The default is therefore
``sample_period = 2 ms`` with the exact velocity: the largest period (0.5 ms
grid) at which the paper's gains keep a factor >= 2 of gain margin in both
Kp and Kd on the nominal and the paper-disturbed plant along the motion (the
loop stays stable up to 4 ms, with 3 % of Kd margin there). The testbed-like
estimate (``velocity="difference"``) is stable with the paper's gains for
cutoffs >= 20 Hz at 1 ms and >= 50 Hz (or no filter) at 2 ms, and with no
cutoff from 3 ms on. Each run records the spectral radius of its linearised
sampled loop (``Metrics.sampled_spectral_radius``) and warns when it is >=
1.

Like the paper, the plant starts from REST at Theta_d(t0) (Q = 0, zero
velocities; under gravity Q at its own static equilibrium Q_eq(Theta)),
plus the perturbation's initial errors, while the desired elastic
trajectory starts at Q_d(t0) != Q_eq: the joint feedback has to absorb that
initial elastic error.  Under gravity the residual vibration is measured
from the plant's static sag at Theta_f.

Desired sources: anything with ``t0``, ``tf`` and ``desired(t) -> DesiredMotion``
(the control layer's :class:`~flexopt.control.recursion.RecursionResult`, or
the rigid sources of :mod:`flexopt.simulation.baselines`).  Optional
attributes used when present: ``ok``/``status``/``message`` (a failed plan is
reported, not simulated), ``e2``, ``peak_deflection_ratio``, ``model`` (the
planning model, for the desired tip deflection in metres).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields, replace
from typing import Literal, NamedTuple

import numpy as np
import pandas as pd

from ..diagnostics import (BLOW_UP, INTEGRATOR_FAILED, SAMPLED_LOOP_UNSTABLE, SOURCE_FAILED, TORQUE_SATURATED,
                           ZOH_GAIN_BOUND, OptionError, WarningRecord)
from ..model.dynamics import ArmModel
from ..numerics.jitcache import njit
from ..numerics.ode import STATUS_NAMES
from ..trajectories.base import JointTrajectory, eval_ppoly
from . import compiled
from .compiled import filtered_difference
from .metrics import VALIDITY_THRESHOLD, Metrics, compute_metrics
from .perturbation import Perturbation
from .stability import filter_coefficient

__all__ = ["MAX_SAMPLE_PERIOD", "SimulationOptions", "SimulationStats", "SimulationResult", "RunSummary", "simulate",
           "velocity_estimate", "zoh_velocity_gain_limit", "check_setup", "VELOCITY_ESTIMATES",
           "SIMULATION_STATUSES"]

#: the joint-velocity signals the sampled controller can feed back (``SimulationOptions.velocity``)
VELOCITY_ESTIMATES = ("exact", "difference")

#: how a run ends (``SimulationResult.status``, ``RunSummary.status``): reached t_f + t_after, blew up
#: (max|x| exceeded ``max_norm``; ``blowup_time``), the integrator failed (step underflow, non-finite
#: state, step limit), or nothing was simulated because the desired source is not usable
SIMULATION_STATUSES = ("success", "blow_up", "integrator_failed", "skipped")


# ---------------------------------------------------------------------------- options
MAX_SAMPLE_PERIOD = 1.0
"""The longest controller period (s) a simulation accepts: the one declaration of the rule."""


def _positive(name: str, v, allow_none: bool = False):
    if v is None and allow_none:
        return None
    v = float(v)
    if not (np.isfinite(v) and v > 0):
        raise OptionError(name, f"SimulationOptions.{name} must be a finite number > 0, got {v!r}")
    return v


@dataclass(frozen=True)
class SimulationOptions:
    """Options of :func:`simulate` (validated on construction).

    Parameters
    ----------
    sample_period : float or None
        Controller sampling period Ts (s), zero-order hold; default 2 ms, the
        largest period at which the paper's constant gains keep a gain margin
        of 2 in this model (the testbed's 5 ms is unstable with them: see the
        module docstring).  None: continuous-time control (scipy solve_ivp).
    t_after : float
        Length (s, >= 0) of the residual window simulated after t_f.
    rtol, atol : float
        Plant integration tolerances.
    output_period : float or None
        Spacing (s) of the stored time series; None: the sample period (or
        5 ms for continuous control).  With a sampled controller it must be
        an integer multiple of the sample period.  Metrics are always
        computed from every sample, whatever the output period.
    validity_threshold : float
        Largest tip deflection / link length for which the small-deflection
        model is trusted (0.10 = 10 %).
    u_limit : float, sequence of float or None
        Symmetric torque saturation |u_i| <= u_limit_i (N m); None: none.
    max_norm : float
        The run stops with status "blow_up" when max|x| exceeds this.
    velocity : {"exact", "difference"}
        Joint velocity fed back by the sampled controller.  "exact": the plant's
        theta' (plus ``noise_dtheta``).  "difference": the testbed's estimate
        (Sec. 4.1, "basic numerical differentiation and filtering"), the
        backward difference ``(theta_k - theta_{k-1}) / Ts`` of the MEASURED
        (noisy, quantised) angles, through the first-order low-pass
        ``v_k = alpha v_{k-1} + (1 - alpha) d_k``, ``alpha = exp(-2 pi f_c Ts)``
        (exact discretisation of ``1 / (1 + s / (2 pi f_c))`` for a held
        input; DC gain 1), started at rest; ``noise_dtheta`` is added to the
        estimate.  Continuous control (``sample_period=None``) needs "exact".
    velocity_filter_hz : float or None
        Cutoff f_c (Hz, > 0) of that filter; None: the raw difference.  Only
        with ``velocity="difference"``.
    encoder_counts : int, sequence of int or None
        Encoder counts per revolution (one for all joints, or one per joint):
        measured angles are rounded to multiples of ``2 pi / counts`` after the
        angle noise is added.  The testbed's: (14400, 2000).  None: no
        quantisation.  Needs a sampled controller.
    """

    sample_period: float | None = 0.002
    t_after: float = 2.0
    rtol: float = 1e-8
    atol: float = 1e-10
    output_period: float | None = None
    validity_threshold: float = VALIDITY_THRESHOLD
    u_limit: float | tuple[float, ...] | None = None
    max_norm: float = 1e4
    velocity: Literal["exact", "difference"] = "exact"
    velocity_filter_hz: float | None = None
    encoder_counts: int | tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "sample_period", _positive("sample_period", self.sample_period, True))
        if self.sample_period is not None and self.sample_period > MAX_SAMPLE_PERIOD:
            raise OptionError("sample_period", f"sample_period must be at most {MAX_SAMPLE_PERIOD:g} s",
                              f"a period in (0, {MAX_SAMPLE_PERIOD:g}] s, or continuous control")
        t_after = float(self.t_after)
        if not (np.isfinite(t_after) and t_after >= 0):
            raise OptionError("t_after", f"SimulationOptions.t_after must be a finite number >= 0, "
                              f"got {self.t_after!r}")
        object.__setattr__(self, "t_after", t_after)
        for name in ("rtol", "atol", "validity_threshold", "max_norm"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        out = _positive("output_period", self.output_period, True)
        if out is not None and self.sample_period is not None:
            r = out / self.sample_period
            if abs(r - round(r)) > 1e-9 * max(1.0, r) or round(r) < 1:
                raise OptionError("output_period", f"SimulationOptions.output_period ({out!r}) must be an integer "
                                  f"multiple of sample_period ({self.sample_period!r})")
        object.__setattr__(self, "output_period", out)
        if self.u_limit is not None:
            lim = np.atleast_1d(np.asarray(self.u_limit, float))
            if lim.ndim != 1 or not np.all(np.isfinite(lim) & (lim > 0)):
                raise OptionError("u_limit", f"SimulationOptions.u_limit must be positive finite torque(s) or None, "
                                  f"got {self.u_limit!r}")
            object.__setattr__(self, "u_limit", float(lim[0]) if np.ndim(self.u_limit) == 0
                               else tuple(float(v) for v in lim))
        self._validate_velocity()

    def _validate_velocity(self) -> None:
        if self.velocity not in VELOCITY_ESTIMATES:
            raise OptionError("velocity", f"SimulationOptions.velocity must be one of {VELOCITY_ESTIMATES}, "
                              f"got {self.velocity!r}")
        if self.velocity_filter_hz is not None:
            if self.velocity != "difference":
                raise OptionError("velocity_filter_hz", "SimulationOptions.velocity_filter_hz filters the difference "
                                  "estimate: set velocity='difference' (or velocity_filter_hz=None)")
            object.__setattr__(self, "velocity_filter_hz", _positive("velocity_filter_hz", self.velocity_filter_hz))
        if self.sample_period is None and self.velocity != "exact":
            raise OptionError("velocity", "SimulationOptions.velocity='difference' needs a sampled controller: "
                              "set sample_period (continuous control feeds back the exact velocity)")
        if self.encoder_counts is not None:
            if self.sample_period is None:
                raise OptionError("encoder_counts", "SimulationOptions.encoder_counts needs a sampled controller: "
                                  "set sample_period")
            raw = np.atleast_1d(np.asarray(self.encoder_counts))
            if raw.ndim != 1 or raw.size < 1 or raw.dtype.kind not in "iu" or np.any(raw < 1):
                raise OptionError("encoder_counts", f"SimulationOptions.encoder_counts must be positive integer(s) "
                                  f"(counts per revolution) or None, got {self.encoder_counts!r}")
            object.__setattr__(self, "encoder_counts", int(raw[0]) if np.ndim(self.encoder_counts) == 0
                               else tuple(int(v) for v in raw))

    @property
    def effective_output_period(self) -> float:
        """The output spacing actually used (s)."""
        if self.output_period is not None:
            return self.output_period
        return self.sample_period if self.sample_period is not None else 0.005

    @property
    def filter_coefficient(self) -> float:
        """alpha = exp(-2 pi f_c Ts) of the velocity filter (0: raw difference or exact velocity)."""
        if self.velocity != "difference" or self.velocity_filter_hz is None:
            return 0.0
        return filter_coefficient(self.sample_period, self.velocity_filter_hz)

    def quantisation_steps(self, n: int) -> np.ndarray:
        """Encoder resolution 2 pi / counts (rad) per joint, (n,); 0 where angles are not quantised."""
        if self.encoder_counts is None:
            return np.zeros(n)
        c = np.atleast_1d(np.asarray(self.encoder_counts, float))
        if c.size == 1:
            c = np.full(n, c[0])
        if c.size != n:
            raise OptionError("encoder_counts", f"SimulationOptions.encoder_counts has {c.size} entries, the arm has "
                              f"{n} joints", f"one value or {n} values")
        return 2.0 * np.pi / c

    def torque_limits(self, n: int) -> np.ndarray:
        """Saturation levels (n,), +inf where unlimited."""
        if self.u_limit is None:
            return np.full(n, np.inf)
        lim = np.atleast_1d(np.asarray(self.u_limit, float))
        if lim.size == 1:
            return np.full(n, float(lim[0]))
        if lim.size != n:
            raise OptionError("u_limit", f"SimulationOptions.u_limit has {lim.size} entries, the arm has {n} joints",
                              f"one value or {n} values")
        return lim.copy()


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
        row = {"status": self.status, "message": self.message, "blowup_time_s": self.blowup_time,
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
    Ts = _positive("sample_period", sample_period)
    if cutoff_hz is not None:
        _positive("velocity_filter_hz", cutoff_hz)
    raw = np.asarray(theta_measured, float)
    if raw.ndim not in (1, 2):
        raise ValueError(f"theta_measured must be (k,) or (k, n), got shape {raw.shape}")
    th = np.array(raw.reshape(raw.shape[0], -1), dtype=float, order="C")
    out = np.empty_like(th)
    if th.shape[0]:
        _estimate_series(th, filter_coefficient(Ts, cutoff_hz), Ts, out)
    return out.reshape(raw.shape)


_WARM: set[str] = set()


def _zoh_loop(model: ArmModel):
    """The compiled sample loop for the model's structure (:func:`flexopt.simulation.compiled.zoh_loop`,
    compiled once and cached on disk), loaded on a one-sample problem first so that run timings exclude it.

    Per sample k: measure (angles with noise and encoder rounding; velocity
    exact or the filtered difference, plus velocity noise), form u_k of
    Eq. (13), saturate, hold it over [t_k, t_{k+1}] (DOP853,
    :func:`~flexopt.numerics.ode.dop853_hold`: one 12-evaluation step per
    sample at 2 ms on the Table-1 arm; no allocation inside the loop).
    """
    mod = model.specialised(compiled)
    if mod.__name__ not in _WARM:
        n, N = model.n, model.N
        one = np.zeros((1, n))
        mod.zoh_loop(0.0, 1.0, np.zeros(2 * N), one, one, one, one, one, one, one, np.full(n, np.inf),
                     np.zeros(n), False, 0.0, model.params, model.K, model.D, 1e-8, 1e-10, 1e4)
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


def _zoh_gain_ratio(plant: ArmModel, Ts: float | None, Kd: np.ndarray, thetas) -> float | None:
    """max_j max_t Kd_j(t) / (2 J_j / Ts) over the given joint configurations (None: continuous)."""
    if Ts is None:
        return None
    lim = np.min([zoh_velocity_gain_limit(plant, Ts, th) for th in thetas], axis=0)
    return float(np.max(np.max(np.abs(Kd), axis=0) / lim))


def _source_ok(source) -> tuple[bool, str]:
    ok = getattr(source, "ok", True)
    if ok:
        return True, ""
    status = getattr(source, "status", "failed")
    msg = getattr(source, "message", "")
    return False, f"skipped: desired source status {status!r}" + (f" ({msg})" if msg else "")


def _sample_grid(t0: float, t_end: float, Ts: float) -> np.ndarray:
    ns = int(math.ceil((t_end - t0) / Ts - 1e-9)) + 1
    return t0 + Ts * np.arange(max(ns, 1))


def _desired_tip(source, plant: ArmModel, Q_d: np.ndarray) -> np.ndarray:
    model = getattr(source, "model", None)
    model = model if isinstance(model, ArmModel) else plant
    if Q_d.shape[1] != model.ne:
        raise ValueError(f"desired elastic coordinates have {Q_d.shape[1]} entries, "
                         f"the planning model has {model.ne}")
    return model.tip_deflection(Q_d)


def _gain_samples(gain, t: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    gs = gain.sample(t)
    # fresh writable C arrays: one compiled signature whatever the gain object returns
    Kp = np.array(np.broadcast_to(np.asarray(gs.Kp, float), (t.size, n)), dtype=float, order="C")
    Kd = np.array(np.broadcast_to(np.asarray(gs.Kd, float), (t.size, n)), dtype=float, order="C")
    return Kp, Kd


def _goal(source, ok: bool, n: int | None = None) -> np.ndarray:
    """Theta_f of a desired source: its trajectory's end, else desired(tf); NaN (n,) for a failed source."""
    tf = float(source.tf)
    traj = getattr(source, "trajectory", None)
    if isinstance(traj, JointTrajectory):
        return np.asarray(traj(tf), float).reshape(-1)
    if ok:
        return np.asarray(source.desired(np.array([tf])).theta, float).reshape(-1)
    return np.full(n, np.nan) if n is not None else np.zeros(0)


def _empty_metrics(plant, options, why, theta_f, tf, e2) -> Metrics:
    n = plant.n
    z = np.zeros((0, n))
    return compute_metrics(np.zeros(0), z, z, z, z, theta_f, [l.length for l in plant.arm.links], tf=tf,
                           t_after=options.t_after, e2=e2, threshold=options.validity_threshold, ok=False,
                           extra_warnings=(WarningRecord(SOURCE_FAILED, text=why),))


def _empty_result(plant, options, perturbation, why, theta_f, t0, tf, e2) -> SimulationResult:
    n, ne = plant.n, plant.ne
    z = lambda m: np.zeros((0, m))  # noqa: E731
    metrics = _empty_metrics(plant, options, why, theta_f, tf, e2)
    return SimulationResult(z(n)[:, 0], z(n), z(n), z(ne), z(ne), z(n), z(n), z(n), z(n), z(n),
                            np.zeros(0), metrics, "skipped", SimulationStats(0, 0, 0, 0, 0.0), t0, tf,
                            theta_f, options, perturbation, plant.arm.name, z(n), z(n), message=why)


# ---------------------------------------------------------------------------- public API
def simulate(plant: ArmModel, desired_source, gain, options: SimulationOptions = SimulationOptions(),
             perturbation: Perturbation | None = None) -> SimulationResult:
    """Simulate the plant under Eq. (13), u = u_ff + K(t) e, from rest at Theta_d(t0) to t_f + t_after.

    With a sampled controller this is
    ``ClosedLoop(desired_source, gain, options).simulate(plant, perturbation)``
    (:class:`~flexopt.simulation.prepared.ClosedLoop`), with the preparation
    (desired motion and gains sampled on the controller grid) memoised per
    (source, gain, options): a plan run on several plants is sampled once.

    Parameters
    ----------
    plant : ArmModel
        The simulated arm.  The perturbation's parameter errors (tip mass, EI,
        damping) are applied to it here, so pass the NOMINAL plant together
        with e.g. ``Perturbation.paper()``.
    desired_source
        ``desired(t) -> DesiredMotion`` (theta, dtheta, u_ff on a time grid),
        plus ``t0``, ``tf``: a RecursionResult or a baseline source.
    gain
        ``sample(t_grid)`` giving ``Kp``, ``Kd`` (len, n): ConstantGain or ScheduledGain.
    options : SimulationOptions
    perturbation : Perturbation or None
        Parameter errors, initial-state errors and measurement noise.

    Returns
    -------
    SimulationResult
        Never raises on integrator failure or blow-up: see ``status``.
    """
    if not isinstance(options, SimulationOptions):
        raise TypeError(f"options must be SimulationOptions, got {type(options).__name__}")
    if options.sample_period is not None:
        from .prepared import prepared_loop  # the prepared loop builds on this module

        return prepared_loop(desired_source, gain, options).simulate(plant, perturbation)
    pert = perturbation if perturbation is not None else Perturbation()
    plant_p = pert.plant(plant)
    t0, tf = float(desired_source.t0), float(desired_source.tf)
    ok, why = _source_ok(desired_source)
    theta_f = _goal(desired_source, ok, plant.n)
    if theta_f.size != plant.n:
        raise ValueError(f"desired motion has {theta_f.size} joints, the plant has {plant.n}")
    if not ok:
        return _empty_result(plant_p, options, perturbation, why, theta_f, t0, tf,
                             getattr(desired_source, "e2", None))
    check_setup(options, pert)
    err = pert.initial_error(plant_p)
    return _simulate_continuous(plant_p, desired_source, gain, options, perturbation, err, t0, tf, theta_f)


class _Stop(NamedTuple):
    """How a run ended: a status of SIMULATION_STATUSES, its message, the blow-up time, its warning."""

    status: str
    message: str = ""
    blowup_time: float | None = None
    warning: WarningRecord | None = None


_SUCCESS = _Stop("success")


def check_setup(options: SimulationOptions, perturbation: Perturbation | None) -> None:
    """Raise :class:`~flexopt.diagnostics.OptionError` when the perturbation needs what the options lack
    (measurement noise needs a sampled controller)."""
    if options.sample_period is None and perturbation is not None and perturbation.has_noise:
        raise OptionError("sample_period", "measurement noise needs a sampled controller: set "
                          "SimulationOptions.sample_period", "a positive number of seconds")


def _blow_up(t_blow: float, max_norm: float) -> _Stop:
    msg = f"blow-up at t = {t_blow:.4g} s (max|x| > {max_norm:g})"
    return _Stop("blow_up", msg, t_blow, WarningRecord(BLOW_UP, t_blow, max_norm, msg))


def _integrator_failed(msg: str, t_stop: float | None) -> _Stop:
    return _Stop("integrator_failed", msg, None, WarningRecord(INTEGRATOR_FAILED, t_stop, None, msg))


def _run_metrics(plant, options, t, theta, U, tip, tip_d, theta_f, tf, e2, peak_ratio_desired, stop: _Stop,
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


def _finish(plant, options, perturbation, t, Y, U, theta_d, dtheta_d, tip_d, work, stop: _Stop,
            stats, t0, tf, theta_f, decim, e2, peak_ratio_desired, zoh_ratio=None, rho=None,
            theta_meas=None, dtheta_meas=None) -> SimulationResult:
    n, N = plant.n, plant.N
    theta, Q = Y[:, :n], Y[:, n:N]
    dtheta, dQ = Y[:, N:N + n], Y[:, N + n:]
    tip = plant.tip_deflection(Q)
    metrics = _run_metrics(plant, options, t, theta, U, tip, tip_d, theta_f, tf, e2, peak_ratio_desired,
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


def _pointwise_reference(source, n: int):
    """t -> (theta_d, theta_d', u_ff) at one time; compiled fast path for sources with ``feedforward_at``."""
    traj = getattr(source, "trajectory", None)
    if hasattr(source, "feedforward_at") and isinstance(traj, JointTrajectory):
        x, c = traj.breakpoints, traj.coefficients

        def reference(t):
            th, dth, ddth = np.empty(n), np.empty(n), np.empty(n)
            eval_ppoly(x, c, float(t), th, dth, ddth)
            return th, dth, np.asarray(source.feedforward_at(float(t)), float)
        return reference

    def reference(t):
        d = source.desired(np.array([t]))
        return (np.asarray(d.theta, float).reshape(-1), np.asarray(d.dtheta, float).reshape(-1),
                np.asarray(d.u_ff, float).reshape(-1))
    return reference


def _simulate_continuous(plant, source, gain, options, perturbation, err, t0, tf, theta_f):
    from scipy.integrate import solve_ivp

    n, N = plant.n, plant.N
    lim = options.torque_limits(n)
    t_end = tf + options.t_after
    t_out = _sample_grid(t0, t_end, options.effective_output_period)
    t_out = t_out[t_out <= t_end + 1e-12]
    if t_out[-1] < t_end:
        t_out = np.append(t_out, t_end)
    counter = {"rhs": 0}
    reference = _pointwise_reference(source, n)

    def control(t, y):
        th_d, dth_d, u_ff = reference(t)
        Kp, Kd = gain.at(t)
        u = u_ff + np.asarray(Kp) * (th_d - y[:n]) + np.asarray(Kd) * (dth_d - y[N:N + n])
        return np.clip(u, -lim, lim)

    def fun(t, z):
        counter["rhs"] += 1
        y = z[:-1]
        u = control(t, y)
        dy = plant.rhs(t, y, u)
        return np.append(dy, u @ y[N:N + n])

    z0 = np.zeros(2 * N + 1)
    z0[:n] = np.asarray(source.desired(np.array([t0])).theta).reshape(-1) + err.dtheta0
    z0[n:N] = plant.static_equilibrium(z0[:n]) + err.dq0  # at rest: Q = Q_eq (0 without gravity)

    def blow(t, z):
        return options.max_norm - np.max(np.abs(z[:-1]))

    blow.terminal = True
    t_start = time.perf_counter()
    sol = solve_ivp(fun, (t0, t_end), z0, method="DOP853", t_eval=t_out, rtol=options.rtol,
                    atol=options.atol, events=blow)
    seconds = time.perf_counter() - t_start
    if sol.status == 0:
        stop = _SUCCESS
    elif sol.status == 1:
        stop = _blow_up(float(sol.t_events[0][0]), options.max_norm)
    else:
        stop = _integrator_failed(f"integrator failed: {sol.message}", float(sol.t[-1]) if sol.t.size else None)
    t = sol.t
    Z = sol.y.T
    Y, work = Z[:, :-1], Z[:, -1]
    U = np.array([control(tk, yk) for tk, yk in zip(t, Y)]).reshape(t.size, n)
    d = source.desired(t)
    thd = np.asarray(d.theta, float).reshape(t.size, n)
    dthd = np.asarray(d.dtheta, float).reshape(t.size, n)
    Q_d = np.asarray(d.Q, float).reshape(t.size, -1)
    stats = SimulationStats(int(t.size), 0, int(sol.nfev), 0, float(seconds))  # solve_ivp does not count steps
    return _finish(plant, options, perturbation, t, Y, U, thd, dthd, _desired_tip(source, plant, Q_d), work,
                   stop, stats, t0, tf, theta_f, 1, getattr(source, "e2", None),
                   getattr(source, "peak_deflection_ratio", None))
