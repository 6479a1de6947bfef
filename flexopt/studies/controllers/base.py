"""The controller registry of the study layer: one :class:`ControllerSpec` class per ``kind``, and the gain
forms a stored run's gain is written in.

A controller kind is a pydantic class with ``kind: Literal["<kind>"]``, its ``[[controllers]]`` keys and a
``build(model, source, sample_period)`` returning an Eq. (13) gain: any object of the :class:`Gain`
protocol (``n``, ``at(t)``, ``sample(t_grid)``, as :class:`~flexopt.control.ConstantGain` and
:class:`~flexopt.control.ScheduledGain`), which the closed loop, the robustness part and the stability
checks use as it is.  :func:`register_controller` registers the class; the schema validates
``[controller]`` / ``[[controllers]]`` entries with the registered class of their kind (did-you-mean on
an unknown kind), the tasks rebuild it in any process (:func:`controller_from_data`, importing the module
that registers it), and ``flexopt export`` stores the gain through its registered *gain form*
(:func:`register_gain_form`: a name, ``to_data``, ``from_data`` and optionally the bounds of its rates).
"""

from __future__ import annotations

import importlib
import typing
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np
from pydantic import Field, SerializeAsAny, WrapValidator

from ..errors import Issue
from ..registry import kind_dispatcher, registered_kind
from ..specs import Named, OptionalSamplePeriod, RunSelector

__all__ = ["Gain", "ControllerSpec", "ControllerEntry", "register_controller", "controller_kinds", "controller_class",
           "controller_from_data", "GainForm", "register_gain_form", "gain_to_data", "gain_from_data", "gain_rates",
           "DEFAULT_KIND"]

DEFAULT_KIND = "constant"
"""The kind of a ``[controller]`` table without one (the paper's constant gains)."""


@runtime_checkable
class Gain(Protocol):
    """What the closed loop (Eq. 13) needs of a gain: its joints, its value at a time, its samples."""

    @property
    def n(self) -> int:
        """Number of joints."""

    def at(self, t: float):
        """``(Kp, Kd)`` at time ``t`` (:class:`~flexopt.control.GainAt`)."""

    def sample(self, t_grid):
        """``Kp``, ``Kd`` of shape (len(t_grid), n) (:class:`~flexopt.control.GainSamples`)."""


class ControllerSpec(Named):
    """Base of a controller kind: ``name``, ``runs`` (where it is used) and its own ``sample_period``."""

    bookkeeping: ClassVar[frozenset[str]] = frozenset({"name", "runs", "sample_period", "loop"})

    kind: str
    sample_period: OptionalSamplePeriod = None
    """Controller period for this controller's runs (default: simulation.sample_period)."""
    loop: Literal["ideal", "testbed"] | None = None
    """The declared loop of this controller's runs (default: the [simulation] section's own): the same
    controller on the ideal and on the testbed loop is two entries."""
    runs: list[RunSelector] = Field(default_factory=list, max_length=64)
    """Where the controller is used (default: every planner x t_f x scenario)."""

    def build(self, model, source, sample_period: float | None) -> Gain:
        """The Eq. (13) gain of this controller for one desired source (``sample_period``: None = continuous)."""
        raise NotImplementedError

    def build_for_plan(self, model, source, sample_period: float | None, planned_gain: dict | None = None) -> Gain:
        """The gain for one plan: :meth:`build` (``planned_gain``, the gains a plan was shaped for, is used by
        the kinds that can reuse them, e.g. ``designed``)."""
        return self.build(model, source, sample_period)

    def build_law(self, model, source, options, planned_gain: dict | None = None) -> Gain:
        """The law for one plan on the declared loop (``options``: its SimulationOptions): :meth:`build_for_plan`
        at the loop's period; the kinds that use the loop's delay, gauges or friction override it."""
        return self.build_for_plan(model, source, options.sample_period, planned_gain)

    def check(self, study, n: int) -> list[Issue]:
        """Checks against the rest of the study (sizes against the n joints); paths relative to the entry."""
        return []

    def applies(self, planner: str, tf: float, scenario: str) -> bool:
        """Whether this controller runs the closed loop of (planner, t_f, scenario)."""
        return not self.runs or any(r.matches(planner, tf, scenario) for r in self.runs)

    def physics(self) -> dict:
        """The options that determine the gains (``kind`` included; not the name, the selection or the period)."""
        return self.model_dump(mode="json", exclude=set(self.bookkeeping))


_REGISTRY: dict[str, type[ControllerSpec]] = {}


