"""The planner registry: one spec class per planner kind, registered once, iterated by everything else.

A planner kind is a pydantic spec class (its ``[[planners]]`` keys, with a
``kind: Literal["..."]`` field) with a ``plan()`` method, registered with its
role by :func:`register_planner`::

    @register_planner(role="method")
    class MyPlanner(PlannerSpec):
        '''My joint trajectories (one line for the docs).'''

        kind: Literal["mine"]
        speed: float = 1.0

        def plan(self, problem: PlanProblem) -> PlannerResult:
            traj = quintic(problem.theta0, problem.thetaf, problem.tf)
            return PlannerResult.planned(traj)

The study schema's ``[[planners]]`` entries, the list of kinds and its "did
you mean", the task that plans, the closed-loop task (through
:meth:`PlannerSpec.desired_source`), the tables (``kind`` and ``role``
columns) and the report figures all come from this registry.

Roles (:data:`ROLES`, from :data:`flexopt.simulation.baselines.DESIRED_SOURCES`):
``"method"`` -- the planned trajectory goes through the backward recursion
(Eq. 11-12) and the feedforward of Eq. (10); ``"baseline"`` -- it is followed
with the rigid computed torque (Q_d = 0).  A baseline with another desired
source overrides :meth:`PlannerSpec.desired_source`.
"""

from __future__ import annotations

import importlib
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Callable, ClassVar

import numpy as np
from pydantic import SerializeAsAny, WrapValidator, field_validator
from pydantic_core import PydanticCustomError

from ...model.dynamics import ArmModel
from ...planners.result import PlannerResult
from ...simulation.baselines import ROLES, desired_source
from ..errors import Issue, did_you_mean
from ..specs import Named, tf_values

__all__ = ["PlannerSpec", "PlanProblem", "PlanNotApplicable", "PlannerEntry", "ROLES", "register_planner",
           "planner_kinds", "planner_class", "planner_from_data"]


@dataclass(frozen=True)
class PlanProblem:
    """What every plan function receives: the planning model, the motion (Eq. 6), t_f, the study's tolerances.

    ``rtol``, ``atol`` are the backward recursion's tolerances of the study
    (``[simulation]``); a planner that integrates Eq. (11) uses them.
    """

    model: ArmModel
    theta0: np.ndarray
    thetaf: np.ndarray
    tf: float
    rtol: float
    atol: float


class PlanNotApplicable(Exception):
    """Raised by ``plan()`` when the planner does not apply at this t_f (the plan is recorded as skipped)."""


class PlannerSpec(Named):
    """Base of every ``[[planners]]`` entry: ``name`` (default: the kind), ``tf`` (default: motion.tf).

    Subclasses declare ``kind: Literal["..."]``, their keys, and :meth:`plan`;
    :func:`register_planner` sets their :attr:`role`.
    """

    role: ClassVar[str] = ""
    bookkeeping: ClassVar[frozenset[str]] = frozenset({"name", "tf"})
    """Keys that do not change the plan (left out of :meth:`physics`, the task data and the cache key)."""

    tf: Any = None
    """Travelling times for this planner (default: motion.tf)."""

    @field_validator("tf", mode="before")
    @classmethod
    def _tf(cls, v):
        return tf_values(v, "tf")

    def plan(self, problem: PlanProblem) -> PlannerResult:
        """Plan the joint motion of ``problem``: a :class:`~flexopt.planners.result.PlannerResult`.

        Raise :class:`PlanNotApplicable` when the planner does not apply.
        """
        raise NotImplementedError(f"{type(self).__name__}.plan")

    def physics(self) -> dict:
        """The plain data that determines the plan (``kind`` included, :attr:`bookkeeping` left out)."""
        return self.model_dump(mode="json", exclude=set(self.bookkeeping))

    def cost_hint(self, n: int, ne: int) -> float:
        """Rough cost of one plan, in backward recursions, for ``n`` joints and ``ne`` modes (orders tasks, longest first).

        Not part of any result; the default is one recursion (a closed-form plan and its desired source).
        """
        return 1.0

    def variants(self) -> list["PlannerSpec"]:
        """Further plans of this entry that are planned but not simulated (e.g. Fig. 18's other m)."""
        return []

    def check(self, study, n: int, ne: int) -> list[Issue]:
        """Checks against the rest of the study (sizes against n, n_e; references); paths relative to the entry."""
        return []

    def desired_source(self, model: ArmModel, trajectory, rtol: float, atol: float):
        """The desired source the closed loop follows: the rule of the planner's role."""
        return desired_source(self.role, model, trajectory, rtol=rtol, atol=atol)


