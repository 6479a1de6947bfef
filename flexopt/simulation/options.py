"""The options of a simulation: :class:`SimulationOptions` and what it holds (:class:`StrainGauges`,
:class:`JointFriction`), the declared loops (:data:`LOOPS`: ``ideal``, ``testbed``) and :func:`check_setup`.

Records only (numpy and the diagnostics): the study schema builds and checks them without loading the
compiled loop (``flexopt validate``).  :mod:`~flexopt.simulation.loop` re-exports every name, with the results
and the steps of a run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from ..diagnostics import OptionError
from .metrics import VALIDITY_THRESHOLD

if TYPE_CHECKING:
    from ..model.dynamics import ArmModel
    from .perturbation import Perturbation

__all__ = ["MAX_SAMPLE_PERIOD", "MAX_DELAY_SAMPLES", "VELOCITY_ESTIMATES", "GAUGE_SIGNALS", "StrainGauges",
           "JointFriction", "TESTBED_FRICTION", "IDEAL", "TESTBED", "LOOPS", "SimulationOptions", "check_setup",
           "filter_coefficient", "positive"]

#: the joint-velocity signals the sampled controller can feed back (``SimulationOptions.velocity``)
VELOCITY_ESTIMATES = ("exact", "difference")

MAX_SAMPLE_PERIOD = 1.0
"""The longest controller period (s) a simulation accepts: the one declaration of the rule."""
MAX_DELAY_SAMPLES = 16
"""The longest computation delay (samples) a simulation accepts."""


def positive(name: str, v, allow_none: bool = False):
    """``v`` as a finite float > 0 (None passes when ``allow_none``); else :class:`OptionError` at ``name``."""
    if v is None and allow_none:
        return None
    v = float(v)
    if not (np.isfinite(v) and v > 0):
        raise OptionError(name, f"SimulationOptions.{name} must be a finite number > 0, got {v!r}")
    return v


GAUGE_SIGNALS = ("tip", "curvature")
"""What a strain gauge signal measures (:meth:`~flexopt.model.dynamics.ArmModel.gauge_matrix`)."""


def _per_joint(name: str, v, nonneg: bool = True):
    arr = np.atleast_1d(np.asarray(v, float))
    if arr.ndim != 1 or arr.size < 1 or not np.all(np.isfinite(arr)) or (nonneg and np.any(arr < 0)):
        raise OptionError(name, f"{name} must be finite number(s) >= 0, got {v!r}", "one number, or one per joint")
    return float(arr[0]) if np.ndim(v) == 0 else tuple(float(x) for x in arr)


def _broadcast(name: str, v, n: int) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(v, float))
    if arr.size == 1:
        return np.full(n, float(arr[0]))
    if arr.size != n:
        raise OptionError(name, f"{name} has {arr.size} entries, the arm has {n}", f"one value or {n} values")
    return arr.copy()


@dataclass(frozen=True)
class StrainGauges:
    """The strain-gauge signals the sampled controller reads, one per link (Sec. 4.1: "strain gauges are used
    to measure the tip elastic displacements").

    Parameters
    ----------
    signal : {"tip", "curvature"}
        What a gauge reads: the tip deflection w_i(L_i) (m) or the base curvature w_i''(0) (1/m).
    noise : float or sequence of float
        Half-width of the uniform noise on each reading (signal units; the testbed's: 1e-4 m).
    bias : float or sequence of float
        Constant offset of each reading (signal units; a drifted bridge).
    filter_hz : float or None
        Cutoff of the gauges' own first-order low-pass (Hz), None: none.
    """

    signal: Literal["tip", "curvature"] = "tip"
    noise: float | tuple[float, ...] = 0.0
    bias: float | tuple[float, ...] = 0.0
    filter_hz: float | None = None

    def __post_init__(self) -> None:
        if self.signal not in GAUGE_SIGNALS:
            raise OptionError("gauges.signal", f"StrainGauges.signal must be one of {GAUGE_SIGNALS}, "
                              f"got {self.signal!r}")
        object.__setattr__(self, "noise", _per_joint("gauges.noise", self.noise))
        object.__setattr__(self, "bias", _per_joint("gauges.bias", self.bias, nonneg=False))
        object.__setattr__(self, "filter_hz", positive("gauges.filter_hz", self.filter_hz, True))

    def noise_levels(self, n: int) -> np.ndarray:
        """Noise half-width per link (n,)."""
        return _broadcast("gauges.noise", self.noise, n)

    def biases(self, n: int) -> np.ndarray:
        """Offset per link (n,)."""
        return _broadcast("gauges.bias", self.bias, n)


@dataclass(frozen=True)
class JointFriction:
    """The joints' friction in the simulated plant, tau_f = b theta' + tau_c tanh(theta' / v_c) (N m), in place of
    the arm's :class:`~flexopt.model.links.Actuator` values; a controller with friction compensation adds the
    same model at the desired velocity to its feedforward.

    Parameters
    ----------
    viscous : float or sequence of float
        b (N m s/rad) per joint.
    coulomb : float or sequence of float
        tau_c (N m) per joint.
    coulomb_velocity : float
        v_c (rad/s) of the smooth sign.
    """

    viscous: float | tuple[float, ...] = 0.0
    coulomb: float | tuple[float, ...] = 0.0
    coulomb_velocity: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "viscous", _per_joint("friction.viscous", self.viscous))
        object.__setattr__(self, "coulomb", _per_joint("friction.coulomb", self.coulomb))
        object.__setattr__(self, "coulomb_velocity", positive("friction.coulomb_velocity", self.coulomb_velocity))

    def torque(self, dtheta, n: int) -> np.ndarray:
        """tau_f at the joint velocities ``dtheta`` (..., n) (N m)."""
        b, tc = _broadcast("friction.viscous", self.viscous, n), _broadcast("friction.coulomb", self.coulomb, n)
        v = np.asarray(dtheta, float)
        return b * v + tc * np.tanh(v / self.coulomb_velocity)

    def apply(self, arm):
        """``arm`` with this friction in its actuators (rotor inertia and gear kept): the plant as a model,
        e.g. the identification's replay of a recorded run."""
        from dataclasses import replace as _replace

        from ..model.links import Actuator

        n = arm.n
        b, tc = _broadcast("friction.viscous", self.viscous, n), _broadcast("friction.coulomb", self.coulomb, n)
        old = arm.actuators or tuple(Actuator() for _ in range(n))
        acts = tuple(_replace(a, viscous=float(b[j]), coulomb=float(tc[j]), coulomb_velocity=self.coulomb_velocity)
                     for j, a in enumerate(old))
        return _replace(arm, actuators=acts)

    def params(self, plant: ArmModel) -> np.ndarray:
        """The plant's parameter vector with this friction (:meth:`ArmModel.params_with_friction`)."""
        n = plant.n
        return plant.params_with_friction(_broadcast("friction.viscous", self.viscous, n),
                                          _broadcast("friction.coulomb", self.coulomb, n), self.coulomb_velocity)


TESTBED_FRICTION = JointFriction(viscous=(0.005, 0.001), coulomb=(0.02, 0.004), coulomb_velocity=0.05)
"""The testbed preset's joint friction: Coulomb torques a small fraction of the feedforward's peak torque on each
joint, so that they show only as the "small static value" of the paper's measured torques (Sec. 4.3: "due to the
unmodeled joint frictions") and not in its tracking; viscous terms far below the paper's velocity gains
(Kd = 0.2 N m s/rad)."""

IDEAL: dict = {"loop": "ideal", "velocity": "exact", "velocity_filter_hz": None, "encoder_counts": None,
               "delay_samples": 0, "friction": None}
"""The ``ideal`` loop (:meth:`SimulationOptions.ideal`): the paper's simulations (Sec. 4.2), the exact joint
velocity, no encoder rounding, no delay, no friction (gauges, when declared, are kept)."""

LOOPS: dict = {}
"""The declared loops by name (``ideal``, ``testbed``): the keys of :class:`SimulationOptions` each sets."""

TESTBED: dict = {
    "loop": "testbed", "sample_period": 0.002, "velocity": "difference", "velocity_filter_hz": 50.0,
    "encoder_counts": (14400, 2000), "delay_samples": 1,
    "gauges": StrainGauges(signal="tip", noise=1e-4), "friction": TESTBED_FRICTION,
}
"""The ``testbed`` loop (:meth:`SimulationOptions.testbed`): the paper's Sec. 4.1 chain as this model runs it.
The encoders of 14400 and 2000 counts/rev; the joint velocity from the backward difference through a 50 Hz
first-order filter ("basic numerical differentiation and filtering"); strain gauges reading both tips with
+-0.1 mm uniform noise; the torque one sample after the measurement (a PC computing the law within the
period); :data:`TESTBED_FRICTION` in the joints.  The period is 2 ms, not the testbed's 5 ms: at 5 ms the
paper's velocity gains are outside joint 2's sampled-loop bound in this model (see
:func:`zoh_velocity_gain_limit`)."""
LOOPS.update(ideal=IDEAL, testbed=TESTBED)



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
    delay_samples: int = 0
    gauges: StrainGauges | None = None
    friction: JointFriction | None = None
    loop: str = "custom"

    def __post_init__(self) -> None:
        object.__setattr__(self, "sample_period", positive("sample_period", self.sample_period, True))
        if self.sample_period is not None and self.sample_period > MAX_SAMPLE_PERIOD:
            raise OptionError("sample_period", f"sample_period must be at most {MAX_SAMPLE_PERIOD:g} s",
                              f"a period in (0, {MAX_SAMPLE_PERIOD:g}] s, or continuous control")
        t_after = float(self.t_after)
        if not (np.isfinite(t_after) and t_after >= 0):
            raise OptionError("t_after", f"SimulationOptions.t_after must be a finite number >= 0, "
                              f"got {self.t_after!r}")
        object.__setattr__(self, "t_after", t_after)
        for name in ("rtol", "atol", "validity_threshold", "max_norm"):
            object.__setattr__(self, name, positive(name, getattr(self, name)))
        out = positive("output_period", self.output_period, True)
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
        d = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 0 <= int(d) <= MAX_DELAY_SAMPLES:
            raise OptionError("delay_samples", f"SimulationOptions.delay_samples must be an integer in "
                              f"[0, {MAX_DELAY_SAMPLES}], got {d!r}", "whole samples of computation delay")
        object.__setattr__(self, "delay_samples", int(d))
        if self.sample_period is None:
            for name in ("delay_samples", "gauges", "friction"):
                if getattr(self, name):
                    raise OptionError(name, f"SimulationOptions.{name} needs a sampled controller: set sample_period")
        for name, cls in (("gauges", StrainGauges), ("friction", JointFriction)):
            v = getattr(self, name)
            if v is not None and not isinstance(v, cls):
                raise OptionError(name, f"SimulationOptions.{name} must be a {cls.__name__} or None, got {v!r}")
        if not isinstance(self.loop, str) or not self.loop:
            raise OptionError("loop", f"SimulationOptions.loop must be a name, got {self.loop!r}")

    @classmethod
    def ideal(cls, **overrides) -> "SimulationOptions":
        """The paper's simulation loop (Sec. 4.2): 2 ms hold, exact joint velocity, no delay, no gauges,
        no friction; ``overrides`` replace any field."""
        return cls(**{**IDEAL, **overrides})

    @classmethod
    def testbed(cls, **overrides) -> "SimulationOptions":
        """The paper's testbed chain (Sec. 4.1) as this model runs it (see :data:`TESTBED`); ``overrides``
        replace any field."""
        return cls(**{**TESTBED, **overrides})

    def _validate_velocity(self) -> None:
        if self.velocity not in VELOCITY_ESTIMATES:
            raise OptionError("velocity", f"SimulationOptions.velocity must be one of {VELOCITY_ESTIMATES}, "
                              f"got {self.velocity!r}")
        if self.velocity_filter_hz is not None:
            if self.velocity != "difference":
                raise OptionError("velocity_filter_hz", "SimulationOptions.velocity_filter_hz filters the difference "
                                  "estimate: set velocity='difference' (or velocity_filter_hz=None)")
            object.__setattr__(self, "velocity_filter_hz", positive("velocity_filter_hz", self.velocity_filter_hz))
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
        if self.velocity != "difference" or self.velocity_filter_hz is None or self.sample_period is None:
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

    def measurement_std(self, n: int) -> np.ndarray:
        """Standard deviation of each signal the controller reads, (n + n_s,): the encoders' rounding
        (step / sqrt 12, at least 1e-6 rad) and the gauges' uniform noise (half-width / sqrt 3, at least 1e-3
        of the signal's typical 1 mm); what a Kalman filter of the loop is designed with."""
        ang = np.maximum(self.quantisation_steps(n) / np.sqrt(12.0), 1e-6)
        if self.gauges is None:
            return ang
        return np.concatenate([ang, np.maximum(self.gauges.noise_levels(n) / np.sqrt(3.0), 1e-6)])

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


def filter_coefficient(sample_period: float, cutoff_hz: float | None) -> float:
    """alpha = exp(-2 pi f_c Ts) of the first-order low-pass on the velocity difference (0: no filter)."""
    if cutoff_hz is None:
        return 0.0
    return float(np.exp(-2.0 * np.pi * float(cutoff_hz) * float(sample_period)))


def check_setup(options: SimulationOptions, perturbation: Perturbation | None) -> None:
    """Raise :class:`~flexopt.diagnostics.OptionError` when the perturbation needs what the options lack
    (measurement noise needs a sampled controller)."""
    if options.sample_period is None and perturbation is not None and perturbation.has_noise:
        raise OptionError("sample_period", "measurement noise needs a sampled controller: set "
                          "SimulationOptions.sample_period", "a positive number of seconds")