def register_controller(cls: type[ControllerSpec]) -> type[ControllerSpec]:
    """Class decorator: register a :class:`ControllerSpec` subclass as the controller of its kind.

    Raises
    ------
    TypeError
        When the class is not a documented ControllerSpec with ``kind: Literal[...]`` and a ``build`` method.
    ValueError
        For a kind already registered by another class.
    """
    kind = registered_kind(cls, ControllerSpec, _REGISTRY, "controller", "build",
                           "build(self, model, source, sample_period) -> Gain")
    _REGISTRY[kind] = cls
    return cls


def controller_kinds() -> tuple[str, ...]:
    """The registered controller kinds, in registration order."""
    return tuple(_REGISTRY)


def controller_class(kind: str, module: str | None = None) -> type[ControllerSpec]:
    """The spec class of ``kind``; ``module`` is imported first when the kind is not registered yet (a worker
    process that has not imported the module that registers it)."""
    if kind not in _REGISTRY and module:
        importlib.import_module(module)
    if kind not in _REGISTRY:
        raise KeyError(f"unknown controller kind {kind!r}; registered: {', '.join(_REGISTRY)}")
    return _REGISTRY[kind]


def controller_from_data(data: dict, module: str | None = None) -> ControllerSpec:
    """A validated controller spec from its plain data (``physics()`` or a full dump)."""
    return controller_class(data["kind"], module).model_validate(data)


ControllerEntry = typing.Annotated[SerializeAsAny[ControllerSpec],
                                   WrapValidator(kind_dispatcher(_REGISTRY, ControllerSpec, "controller", DEFAULT_KIND))]
"""The type of a ``[controller]`` / ``[[controllers]]`` entry: validated by the registered class of its kind."""


# ----------------------------------------------------------------------------- gain forms (stored gains)
@dataclass(frozen=True)
class GainForm:
    """How a gain class is stored in a run's export record: ``to_data(gain) -> dict``, ``from_data(dict)``,
    and ``rates(gain, t, n) -> (dKp, dKd)`` bounds of its rates on the grid (the export's continuity check;
    default: the steepest finite difference of its samples)."""

    name: str
    cls: type
    to_data: Callable[[Any], dict]
    from_data: Callable[[dict], Any]
    rates: Callable[[Any, np.ndarray, int], tuple[np.ndarray, np.ndarray]] | None = None


_FORMS: dict[str, GainForm] = {}


def register_gain_form(name: str, cls: type, *, to_data: Callable[[Any], dict], from_data: Callable[[dict], Any],
                       rates: Callable | None = None) -> GainForm:
    """Register how gains of class ``cls`` are stored (``{"kind": name, **to_data(gain)}``) and read back."""
    old = _FORMS[name] if name in _FORMS else None
    if old is not None and old.cls.__qualname__ != cls.__qualname__:
        raise ValueError(f"gain form {name!r} is already registered for {old.cls.__qualname__}")
    form = GainForm(name, cls, to_data, from_data, rates)
    _FORMS[name] = form
    return form


def _form_of(gain) -> GainForm:
    for form in _FORMS.values():
        if type(gain) is form.cls:
            return form
    raise TypeError(f"no plain-data form for a gain of type {type(gain).__name__} (register_gain_form)")


def gain_to_data(gain) -> dict:
    """A gain as plain data: ``{"kind": <form name>, ...}`` (its registered :class:`GainForm`)."""
    return {"kind": _form_of(gain).name, **_form_of(gain).to_data(gain)}


def gain_from_data(d: dict):
    """Inverse of :func:`gain_to_data`."""
    if d["kind"] not in _FORMS:
        raise ValueError(f"unknown gain kind {d['kind']!r}; registered: {', '.join(_FORMS)}")
    return _FORMS[d["kind"]].from_data(d)


def gain_rates(gain, t: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of dKp/dt and dKd/dt on the grid ``t`` ((len(t), n) each): the gain form's own, else the steepest
    finite difference of the gain's samples on ``t``."""
    form = _form_of(gain)
    if form.rates is not None:
        return form.rates(gain, t, n)
    if t.size < 2:
        z = np.zeros((t.size, n))
        return z, z.copy()
    g = gain.sample(t)
    out = []
    for K in (g.Kp, g.Kd):
        K = np.broadcast_to(np.asarray(K, float), (t.size, n))
        slope = np.max(np.abs(np.diff(K, axis=0) / np.diff(t)[:, None]), axis=0)
        out.append(np.broadcast_to(slope, (t.size, n)).copy())
    return out[0], out[1]
