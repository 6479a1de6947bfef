"""The plant parameters, declared once: what each one is (name, label, unit), its domain (the range rule),
its default sensitivity range, and how it changes the plant (its setter on a
:class:`~flexopt.simulation.Perturbation`, which :meth:`Perturbation.apply` turns into the arm).

Every use reads this registry: the sensitivity curves and the Monte Carlo draws
(:mod:`flexopt.simulation.robustness`, ``[robustness]``), the robust planners' ensembles
(:meth:`flexopt.planners.robust.Ensemble.from_ranges`: the kinds with ``ensemble=True``) and the
identification (:mod:`flexopt.simulation.identification`: the kinds with an ``identify`` name).  A new
parameter is one :class:`ParameterKind` entry, :func:`register_parameter` (a Perturbation field it sets,
or a setter of its own).

=================  =========================================================
``m_tip_scale``    factor on the tip masses (per link: ``m_tip_scale[k]``)
``EI_scale``       factor on EI (``EI_scale[k]``)
``J_tip_scale``    factor on the tip inertias (``J_tip_scale[k]``)
``payload_scale``  factor on the payload: the last tip mass AND inertia
``payload_mass``   kg added at the last tip;  ``payload_inertia``: kg m^2
``plant_damping``  modal damping ratio of every mode
``dtheta0``        initial joint errors (rad; Monte Carlo: one draw per joint)
``dq0``            initial elastic coordinates (one draw per coordinate)
``dq0_first_mode`` first mode of each link (one draw per link)
``noise``          half-width of the angle and velocity noise (and
                   ``noise_theta``, ``noise_dtheta`` separately)
=================  =========================================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Literal

import numpy as np

from ..diagnostics import OptionError
from ..model.links import Arm
from .perturbation import DAMPING_RANGE, Perturbation, per_link

__all__ = ["ParameterKind", "PlantParameter", "PARAMETER_KINDS", "plant_parameter", "register_parameter",
           "FRICTION_KINDS", "IDENTIFIABLE",
           "ensemble_parameters", "identifiable", "DEFAULT_RANGE"]

#: default range of a scale factor's sensitivity curve
DEFAULT_RANGE = (0.6, 1.4)


def _replaced(pert: Perturbation, changes: dict[str, Any]) -> Perturbation:
    """``dataclasses.replace`` with fields named at run time (checked by Perturbation itself)."""
    return replace(pert, **changes)


def _scale_setter(name: str):
    def set_(pert: Perturbation, value, link: int | None, arm: Arm) -> Perturbation:
        if link is None:
            return _replaced(pert, {name: float(value)})
        vals = list(per_link(getattr(pert, name), arm.n))
        vals[link - 1] = float(value)
        return _replaced(pert, {name: tuple(vals)})
    return set_


def _scale_getter(name: str):
    def get(pert: Perturbation, link: int | None, arm: Arm) -> float:
        vals = per_link(getattr(pert, name), arm.n)
        if link is not None:
            return float(vals[link - 1])
        if len(set(vals)) > 1:
            raise OptionError(name, f"the base plant has one {name} per link {vals}: name one link, "
                              f"e.g. {name}[1]", f"{name}[k], k = 1..{arm.n}")
        return float(vals[0])
    return get


def _field_setter(*names: str):
    def set_(pert: Perturbation, value, link: int | None, arm: Arm) -> Perturbation:
        return _replaced(pert, {n: float(value) for n in names})
    return set_


def _field_getter(name: str):
    def get(pert: Perturbation, link: int | None, arm: Arm) -> float:
        return float(getattr(pert, name))
    return get


def _damping_getter(pert: Perturbation, link: int | None, arm: Arm) -> float:
    return float(pert.plant_damping) if pert.plant_damping is not None else float(arm.links[0].damping_ratio)


def _first_mode_offsets(arm: Arm) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(arm.modes)[:-1]]).astype(int)


def _joint_vector(pert: Perturbation, arm: Arm) -> np.ndarray:
    v = pert.dtheta0
    return np.array(v, float) if isinstance(v, tuple) else np.full(arm.n, float(v))


def _coordinate_vector(pert: Perturbation, arm: Arm) -> np.ndarray:
    v = pert.dq0
    if isinstance(v, tuple):
        return np.array(v, float)
    out = np.zeros(arm.n_elastic)
    out[_first_mode_offsets(arm)] = float(v)
    return out


def _vector_setter(kind: str):
    def set_(pert: Perturbation, value, link: int | None, arm: Arm) -> Perturbation:
        value = np.atleast_1d(np.asarray(value, float))
        if kind == "dtheta0":
            vec = _joint_vector(pert, arm)
            idx = np.arange(arm.n)
        elif kind == "dq0":
            vec = _coordinate_vector(pert, arm)
            idx = np.arange(arm.n_elastic)
        else:  # dq0_first_mode: the first mode of each link
            vec = _coordinate_vector(pert, arm)
            idx = _first_mode_offsets(arm)
        if link is not None:
            idx = idx[[link - 1]]
        vec[idx] = value if value.size == idx.size else value[0]
        name = "dtheta0" if kind == "dtheta0" else "dq0"
        return _replaced(pert, {name: tuple(float(x) for x in vec)})
    return set_


def _vector_getter(kind: str):
    def get(pert: Perturbation, link: int | None, arm: Arm) -> float:
        vec = _joint_vector(pert, arm) if kind == "dtheta0" else _coordinate_vector(pert, arm)
        idx = np.arange(vec.size) if kind != "dq0_first_mode" else _first_mode_offsets(arm)
        if link is not None:
            return float(vec[idx[link - 1]])
        vals = vec[idx]
        if np.ptp(vals) > 0:
            raise OptionError(kind, f"the base plant's {kind} differs between entries: name one, e.g. {kind}[1]")
        return float(vals[0])
    return get


@dataclass(frozen=True)
class ParameterKind:
    """A kind of plant parameter: what it sets in a :class:`Perturbation`, its domain and its defaults.

    Attributes
    ----------
    name, label, unit : str
        Key (as in study files), axis label, unit ("" for factors).
    index : {None, "links", "joints", "coordinates"}
        What an index ``name[k]`` (1-based) names; None: the kind takes no index.
    vector : bool
        Without an index the value is a vector over ``index`` (``dtheta0``: one
        per joint; a Monte Carlo draws each entry independently); otherwise one
        number (a scale factor without an index applies to every link).
    low, high : float
        Domain; ``low_open``/``high_open`` exclude the end point.
    default_range : tuple or None
        Range of a sensitivity curve when the study gives none (None: the
        range must be declared).
    sensitivity : bool
        Usable as a sensitivity-curve parameter.
    ensemble : bool
        Usable in a robust planner's ensemble (``ranges``; one number per plant, no index).
    identify : str or None
        Its name in the run-to-run identification (``[adapt] identify``), None when not identifiable.
    """

    name: str
    label: str
    unit: str
    index: Literal["links", "joints", "coordinates"] | None
    vector: bool
    low: float
    high: float
    low_open: bool
    high_open: bool
    default_range: tuple[float, float] | None
    sensitivity: bool
    setter: Callable = field(repr=False, compare=False)
    getter: Callable = field(repr=False, compare=False)
    ensemble: bool = False
    identify: str | None = None

    def contains(self, v: float) -> bool:
        """Whether ``v`` is in the parameter's domain."""
        v = float(v)
        lo_ok = v > self.low if self.low_open else v >= self.low
        hi_ok = v < self.high if self.high_open else v <= self.high
        return bool(np.isfinite(v) and lo_ok and hi_ok)

    def domain_text(self) -> str:
        """The domain as text, e.g. "(0, inf)"."""
        return f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"