_REGISTRY: dict[str, type[PlannerSpec]] = {}


def _kind_of(cls: type[PlannerSpec]) -> str:
    field = cls.model_fields.get("kind")
    args = typing.get_args(field.annotation) if field is not None else ()
    if field is None or typing.get_origin(field.annotation) is not typing.Literal or len(args) != 1:
        raise TypeError(f"{cls.__name__} must declare its kind as `kind: Literal[\"<kind>\"]`")
    return str(args[0])


def register_planner(cls: type[PlannerSpec] | None = None, *, role: str) -> Callable:
    """Class decorator: register a :class:`PlannerSpec` subclass as the planner of its kind, with its role.

    Raises
    ------
    TypeError
        When the class is not a documented PlannerSpec with ``kind: Literal[...]`` and a ``plan`` method.
    ValueError
        For an unknown role, or a kind already registered by another class.
    """
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")

    def deco(c: type[PlannerSpec]) -> type[PlannerSpec]:
        if not (isinstance(c, type) and issubclass(c, PlannerSpec)):
            raise TypeError(f"register_planner decorates PlannerSpec subclasses, got {c!r}")
        kind = _kind_of(c)
        if c.plan is PlannerSpec.plan:
            raise TypeError(f"{c.__name__} must define plan(self, problem) -> PlannerResult")
        if not (c.__doc__ or "").strip():
            raise TypeError(f"{c.__name__} needs a docstring (it documents the planner kind)")
        old = _REGISTRY.get(kind)
        if old is not None and (old.__module__, old.__qualname__) != (c.__module__, c.__qualname__):
            raise ValueError(f"planner kind {kind!r} is already registered by {old.__module__}.{old.__qualname__}")
        c.role = role
        _REGISTRY[kind] = c
        return c

    return deco if cls is None else deco(cls)


def planner_kinds() -> tuple[str, ...]:
    """The registered planner kinds, in registration order."""
    return tuple(_REGISTRY)


def planner_class(kind: str, module: str | None = None) -> type[PlannerSpec]:
    """The spec class of ``kind``; ``module`` is imported first when the kind is not registered yet
    (a worker process that has not imported the module that registers it)."""
    if kind not in _REGISTRY and module:
        importlib.import_module(module)
    try:
        return _REGISTRY[kind]
    except KeyError:
        raise KeyError(f"unknown planner kind {kind!r}; registered: {', '.join(_REGISTRY)}") from None


def planner_from_data(data: dict, module: str | None = None) -> PlannerSpec:
    """A validated planner spec from its plain data (``physics()`` or a full dump)."""
    return planner_class(data["kind"], module).model_validate(data)


def _dispatch(value: Any, handler) -> PlannerSpec:
    """Validate a ``[[planners]]`` entry with the spec class of its ``kind`` (errors keep their key paths)."""
    if isinstance(value, PlannerSpec):
        return value
    if not isinstance(value, dict):
        return handler(value)  # the base model reports "must be a table"
    kinds = planner_kinds()
    if "kind" not in value:
        raise PydanticCustomError("planner_kind_missing", "missing required key 'kind'", {"kinds": ", ".join(kinds)})
    kind = value["kind"]
    if not isinstance(kind, str) or kind not in _REGISTRY:
        hint = did_you_mean(str(kind), kinds)
        raise PydanticCustomError("planner_kind_unknown", "unknown kind{hint}",
                                  {"hint": f"; did you mean {hint!r}?" if hint else "", "kinds": ", ".join(kinds),
                                   "tag": kind})
    return _REGISTRY[kind].model_validate(value)


PlannerEntry = Annotated[SerializeAsAny[PlannerSpec], WrapValidator(_dispatch)]
"""The type of a ``[[planners]]`` entry: validated by the registered class of its kind."""
