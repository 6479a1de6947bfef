"""Run-to-run identification: the plant's parameter scales from one executed motion's measured signals.

What a real arm gives after one motion (paper Sec. 4.1: encoders, strain gauges) is a
:class:`RunRecord`: on the controller's sample grid, the measured joint angles (noisy,
quantised by the encoders), the torques the controller commanded (zero-order hold) and
the tip deflections of the strain gauges, with the declared noise of each sensor
(:class:`SensorModel`).  :func:`record_run` makes one from a simulated run
(:class:`~flexopt.simulation.closed_loop.SimulationResult` at full rate), adding the
strain-gauge noise; a record read from a log would do the same.

The model (output error with a known input).  The commanded torques u_k are known
exactly; the plant of Eq. (2) with trial parameters, started at rest from a trial
initial state (Theta(t0), Q(t0)), is driven OPEN-LOOP by the held u_k through the same
compiled zero-order-hold loop as the closed-loop simulation (its gains set to zero, so
``u = u_ff = u_k``: one definition of the plant and its integrator).  Its joint angles
and tip deflections are compared with the measured ones, each residual divided by the
sensor's standard deviation (uniform noise of half-width a: a / sqrt(3); an encoder
step q adds q^2 / 12 to the variance).

The unknowns (:class:`IdentificationProblem`, in this order):

1. the scales: ``m_tip_scale[k]`` and ``EI_scale[k]`` per link (or one of each for all
   links, ``per_link=False``), optionally ``damping`` (one modal damping ratio for every
   mode of the plant, Remark 2), optionally the joint friction ``viscous[j]`` (N m s/rad) and
   ``coulomb[j]`` (N m) of each joint's :class:`~flexopt.model.links.Actuator` (absolute values,
   the plant only: tau_f = b theta' + tau_c tanh(theta' / v_c)), in the order of :data:`IDENTIFIABLE`;
2. per record, the plant's initial state at rest: Theta(t0) (n) and Q(t0) (ne, in the
   trial model's own modal basis) -- nuisance parameters (the initial errors of the
   paper's disturbed plant are unknown to the controller).

Solved by :func:`scipy.optimize.least_squares` (trust-region reflective) with a
forward-difference Jacobian of fixed absolute steps.  Confidence intervals come from
the Jacobian at the optimum: ``cov = s^2 (J^T J)^-1`` with the residual variance
``s^2 = |r|^2 / (m - p)`` (the reduced chi-square: 1 when the declared noise is right),
``ci95 = 1.96 sqrt(diag cov)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
import scipy.optimize as so

from ..diagnostics import OptionError
from ..model.dynamics import ArmModel
from ..model.links import Actuator, Arm
from .loop import FeedbackChain, SimulationResult, sample_loop
from .perturbation import perturbed_model
from .parameters import FRICTION_KINDS, IDENTIFIABLE

__all__ = ["IDENTIFIABLE", "FRICTION_KINDS", "SensorModel", "RunRecord", "record_run", "ParameterSpec",
           "parameter_specs", "apply_parameters", "true_parameters", "IdentificationProblem", "IdentificationResult",
           "identify"]

_BOUNDS = {"damping": (0.0, 0.99), "viscous": (0.0, 10.0), "coulomb": (0.0, 10.0)}
"""Search bounds per kind (the scales: 0.05 .. 20)."""
_SCALE_BOUNDS = (0.05, 20.0)

_Z95 = 1.959963984540054


# ============================================================================= sensors and records
@dataclass(frozen=True)
class SensorModel:
    """The declared sensors of one motion (the testbed's, paper Sec. 4.1).

    Parameters
    ----------
    theta_noise : float
        Half-width (rad) of the uniform noise on each sampled joint angle.
    tip_noise : float
        Half-width (m) of the uniform noise of the strain-gauge tip deflections.
    quantisation : float, sequence of float or None
        Encoder step (rad) per joint (2 pi / counts), or None.
    """

    theta_noise: float = 1.6e-5
    tip_noise: float = 1e-4
    quantisation: float | tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name in ("theta_noise", "tip_noise"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v >= 0):
                raise OptionError(name, f"SensorModel.{name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, name, v)
        if self.quantisation is not None:
            q = np.atleast_1d(np.asarray(self.quantisation, float))
            if q.ndim != 1 or not np.all(np.isfinite(q) & (q >= 0)):
                raise OptionError("quantisation", f"SensorModel.quantisation must be steps >= 0 (rad), "
                                  f"got {self.quantisation!r}")
            object.__setattr__(self, "quantisation", float(q[0]) if np.ndim(self.quantisation) == 0
                               else tuple(float(v) for v in q))

    def sigma_theta(self, n: int) -> np.ndarray:
        """Standard deviation (n,) of a measured joint angle: uniform noise and encoder rounding (rad)."""
        q = np.zeros(n) if self.quantisation is None else np.broadcast_to(
            np.asarray(self.quantisation, float), (n,))
        s = np.sqrt(self.theta_noise ** 2 / 3.0 + q ** 2 / 12.0)
        return np.maximum(s, 1e-12)

    def sigma_tip(self, n: int) -> np.ndarray:
        """Standard deviation (n,) of a strain-gauge tip deflection (m)."""
        return np.full(n, max(self.tip_noise / np.sqrt(3.0), 1e-12))


@dataclass(frozen=True, eq=False)
class RunRecord:
    """The measured signals of one executed motion, on the controller's sample grid.

    Attributes
    ----------
    t0, sample_period : float
        Start time and the zero-order-hold period (s): sample k is at ``t0 + k Ts``.
    theta : ndarray (k, n)
        Measured joint angles (rad): noisy, quantised.
    u : ndarray (k, n)
        Commanded torques (N m), held over [t_k, t_k+1].
    tip : ndarray (k, n)
        Strain-gauge tip deflections (m), noisy.
    sensors : SensorModel
        The declared noise of the three signals.
    """

    t0: float
    sample_period: float
    theta: np.ndarray
    u: np.ndarray
    tip: np.ndarray
    sensors: SensorModel

    def __post_init__(self) -> None:
        for name in ("theta", "u", "tip"):
            a = np.array(np.asarray(getattr(self, name), float), order="C")
            if a.ndim != 2:
                raise ValueError(f"RunRecord.{name} must be (samples, n), got shape {a.shape}")
            object.__setattr__(self, name, a)
        if not (self.theta.shape == self.u.shape == self.tip.shape):
            raise ValueError(f"RunRecord arrays differ in shape: theta {self.theta.shape}, u {self.u.shape}, "
                             f"tip {self.tip.shape}")
        if not (self.sample_period > 0):
            raise ValueError(f"RunRecord.sample_period must be > 0, got {self.sample_period!r}")

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.theta.shape[1])

    @property
    def n_samples(self) -> int:
        """Samples in the record."""
        return int(self.theta.shape[0])

    @property
    def t(self) -> np.ndarray:
        """Sample times (s)."""
        return self.t0 + self.sample_period * np.arange(self.n_samples)

    def head(self, k: int) -> "RunRecord":
        """The first ``k`` samples of the record (the start of the motion)."""
        k = int(min(max(k, 1), self.n_samples))
        return RunRecord(self.t0, self.sample_period, self.theta[:k], self.u[:k], self.tip[:k], self.sensors)


def record_run(result: SimulationResult, tip_noise: float = 1e-4, seed: int = 0) -> RunRecord:
    """What the sensors of one run measured: the controller's angles, its torques, noisy strain gauges.

    ``result`` must hold every sample (``SimulationOptions.output_period`` equal to
    the sample period) of a sampled controller.  The angle noise and encoder step are
    the run's own (its perturbation's ``noise_theta``, its options' encoder counts);
    the strain gauges add uniform noise of half-width ``tip_noise`` (m), drawn from
    ``numpy.random.default_rng(seed)``.
    """
    Ts = result.options.sample_period
    if Ts is None:
        raise ValueError("record_run needs a sampled controller (a zero-order-hold torque record)")
    if result.t.size > 1 and abs((result.t[1] - result.t[0]) - Ts) > 1e-9 * Ts:
        raise ValueError(f"record_run needs every sample: the result is stored every {result.t[1] - result.t[0]:g} s, "
                         f"the controller samples every {Ts:g} s (set SimulationOptions.output_period = sample_period)")
    n = result.n
    pert = result.perturbation
    theta_noise = float(pert.noise_theta) if pert is not None else 0.0
    steps = result.options.quantisation_steps(n)
    sensors = SensorModel(theta_noise=theta_noise, tip_noise=tip_noise,
                          quantisation=tuple(steps) if np.any(steps > 0) else None)
    rng = np.random.default_rng(int(seed))
    tip = result.tip + rng.uniform(-1.0, 1.0, size=result.tip.shape) * float(tip_noise)
    theta = result.theta_meas if result.theta_meas is not None else result.theta
    return RunRecord(float(result.t[0]), float(Ts), theta, result.u, tip, sensors)


# ============================================================================= parameters
@dataclass(frozen=True)
class ParameterSpec:
    """One identified parameter: its ``name`` (e.g. ``EI_scale[2]``), ``kind`` (of :data:`IDENTIFIABLE`),
    the links it scales (0-based), its nominal value and the FD step and scale of the solver."""

    name: str
    kind: str
    links: tuple[int, ...]
    nominal: float
    step: float
    scale: float


def parameter_specs(arm: Arm, kinds: Sequence[str] = ("m_tip", "EI"), per_link: bool = True) -> list[ParameterSpec]:
    """The identified parameters of ``arm``: per kind (in :data:`IDENTIFIABLE` order), one per link or one for all.

    A link without a tip mass has no ``m_tip_scale`` of its own.
    """
    bad = [k for k in kinds if k not in IDENTIFIABLE]
    if bad or not kinds:
        raise OptionError("identify", f"identify must name some of {IDENTIFIABLE}, got {list(kinds)!r}",
                          f"a non-empty list of {', '.join(IDENTIFIABLE)}")
    out: list[ParameterSpec] = []
    for kind in IDENTIFIABLE:
        if kind not in kinds:
            continue
        if kind == "damping":
            out.append(ParameterSpec("damping", "damping", tuple(range(arm.n)),
                                     float(arm.links[0].damping_ratio), 1e-7, 1e-2))
            continue
        if kind in FRICTION_KINDS:
            joints = [(j,) for j in range(arm.n)] if per_link else [tuple(range(arm.n))]
            for g in joints:
                nominal = float(getattr(arm.actuators[g[0]], kind)) if arm.actuators else 0.0
                out.append(ParameterSpec(kind + (f"[{g[0] + 1}]" if per_link else ""), kind, g, nominal, 1e-6, 1e-2))
            continue
        links = [i for i in range(arm.n) if kind != "m_tip" or arm.links[i].m_tip > 0]
        if not links:
            continue
        groups = [(i,) for i in links] if per_link else [tuple(links)]
        for g in groups:
            name = f"{kind}_scale" + (f"[{g[0] + 1}]" if per_link else "")
            out.append(ParameterSpec(name, kind, g, 1.0, 1e-6, 0.1))
    return out


def apply_parameters(arm: Arm, specs: Sequence[ParameterSpec], values) -> Arm:
    """``arm`` with the identified values applied (scales multiply the links' m_tip and EI; damping is set)."""
    links = list(arm.links)
    acts = list(arm.actuators) if arm.actuators else [Actuator() for _ in arm.links]
    friction = False
    for spec, v in zip(specs, np.asarray(values, float)):
        if spec.kind in FRICTION_KINDS:
            friction = True
            for j in spec.links:
                acts[j] = replace(acts[j], **{spec.kind: max(float(v), 0.0)})
            continue
        if spec.kind == "damping":
            z = float(v)
            if not (0.0 <= z < 1.0):
                z = min(max(z, 0.0), 0.999)
            links = [replace(l, damping_ratio=z) for l in links]
            continue
        for i in spec.links:
            l = links[i]
            links[i] = replace(l, m_tip=l.m_tip * float(v)) if spec.kind == "m_tip" else replace(l, EI=l.EI * float(v))
    out = replace(arm, links=tuple(links))
    return replace(out, actuators=tuple(acts)) if friction or arm.actuators else out


def true_parameters(nominal: Arm, plant: Arm, specs: Sequence[ParameterSpec]) -> np.ndarray:
    """The values of ``specs`` that turn ``nominal`` into ``plant`` (the truth of a simulated identification).

    A scale over several links is their mean ratio (equal ratios in the paper's plant).
    """
    out = []
    for s in specs:
        if s.kind == "damping":
            out.append(float(plant.links[0].damping_ratio))
            continue
        if s.kind in FRICTION_KINDS:
            out.append(float(np.mean([getattr(plant.actuators[j], s.kind) if plant.actuators else 0.0
                                      for j in s.links])))
            continue
        attr = "m_tip" if s.kind == "m_tip" else "EI"
        out.append(float(np.mean([getattr(plant.links[i], attr) / getattr(nominal.links[i], attr) for i in s.links])))
    return np.asarray(out)


# ============================================================================= the problem
@dataclass(frozen=True)
class IdentificationResult:
    """Identified parameters with their confidence intervals (the least-squares fit of one or more runs).

    Attributes
    ----------
    status : str
        "converged" (scipy's test), "max_iterations" or "failed".
    message : str
        The optimiser's message.
    names : tuple of str
        Parameter names (``m_tip_scale[1]``, ...).
    values, std, ci95 : ndarray
        Estimates, standard deviations and 95 % half-widths (1.96 std).
    initial_states : tuple of ndarray
        Per record, the identified (Theta(t0), Q(t0)) (n + ne,).
    arm : Arm
        The nominal arm with the identified values (the re-planning model's arm).
    cost : float
        Half the sum of squared normalised residuals at the optimum.
    reduced_chi2 : float
        |r|^2 / (m - p): 1 when the declared noise explains the residuals.
    rms_theta, rms_tip : ndarray (n,)
        RMS of the angle (rad) and tip (m) residuals per joint/link, over all records.
    n_residuals, n_evaluations, n_simulations : int
        Residuals fitted, cost evaluations, open-loop simulations run.
    seconds : float
        Wall time.
    """

    status: str
    message: str
    names: tuple[str, ...]
    values: np.ndarray
    std: np.ndarray
    ci95: np.ndarray
    initial_states: tuple
    arm: Arm
    cost: float
    reduced_chi2: float
    rms_theta: np.ndarray
    rms_tip: np.ndarray
    n_residuals: int
    n_evaluations: int
    n_simulations: int
    seconds: float
    specs: tuple = field(default=(), repr=False)

    @property
    def success(self) -> bool:
        """True when the fit converged."""
        return self.status == "converged"

    def value(self, name: str) -> float:
        """The estimate of one parameter."""
        return float(self.values[self.names.index(name)])

    def model(self) -> ArmModel:
        """The identified ArmModel (for re-planning)."""
        return ArmModel(self.arm)

    def relative_errors(self, truth) -> np.ndarray:
        """|estimate - truth| / |truth| per parameter (absolute error where the truth is 0)."""
        truth = np.asarray(truth, float)
        den = np.where(np.abs(truth) > 0, np.abs(truth), 1.0)
        return np.abs(self.values - truth) / den

    def covers(self, truth) -> np.ndarray:
        """Per parameter: whether the 95 % interval contains the truth."""
        return np.abs(self.values - np.asarray(truth, float)) <= self.ci95

    def as_rows(self, truth=None) -> list[dict]:
        """One plain row per parameter: name, value, std, ci95 (and truth, rel_error, covered)."""
        rows = []
        for i, name in enumerate(self.names):
            row = {"parameter": name, "value": float(self.values[i]), "std": float(self.std[i]),
                   "ci95": float(self.ci95[i])}
            if truth is not None:
                tr = float(np.asarray(truth, float)[i])
                row.update(truth=tr, rel_error=float(self.relative_errors(truth)[i]),
                           covered=bool(self.covers(truth)[i]))
            rows.append(row)
        return rows


class IdentificationProblem:
    """Output-error least squares of the plant's scales from measured runs (see the module docstring).

    Parameters
    ----------
    model : ArmModel
        The nominal model (the parameters scale its arm).
    records : sequence of RunRecord
        One or more executed motions of the same plant.
    kinds : sequence of str
        What to identify, of :data:`IDENTIFIABLE` (default tip masses and EI).
    per_link : bool
        One scale per link (default) or one per kind for all links.
    x0 : sequence of float, optional
        Starting values of the parameters (default their nominal values).
    rtol, atol : float
        Tolerances of the open-loop replay (the closed-loop simulation's integrator).
    stride : int
        Use every ``stride``-th sample in the residuals (1: all).
    """

    def __init__(self, model: ArmModel, records: Sequence[RunRecord], kinds: Sequence[str] = ("m_tip", "EI"),
                 per_link: bool = True, x0=None, rtol: float = 1e-8, atol: float = 1e-10, stride: int = 1):
        self.model = model
        self.records = tuple(records)
        if not self.records:
            raise ValueError("IdentificationProblem needs at least one RunRecord")
        for r in self.records:
            if r.n != model.n:
                raise ValueError(f"a record has {r.n} joints, the model {model.n}")
        self.specs = tuple(parameter_specs(model.arm, kinds, per_link))
        self.p = len(self.specs)
        self.x0 = np.array([s.nominal for s in self.specs] if x0 is None else np.asarray(x0, float), float)
        if self.x0.shape != (self.p,):
            raise ValueError(f"x0 must have {self.p} values ({', '.join(s.name for s in self.specs)})")
        self.rtol, self.atol = float(rtol), float(atol)
        self.stride = max(1, int(stride))
        n = model.n
        self._sig_th = [1.0 / r.sensors.sigma_theta(n) for r in self.records]
        self._sig_tip = [1.0 / r.sensors.sigma_tip(n) for r in self.records]
        self._zeros: dict[tuple[int, int], np.ndarray] = {}  # zero noise per (samples, joints)
        self._use = self.records  # the records (or their heads) the residuals compare with
        self.n_simulations = 0
        self._last: dict = {}

    # -- sizes ----------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names, then per record ``theta0[j]@r`` and ``q0[i]@r``."""
        n, ne = self.model.n, self.model.ne
        extra = [f"{v}[{i + 1}]@{r}" for r in range(len(self.records))
                 for v, m in (("theta0", n), ("q0", ne)) for i in range(m)]
        return tuple(s.name for s in self.specs) + tuple(extra)

    def _split(self, x):
        n, ne = self.model.n, self.model.ne
        x = np.asarray(x, float)
        states = [x[self.p + r * (n + ne): self.p + (r + 1) * (n + ne)] for r in range(len(self.records))]
        return x[:self.p], states

    # -- the model ----------------------------------------------------------------
    def plant(self, values) -> ArmModel:
        """The ArmModel with the parameter values applied (memoised per arm)."""
        return perturbed_model(self.model, apply_parameters(self.model.arm, self.specs, values))

    def predict(self, values, record: RunRecord, state0) -> tuple[np.ndarray, np.ndarray, bool]:
        """Open-loop replay of ``record``'s torques on the plant of ``values`` from rest at ``state0``:
        (theta (k, n), tip (k, n), finished)."""
        plant = self.plant(values)
        n, N = plant.n, plant.N
        ns = record.n_samples
        key = (ns, n)
        if key not in self._zeros:
            self._zeros[key] = np.zeros((ns, n))
        z = self._zeros[key]
        y0 = np.zeros(2 * N)
        y0[:N] = state0
        loop = sample_loop(plant)
        code, k_last, Y, U, _, _, _, _, _, _ = loop(
            record.t0, record.sample_period, y0, z, z, record.u, z, z, z, z, np.full(n, np.inf), np.zeros(n), False,
            0.0, plant.params, plant.K, plant.D, self.rtol, self.atol, 1e4, *FeedbackChain.none(n, N, ns).args())
        self.n_simulations += 1
        m = k_last + 1
        theta = Y[:m, :n]
        tip = plant.tip_deflection(Y[:m, n:N])
        return theta, tip, code == 0

    def residuals(self, x) -> np.ndarray:
        """Normalised residuals: per record, (theta_pred - theta_meas) / sigma_theta and the same for the tips."""
        values, states = self._split(x)
        parts = []
        for rec, s0, wth, wtip in zip(self._use, states, self._sig_th, self._sig_tip):
            th, tip, ok = self.predict(values, rec, s0)
            k = th.shape[0]
            sl = slice(None, None, self.stride)
            rth = (th - rec.theta[:k])[sl] * wth
            rtip = (tip - rec.tip[:k])[sl] * wtip
            if not ok:  # a replay that blew up: its missing samples count as large misfits
                miss = (rec.n_samples - k + self.stride - 1) // self.stride
                big = np.full((miss, rec.n), 1e6)
                rth, rtip = np.vstack([rth, big]), np.vstack([rtip, big])
            parts += [rth.ravel(), rtip.ravel()]
        r = np.concatenate(parts)
        self._last = {"x": np.array(x, float), "r": r}
        return r

    def steps(self) -> np.ndarray:
        """Absolute forward-difference steps: the parameters' own, 1e-7 rad / 1e-7 for the initial states."""
        n, ne = self.model.n, self.model.ne
        return np.concatenate([[s.step for s in self.specs], np.full(len(self.records) * (n + ne), 1e-7)])

    def x_scale(self) -> np.ndarray:
        """Characteristic sizes of the unknowns (the trust region's scaling)."""
        n, ne = self.model.n, self.model.ne
        per = np.concatenate([np.full(n, 1e-2), np.full(ne, 1e-3)])
        return np.concatenate([[s.scale for s in self.specs], np.tile(per, len(self.records))])

    def jacobian(self, x) -> np.ndarray:
        """Forward-difference Jacobian of :meth:`residuals` (fixed absolute steps, base point reused)."""
        x = np.asarray(x, float)
        last = self._last
        r0 = last["r"] if "x" in last and np.array_equal(last["x"], x) else self.residuals(x)
        h = self.steps()
        cols = []
        for i in range(x.size):
            xi = x.copy()
            xi[i] += h[i]
            cols.append((self.residuals(xi) - r0) / h[i])
        self._last = {"x": x, "r": r0}
        return np.stack(cols, axis=1)

    def initial_guess(self) -> np.ndarray:
        """x0 of the fit: the parameters' start values, Theta(t0) as first measured, Q(t0) fitted to the
        strain gauges' first sample (least norm, in the nominal modal basis)."""
        model = self.model
        n, ne = model.n, model.ne
        T = np.zeros((n, ne))  # tip = T Q
        for i, (sl, ms) in enumerate(zip(model.elastic_slices, model.mode_shapes)):
            T[i, sl.start - n: sl.stop - n] = ms.tip
        parts = [self.x0]
        for rec in self.records:
            q0 = np.linalg.lstsq(T, rec.tip[0], rcond=None)[0]
            parts += [rec.theta[0], q0]
        return np.concatenate(parts)

    def solve(self, max_nfev: int = 40, horizons: Sequence[float] = (0.25, 0.5, 1.0)) -> IdentificationResult:
        """Fit the parameters and the initial states; the confidence intervals from the final Jacobian.

        The fit grows its horizon: it is solved on the first ``horizons[0]`` of every
        record, then warm-started on longer heads, the last on the whole record.  An
        oscillatory output error has local minima once a trial frequency drifts by half
        a period over the record; on a short head it does not (10-20 % off in EI is
        well inside the basin), and each longer head starts near its optimum.
        ``max_nfev`` bounds each stage.
        """
        start = time.perf_counter()
        self.n_simulations = 0
        fr = sorted({float(f) for f in horizons} | {1.0})
        if fr[0] <= 0 or fr[-1] > 1:
            raise ValueError(f"horizons must be fractions in (0, 1], got {horizons!r}")
        x = self.initial_guess()
        n_total = 0
        for f in fr[:-1]:
            self._use = tuple(r.head(int(np.ceil(f * r.n_samples))) for r in self.records)
            x, _, _, _, _, k = self._fit(x, max_nfev)
            n_total += k
        self._use = self.records
        x, r, J, status, message, k = self._fit(x, max_nfev)
        return self._result(x, r, J, status, message, n_total + k, time.perf_counter() - start)

    def _fit(self, x0, max_nfev):
        """One trust-region least-squares fit from x0 on the records in use: (x, r, J, status, message, nfev)."""
        x0 = np.array(x0, float)
        self._last = {}  # the cached base residual belongs to another horizon
        lower = np.full(x0.size, -np.inf)
        upper = np.full(x0.size, np.inf)
        for i, s in enumerate(self.specs):
            lower[i], upper[i] = _BOUNDS[s.kind] if s.kind in _BOUNDS else _SCALE_BOUNDS
        x0[:self.p] = np.clip(x0[:self.p], lower[:self.p] + 1e-9, upper[:self.p] - 1e-9)
        n_eval = {"n": 0}

        def fun(x):
            n_eval["n"] += 1
            return self.residuals(x)

        try:
            res = so.least_squares(fun, x0, jac=self.jacobian, bounds=(lower, upper), method="trf",
                                   x_scale=self.x_scale(), xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=int(max_nfev))
            status = "converged" if res.status > 0 else "max_iterations"
            x, r, J, message = res.x, res.fun, res.jac, str(res.message)
        except (FloatingPointError, np.linalg.LinAlgError, ValueError) as exc:
            x, message, status = x0, f"{type(exc).__name__}: {exc}", "failed"
            r = self.residuals(x)
            J = self.jacobian(x)
        return x, r, J, status, message, n_eval["n"]

    def _result(self, x, r, J, status, message, n_eval, seconds) -> IdentificationResult:
        m, q = r.size, x.size
        dof = max(m - q, 1)
        s2 = float(r @ r) / dof
        try:
            cov = np.linalg.pinv(J.T @ J) * s2
            std = np.sqrt(np.maximum(np.diag(cov), 0.0))
        except np.linalg.LinAlgError:
            std = np.full(q, np.inf)
        values, states = self._split(x)
        th_res, tip_res = [], []
        for rec, s0 in zip(self.records, states):
            th, tip, _ = self.predict(values, rec, s0)
            k = th.shape[0]
            th_res.append(th - rec.theta[:k])
            tip_res.append(tip - rec.tip[:k])
        rms_th = np.sqrt(np.mean(np.vstack(th_res) ** 2, axis=0))
        rms_tip = np.sqrt(np.mean(np.vstack(tip_res) ** 2, axis=0))
        return IdentificationResult(
            status=status, message=message, names=tuple(s.name for s in self.specs), values=values.copy(),
            std=std[:self.p].copy(), ci95=_Z95 * std[:self.p], initial_states=tuple(s.copy() for s in states),
            arm=apply_parameters(self.model.arm, self.specs, values), cost=0.5 * float(r @ r), reduced_chi2=s2,
            rms_theta=rms_th, rms_tip=rms_tip, n_residuals=int(m), n_evaluations=int(n_eval),
            n_simulations=int(self.n_simulations), seconds=float(seconds), specs=self.specs)


def identify(model: ArmModel, records: RunRecord | Sequence[RunRecord], kinds: Sequence[str] = ("m_tip", "EI"),
             per_link: bool = True, x0=None, max_nfev: int = 40, horizons: Sequence[float] = (0.25, 0.5, 1.0),
             **kw) -> IdentificationResult:
    """One-line identification: ``IdentificationProblem(model, records, kinds, per_link, x0, **kw).solve(...)``."""
    recs = [records] if isinstance(records, RunRecord) else list(records)
    return IdentificationProblem(model, recs, kinds, per_link, x0, **kw).solve(max_nfev, horizons)