def _kind(name, label, unit, index, vector, low, high, low_open, high_open, default_range, sensitivity,
          setter, getter, **more) -> ParameterKind:
    return ParameterKind(name, label, unit, index, vector, low, high, low_open, high_open, default_range,
                         sensitivity, setter, getter, **more)


_INF = float("inf")
PARAMETER_KINDS: dict[str, ParameterKind] = {k.name: k for k in (
    _kind("m_tip_scale", "tip-mass scale", "", "links", False, 0.0, _INF, True, True, DEFAULT_RANGE, True,
          _scale_setter("m_tip_scale"), _scale_getter("m_tip_scale"), ensemble=True, identify="m_tip"),
    _kind("EI_scale", "EI scale", "", "links", False, 0.0, _INF, True, True, DEFAULT_RANGE, True,
          _scale_setter("EI_scale"), _scale_getter("EI_scale"), ensemble=True, identify="EI"),
    _kind("J_tip_scale", "tip-inertia scale", "", "links", False, 0.0, _INF, True, True, DEFAULT_RANGE, True,
          _scale_setter("J_tip_scale"), _scale_getter("J_tip_scale")),
    _kind("payload_scale", "payload scale (last tip mass and inertia)", "", None, False, 0.0, _INF, False, True,
          DEFAULT_RANGE, True, _field_setter("payload_scale"), _field_getter("payload_scale")),
    _kind("payload_mass", "added payload mass", "kg", None, False, 0.0, _INF, False, True, None, True,
          _field_setter("payload_mass"), _field_getter("payload_mass")),
    _kind("payload_inertia", "added payload inertia", "kg m²", None, False, 0.0, _INF, False, True, None, True,
          _field_setter("payload_inertia"), _field_getter("payload_inertia")),
    _kind("plant_damping", "modal damping ratio", "", None, False, DAMPING_RANGE[0], DAMPING_RANGE[1], False, True,
          (0.0, 0.05), True, _field_setter("plant_damping"), _damping_getter, ensemble=True, identify="damping"),
    _kind("dtheta0", "initial joint error", "rad", "joints", True, -_INF, _INF, True, True, None, False,
          _vector_setter("dtheta0"), _vector_getter("dtheta0")),
    _kind("dq0", "initial elastic coordinate", "", "coordinates", True, -_INF, _INF, True, True, None, False,
          _vector_setter("dq0"), _vector_getter("dq0")),
    _kind("dq0_first_mode", "initial first-mode coordinate", "", "links", True, -_INF, _INF, True, True, None,
          False, _vector_setter("dq0_first_mode"), _vector_getter("dq0_first_mode")),
    _kind("noise", "measurement noise half-width", "rad, rad/s", None, False, 0.0, _INF, False, True, None,
          False, _field_setter("noise_theta", "noise_dtheta"), _field_getter("noise_theta")),
    _kind("noise_theta", "angle noise half-width", "rad", None, False, 0.0, _INF, False, True, None, False,
          _field_setter("noise_theta"), _field_getter("noise_theta")),
    _kind("noise_dtheta", "velocity noise half-width", "rad/s", None, False, 0.0, _INF, False, True, None, False,
          _field_setter("noise_dtheta"), _field_getter("noise_dtheta")),
)}
"""The plant parameters of sensitivity curves, Monte Carlo draws, ensembles and identification (see the module
docstring); extended by :func:`register_parameter`."""


