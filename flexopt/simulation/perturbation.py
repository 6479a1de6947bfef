"""Plant perturbations of the paper's robustness test (Sec. 4.2, "disturbed plant").

A :class:`Perturbation` bundles what separates the simulated plant from the
planning model:

* parameter errors: the tip masses scaled by ``m_tip_scale``, the tip
  inertias by ``J_tip_scale``, the flexural rigidities by ``EI_scale`` (each
  a number for every link, or one per link), the payload (the last link's tip
  mass and tip inertia) scaled by ``payload_scale`` and increased by
  ``payload_mass`` / ``payload_inertia``, optionally a modal damping ratio
  ``plant_damping`` (Remark 2: the plan ignores it);
* initial-state errors: the plant starts at rest at ``Theta_d(t0) + dtheta0``
  with elastic coordinates ``dq0`` instead of the planned rest state;
* measurement noise: uniform on ``[-a, a]`` added to each sampled joint angle
  (``noise_theta``) and joint velocity (``noise_dtheta``), drawn from
  ``numpy.random.default_rng(seed)`` so runs are reproducible.

The paper's case is :meth:`Perturbation.paper`.

Perturbed plants are memoised per process (:func:`perturbed_model`, keyed by
the perturbed :class:`~flexopt.model.links.Arm`), and a plant that differs
from a known one only in EI or damping reuses its mode shapes
(:meth:`~flexopt.model.dynamics.ArmModel.with_rigidity`): a run on the
paper's disturbed plant, or an EI sensitivity curve, builds no mode shapes
after the first point.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..diagnostics import OptionError
from ..model.links import Arm

if TYPE_CHECKING:  # the model is built by perturbed_model: the records themselves load no kernel
    from ..model.dynamics import ArmModel

__all__ = ["Perturbation", "InitialError", "MeasurementNoise", "PRESETS", "MAX_INITIAL_ERROR", "perturbed_model",
           "DAMPING_RANGE", "per_link"]

_MODELS_LOCK = threading.Lock()
_MODELS: OrderedDict[Arm, ArmModel] = OrderedDict()
_MODELS_MAX = 64


def _remember(arm: Arm, model: ArmModel) -> ArmModel:
    with _MODELS_LOCK:
        _MODELS[arm] = model
        _MODELS.move_to_end(arm)
        while len(_MODELS) > _MODELS_MAX:
            _MODELS.popitem(last=False)
    return model


def _recall(arm: Arm) -> ArmModel | None:
    with _MODELS_LOCK:
        model = _MODELS.get(arm)
        if model is not None:
            _MODELS.move_to_end(arm)
        return model


def perturbed_model(model: ArmModel, arm: Arm) -> ArmModel:
    """ArmModel of ``arm`` (a perturbed ``model.arm``), memoised per process (last 64 arms).

    When ``arm`` differs from ``model.arm`` (or from an arm already built) only
    in EI and damping, the model is derived from that one by
    :meth:`~flexopt.model.dynamics.ArmModel.with_rigidity` (no mode-shape
    computation); otherwise the mode shapes of the arm with the base EI and
    damping are built once and the rigidity applied to them.
    """
    from ..model.dynamics import ArmModel

    if arm == model.arm:
        return model
    hit = _recall(arm)
    if hit is not None:
        return hit
    if arm.modes != model.arm.modes:
        return _remember(arm, ArmModel(arm))
    base_links = tuple(replace(new, EI=old.EI, damping_ratio=old.damping_ratio)
                       for new, old in zip(arm.links, model.arm.links))
    base_arm = replace(arm, links=base_links, name=model.arm.name)
    if base_arm == model.arm:
        base = model
    else:
        base = _recall(base_arm) or _remember(base_arm, ArmModel(base_arm))
    if base_arm == arm:
        return base
    return _remember(arm, base.with_rigidity(arm))


def _finite_nonneg(name: str, v: float) -> float:
    v = float(v)
    if not (np.isfinite(v) and v >= 0):
        raise OptionError(name, f"Perturbation.{name} must be a finite number >= 0, got {v!r}")
    return v


MAX_INITIAL_ERROR = {"dtheta0": np.pi, "dq0": 1.0}
"""Largest |initial error|: half a turn of a joint (rad); a modal coordinate of 1 (unit generalized mass),
a tip deflection of the order of the link length for kg-scale links, far outside the small-deflection model."""


def _vector_or_scalar(name: str, v):
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    if a.ndim > 1:
        raise OptionError(name, f"Perturbation.{name} must be a scalar or a 1-D array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise OptionError(name, f"Perturbation.{name} must be finite, got {v!r}")
    bound = MAX_INITIAL_ERROR.get(name)
    if bound is not None and np.any(np.abs(a) > bound):
        raise OptionError(name, f"Perturbation.{name} must be within +-{bound:.6g}, got {v!r}",
                          f"|{name}| <= {bound:.6g}")
    if a.ndim == 0:
        return float(a)
    return tuple(float(x) for x in a)


def _scale(name: str, v):
    """A positive factor, or a tuple of them (one per link)."""
    out = _vector_or_scalar(name, v)
    vals = out if isinstance(out, tuple) else (out,)
    if isinstance(out, tuple) and not out:
        raise OptionError(name, f"Perturbation.{name} must be a number or one number per link, got {v!r}")
    if not all(x > 0 for x in vals):
        raise OptionError(name, f"Perturbation.{name} must be > 0 (a number, or one per link), got {v!r}")
    return out


DAMPING_RANGE = (0.0, 1.0)
"""The domain [low, high) of a modal damping ratio (``plant_damping``): the one declaration of the rule."""


def per_link(v, n: int) -> tuple[float, ...]:
    """A scale for every link: a scalar repeated, or the tuple itself."""
    return tuple(v) if isinstance(v, tuple) else (float(v),) * n


@dataclass(frozen=True)
class InitialError:
    """Initial-state error of the plant: joint angles (n,) (rad) and elastic coordinates (ne,)."""

    dtheta0: np.ndarray
    dq0: np.ndarray


@dataclass(frozen=True)
class MeasurementNoise:
    """Noise added to the sampled joint angles (rad) and velocities (rad/s), each (n_samples, n)."""

    theta: np.ndarray
    dtheta: np.ndarray


@dataclass(frozen=True)
class Perturbation:
    """Differences between the simulated plant and the planning model (Sec. 4.2).

    Parameters
    ----------
    m_tip_scale, EI_scale : float or sequence of float
        Factors (> 0) on the links' tip masses and flexural rigidities: one
        number for every link, or one per link.
    dtheta0 : float or sequence of float
        Initial joint-angle error (rad): a scalar applies to every joint, a
        sequence gives one value per joint.  At most pi in magnitude
        (:data:`MAX_INITIAL_ERROR`).
    dq0 : float or sequence of float
        Initial elastic-coordinate error: a scalar sets the FIRST mode of every
        link (the paper's delta q_i1) and leaves the others at 0; a sequence
        gives all ``ne`` coordinates (in the plant's own modal basis).  At most 1
        in magnitude (:data:`MAX_INITIAL_ERROR`).
    noise_theta, noise_dtheta : float
        Half-width (rad, rad/s) of the uniform measurement noise on sampled
        joint angles and velocities (0: noise-free).
    seed : int
        Seed of the noise generator (``numpy.random.default_rng``).
    plant_damping : float or None
        Modal damping ratio of the plant (every mode), or None to keep the
        arm's own value.
    J_tip_scale : float or sequence of float
        Factor (> 0) on the links' tip rotary inertias (one, or one per link).
    payload_scale : float
        Factor (>= 0) on the payload, the LAST link's tip mass and tip inertia
        (applied after ``m_tip_scale`` and ``J_tip_scale``; 0 removes it).
    payload_mass, payload_inertia : float
        Mass (kg) and rotary inertia about the tip (kg m^2), >= 0, added to the
        last link's tip load (after ``payload_scale``).

    Notes
    -----
    The last link's tip load of the plant is
    ``m = m_tip * m_tip_scale_n * payload_scale + payload_mass`` and
    ``J = J_tip * J_tip_scale_n * payload_scale + payload_inertia``; the other
    links' are ``m_tip * m_tip_scale_i`` and ``J_tip * J_tip_scale_i``.  The
    plant's clamped modes are those of its own tip loads.  :meth:`as_dict` /
    :meth:`from_dict` give the plain data (tasks carry perturbations that way).
    """

    m_tip_scale: float | tuple[float, ...] = 1.0
    EI_scale: float | tuple[float, ...] = 1.0
    dtheta0: float | tuple[float, ...] = 0.0
    dq0: float | tuple[float, ...] = 0.0
    noise_theta: float = 0.0
    noise_dtheta: float = 0.0
    seed: int = 0
    plant_damping: float | None = None
    J_tip_scale: float | tuple[float, ...] = 1.0
    payload_scale: float = 1.0
    payload_mass: float = 0.0
    payload_inertia: float = 0.0

    def __post_init__(self) -> None:
        for name in ("m_tip_scale", "EI_scale", "J_tip_scale"):
            object.__setattr__(self, name, _scale(name, getattr(self, name)))
        for name in ("payload_scale", "payload_mass", "payload_inertia"):
            object.__setattr__(self, name, _finite_nonneg(name, getattr(self, name)))
        for name in ("noise_theta", "noise_dtheta"):
            object.__setattr__(self, name, _finite_nonneg(name, getattr(self, name)))
        for name in ("dtheta0", "dq0"):
            object.__setattr__(self, name, _vector_or_scalar(name, getattr(self, name)))
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise OptionError("seed", f"Perturbation.seed must be an integer >= 0, got {self.seed!r}")
        if self.plant_damping is not None:
            z = float(self.plant_damping)
            lo, hi = DAMPING_RANGE
            if not (np.isfinite(z) and lo <= z < hi):
                raise OptionError("plant_damping", f"Perturbation.plant_damping must be in [{lo:g}, {hi:g}) or None, "
                                  f"got {z!r}")
            object.__setattr__(self, "plant_damping", z)

    # ------------------------------------------------------------------ presets
    @classmethod
    def paper(cls, model: ArmModel | Arm | None = None, seed: int = 0) -> "Perturbation":
        """Sec. 4.2 disturbed plant: m_tip +10 %, EI -20 %, delta theta(t0) = 1e-2 rad per joint,
        delta q_i1(t0) = 1e-3 (first mode of each link), uniform noise +-1.6e-5 on angles and velocities.

        ``model`` is accepted for symmetry with other presets; the values do not depend on it.
        """
        del model
        return cls(m_tip_scale=1.10, EI_scale=0.80, dtheta0=1e-2, dq0=1e-3,
                   noise_theta=1.6e-5, noise_dtheta=1.6e-5, seed=seed)

    @classmethod
    def none(cls) -> "Perturbation":
        """The nominal plant: no parameter, initial-state or measurement error."""
        return cls()

    # ------------------------------------------------------------------ properties
    @property
    def changes_parameters(self) -> bool:
        """True when the plant's physical parameters differ from the model's."""
        scales = [v for name in ("m_tip_scale", "EI_scale", "J_tip_scale")
                  for v in per_link(getattr(self, name), 1)]
        return (any(v != 1.0 for v in scales) or self.plant_damping is not None or self.payload_scale != 1.0
                or self.payload_mass != 0.0 or self.payload_inertia != 0.0)

    @property
    def has_noise(self) -> bool:
        """True when the sampled measurements are noisy."""
        return self.noise_theta > 0 or self.noise_dtheta > 0

    def with_seed(self, seed: int) -> "Perturbation":
        """Same perturbation with another noise seed."""
        return replace(self, seed=seed)

    def as_dict(self) -> dict:
        """Plain data (JSON types: tuples become lists); :meth:`from_dict` is the inverse."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "Perturbation":
        """The perturbation of :meth:`as_dict` data (lists become tuples); unknown keys are an OptionError."""
        names = {f.name for f in fields(cls)}
        bad = sorted(set(data) - names)
        if bad:
            raise OptionError(bad[0], f"Perturbation has no field {bad[0]!r}", "one of: " + ", ".join(sorted(names)))
        kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**kw)

    # ------------------------------------------------------------------ application
    def apply(self, arm: Arm) -> Arm:
        """The perturbed arm: tip loads and EI scaled, the payload changed, plant damping set if given."""
        self.check_sizes(arm.n, None)
        n = arm.n
        ms, es, js = (per_link(getattr(self, k), n) for k in ("m_tip_scale", "EI_scale", "J_tip_scale"))
        links = []
        for i, link in enumerate(arm.links):
            m, J = link.m_tip * ms[i], link.J_tip * js[i]
            if i == n - 1:
                m, J = m * self.payload_scale + self.payload_mass, J * self.payload_scale + self.payload_inertia
            links.append(replace(link, m_tip=m, J_tip=J, EI=link.EI * es[i]))
        out = replace(arm, links=tuple(links))
        if self.plant_damping is not None:
            out = out.with_damping(self.plant_damping)
        if out != arm:
            out = replace(out, name=f"{arm.name}*perturbed")
        return out

    def plant(self, model: ArmModel) -> ArmModel:
        """ArmModel of the perturbed arm (``model`` itself when nothing changes); see :func:`perturbed_model`."""
        if not self.changes_parameters:
            return model
        return perturbed_model(model, self.apply(model.arm))

    def check_sizes(self, n: int, ne: int | None) -> None:
        """Raise :class:`~flexopt.diagnostics.OptionError` when a vector does not fit n joints (links), ne elastic
        coordinates (``ne`` None: not checked)."""
        for name in ("m_tip_scale", "EI_scale", "J_tip_scale"):
            v = getattr(self, name)
            if isinstance(v, tuple) and len(v) != n:
                raise OptionError(name, f"Perturbation.{name} has {len(v)} entries, the arm has {n} links",
                                  f"one factor, or {n} factors (one per link)")
        if isinstance(self.dtheta0, tuple) and len(self.dtheta0) != n:
            raise OptionError("dtheta0", f"Perturbation.dtheta0 has {len(self.dtheta0)} entries, the arm has "
                              f"{n} joints", f"{n} joint offsets (rad) or one number")
        if ne is not None and isinstance(self.dq0, tuple) and len(self.dq0) != ne:
            raise OptionError("dq0", f"Perturbation.dq0 has {len(self.dq0)} entries, the arm has {ne} elastic "
                              "coordinates", f"{ne} elastic coordinates (n_e = {ne})")

    def initial_error(self, model: ArmModel) -> InitialError:
        """Initial joint and elastic errors resolved for ``model``'s sizes (n,), (ne,)."""
        n, ne = model.n, model.ne
        self.check_sizes(n, ne)
        if isinstance(self.dtheta0, tuple):
            dth = np.array(self.dtheta0)
        else:
            dth = np.full(n, float(self.dtheta0))
        if isinstance(self.dq0, tuple):
            dq = np.array(self.dq0)
        else:
            dq = np.zeros(ne)
            for sl in model.elastic_slices:
                dq[sl.start - n] = float(self.dq0)
        return InitialError(dth, dq)

    def noise(self, n_samples: int, n: int) -> "MeasurementNoise":
        """Pre-drawn uniform measurement noise for ``n_samples`` samples of ``n`` joints."""
        rng = np.random.default_rng(int(self.seed))
        a = rng.uniform(-1.0, 1.0, size=(n_samples, n)) * self.noise_theta
        b = rng.uniform(-1.0, 1.0, size=(n_samples, n)) * self.noise_dtheta
        return MeasurementNoise(a, b)


PRESETS = {"nominal": lambda seed=0: Perturbation(seed=seed), "paper": lambda seed=0: Perturbation.paper(seed=seed)}
"""Named perturbations (``preset -> factory(seed)``): the nominal plant and the paper's disturbed plant (Sec. 4.2)."""