def register_parameter(kind: ParameterKind) -> ParameterKind:
    """Add a plant parameter (one entry): every use that reads :data:`PARAMETER_KINDS` follows.

    Raises
    ------
    ValueError
        For a name already registered with another definition, or a name that is not an identifier.
    """
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", kind.name):
        raise ValueError(f"a parameter name is an identifier, got {kind.name!r}")
    old = PARAMETER_KINDS[kind.name] if kind.name in PARAMETER_KINDS else None
    if old is not None and old != kind:
        raise ValueError(f"plant parameter {kind.name!r} is already registered")
    PARAMETER_KINDS[kind.name] = kind
    return kind


def ensemble_parameters() -> tuple[str, ...]:
    """The parameters a robust ensemble may range over (``ensemble=True``), in registration order."""
    return tuple(k.name for k in PARAMETER_KINDS.values() if k.ensemble)


def identifiable() -> dict[str, ParameterKind]:
    """Identification name -> parameter kind (``identify`` set), in registration order."""
    return {k.identify: k for k in PARAMETER_KINDS.values() if k.identify is not None}


FRICTION_KINDS = ("viscous", "coulomb")
"""The joint friction of the plant's actuators (:class:`~flexopt.model.links.Actuator`): identified as absolute
values per joint (N m s/rad, N m), not scales (a nominal model usually has none)."""
IDENTIFIABLE = tuple(identifiable()) + FRICTION_KINDS
"""What can be identified (:mod:`~flexopt.simulation.identification`): the plant parameters with an ``identify``
name (the tip-mass scales, the EI scales, the plant's modal damping ratio), then the joint friction."""

_NAME = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


@dataclass(frozen=True)
class PlantParameter:
    """One plant parameter, resolved: its kind and, for a per-link kind, the link (joint, coordinate), 1-based."""

    kind: ParameterKind
    link: int | None = None

    @property
    def name(self) -> str:
        """As written in study files and tables: ``"EI_scale"``, ``"m_tip_scale[2]"``."""
        return self.kind.name + (f"[{self.link}]" if self.link is not None else "")

    @property
    def label(self) -> str:
        """Axis label, with the link (joint, coordinate) and the unit."""
        where = "" if self.link is None or self.kind.index is None else f" ({self.kind.index[:-1]} {self.link})"
        return self.kind.label + where + (f" [{self.kind.unit}]" if self.kind.unit else "")

    def _count(self, arm: Arm) -> int:
        return {"joints": arm.n, "links": arm.n, "coordinates": arm.n_elastic, None: 1}[self.kind.index]

    @property
    def scalar(self) -> bool:
        """One number per plant (an indexed parameter, or a kind that is not a vector)."""
        return self.link is not None or not self.kind.vector

    def size(self, arm: Arm) -> int:
        """Values per plant in a Monte Carlo draw."""
        return 1 if self.scalar else self._count(arm)

    def columns(self, arm: Arm) -> list[str]:
        """Column names of its drawn values (``name``, or ``name[1]``, ``name[2]``, ... for a vector)."""
        if self.scalar:
            return [self.name]
        return [f"{self.name}[{i}]" for i in range(1, self.size(arm) + 1)]

    def check(self, arm: Arm) -> None:
        """Raise OptionError when the index does not fit the arm."""
        if self.link is None or self.kind.index is None:
            return
        count = self._count(arm)
        if not 1 <= self.link <= count:
            what = {"joints": "joints", "links": "links", "coordinates": "elastic coordinates"}[self.kind.index]
            raise OptionError(self.kind.name, f"{self.name}: the arm has {count} {what}",
                              f"{self.kind.name}[k] with k = 1..{count}")

    def nominal(self, base: Perturbation, arm: Arm) -> float:
        """The base plant's value (a sensitivity curve's centre)."""
        return self.kind.getter(base, self.link, arm)

    def apply(self, base: Perturbation, value, arm: Arm) -> Perturbation:
        """``base`` with this parameter set to ``value`` (one number, or ``size`` numbers for a vector)."""
        vals = np.atleast_1d(np.asarray(value, float))
        bad = [v for v in vals if not self.kind.contains(v)]
        if bad:
            raise OptionError(self.kind.name, f"{self.name} = {bad[0]!r} is outside its domain "
                              f"{self.kind.domain_text()}", f"values in {self.kind.domain_text()}")
        if self.scalar:
            if vals.size != 1:
                raise OptionError(self.kind.name, f"{self.name} takes one value per plant, got {vals.size}")
            return self.kind.setter(base, float(vals[0]), self.link, arm)
        return self.kind.setter(base, vals, None, arm)


def plant_parameter(name: str, arm: Arm | None = None, sensitivity: bool = False) -> PlantParameter:
    """Resolve a parameter name (``"EI_scale"``, ``"m_tip_scale[2]"``); OptionError naming it when unknown.

    ``arm`` checks the index; ``sensitivity`` requires a sensitivity parameter.
    """
    _E = OptionError
    m = _NAME.match(str(name))
    kinds = [k for k, v in PARAMETER_KINDS.items() if v.sensitivity or not sensitivity]
    if m is None or m.group(1) not in PARAMETER_KINDS:
        import difflib

        base = m.group(1) if m else str(name)
        hint = difflib.get_close_matches(base, kinds, n=1, cutoff=0.6)
        raise _E("parameter", f"unknown plant parameter {name!r}" + (f"; did you mean {hint[0]!r}?" if hint else ""),
                 "one of: " + ", ".join(kinds) + " (per link: name[k])")
    kind = PARAMETER_KINDS[m.group(1)]
    if sensitivity and not kind.sensitivity:
        raise _E("parameter", f"{kind.name} is not a sensitivity parameter (a Monte Carlo parameter only)",
                 "one of: " + ", ".join(kinds))
    link = int(m.group(2)) if m.group(2) is not None else None
    if link is not None and kind.index is None:
        raise _E("parameter", f"{kind.name} takes no index (it is one value for the plant)", kind.name)
    p = PlantParameter(kind, link)
    if arm is not None:
        p.check(arm)
    return p


