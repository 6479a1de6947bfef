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

Roles (:data:`ROLES`, :data:`flexopt.simulation.roles.ROLES`; their rules :data:`flexopt.simulation.baselines.DESIRED_SOURCES`):
``"method"`` -- the planned trajectory goes through the backward recursion
(Eq. 11-12) and the feedforward of Eq. (10); ``"baseline"`` -- it is followed
with the rigid computed torque (Q_d = 0).  A baseline with another desired
source overrides :meth:`PlannerSpec.desired_source`.

The study's own roles (:data:`STUDY_ROLES`): an entry may say ``study_role = "method"`` (the plan the study
is about: the one the remedies compare torques with and the report's headline marks) or ``study_role =
"baseline"`` (the reference of the headline's ratios), at most one entry each (:func:`study_role_issues`, the
schema's rule).  Without one, the method is the first entry of role "method" and the baseline the first of
role "baseline", in the study's order (never guessed from a name).  Bookkeeping: it changes no plan.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Callable, ClassVar, Literal

from pydantic import SerializeAsAny, WrapValidator

from ...simulation.roles import ROLES
from ..errors import Issue, did_you_mean
from ..registry import kind_dispatcher, registered_kind
from ..roles import STUDY_ROLES, study_planner
from ..specs import Named, TfList, Unit

if TYPE_CHECKING:  # annotations only: the registry is read without loading the physics (``flexopt validate``)
    import numpy as np

    from ...model.dynamics import ArmModel
    from ...planners.result import PlannerResult

__all__ = ["PlannerSpec", "PlanProblem", "PlanNotApplicable", "PlannerEntry", "ROLES", "register_planner",
           "planner_kinds", "planner_class", "planner_from_data", "STUDY_ROLES", "study_role_issues",
           "study_planner"]




@dataclass(frozen=True)
class PlanProblem:
    """What every plan function receives: the planning model, the motion (Eq. 6), t_f, the study's tolerances.

    ``rtol``, ``atol`` are the backward recursion's tolerances of the study
    (``[simulation]``); a planner that integrates Eq. (11) uses them.
    ``limits`` is the study's ``[limits]`` (a :class:`~flexopt.control.limits.JointLimits`)
    for a planner that plans within limits (:attr:`PlannerSpec.uses_limits`), else None.
    """

    model: ArmModel
    theta0: np.ndarray
    thetaf: np.ndarray
    tf: float
    rtol: float
    atol: float
    limits: Any = None


class PlanNotApplicable(Exception):
    """Raised by ``plan()`` when the planner does not apply at this t_f (the plan is recorded as skipped)."""


class PlannerSpec(Named):
    """Base of every ``[[planners]]`` entry: ``name`` (default: the kind), ``tf`` (default: motion.tf).

    Subclasses declare ``kind: Literal["..."]``, their keys, and :meth:`plan`;
    :func:`register_planner` sets their :attr:`role`.
    """

    role: ClassVar[str] = ""
    bookkeeping: ClassVar[frozenset[str]] = frozenset({"name", "tf", "study_role"})
    """Keys that do not change the plan (left out of :meth:`physics`, the task data and the cache key)."""

    tf: Annotated[TfList, Unit("s")] = None
    """Travelling times for this planner (default: motion.tf)."""

    study_role: Literal["method", "baseline"] | None = None
    """This entry is the study's method (``"method"``) or the headline's baseline (``"baseline"``); at most one
    entry each (see :data:`STUDY_ROLES`)."""

    def plan(self, problem: PlanProblem) -> PlannerResult:
        """Plan the joint motion of ``problem``: a :class:`~flexopt.planners.result.PlannerResult`.

        Raise :class:`PlanNotApplicable` when the planner does not apply.
        """
        raise NotImplementedError(f"{type(self).__name__}.plan")

    @property
    def uses_limits(self) -> bool:
        """True when the plan depends on the study's ``[limits]`` (then part of the plan's task and cache key)."""
        return bool(getattr(self, "constrained", False))

    def physics(self) -> dict:
        """The plain data that determines the plan (``kind`` included, :attr:`bookkeeping` left out)."""
        return self.model_dump(mode="json", exclude=set(self.bookkeeping) | {"study_role"})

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

    def cross_check_partner(self, study, expected: str) -> tuple["PlannerSpec | None", list[Issue]]:
        """The planner its ``cross_check`` names, or None and the issue at ``cross_check`` (``expected``: what
        the partner should be); also for a planner without one (None, no issue)."""
        name = getattr(self, "cross_check", None)
        if name is None:
            return None, []
        partner = next((q for q in study.planners if q.label == name), None)
        if partner is not None and partner is not self:
            return partner, []
        hint = did_you_mean(name, [q.label for q in study.planners if q.label != self.label])
        return None, [Issue("cross_check", "no other planner of this name" + (f"; did you mean {hint!r}?" if hint else ""),
                            name, expected)]

    def common_tf_issues(self, study, partner: "PlannerSpec") -> list[Issue]:
        """The issue at ``cross_check`` when the partner runs at no t_f of this planner."""
        if set(study.planner_tfs(partner)) & set(study.planner_tfs(self)):
            return []
        return [Issue("cross_check", f"planner {partner.label!r} runs at no t_f of this planner",
                      getattr(self, "cross_check", None), "a common t_f")]

    def desired_source(self, model: ArmModel, trajectory, rtol: float, atol: float):
        """The desired source the closed loop follows: the rule of the planner's role."""
        from ...simulation.baselines import desired_source

        return desired_source(self.role, model, trajectory, rtol=rtol, atol=atol)


def study_role_issues(planners) -> list[Issue]:
    """The schema's rule on ``study_role``: at most one ``[[planners]]`` entry per value (issues at the later ones)."""
    issues: list[Issue] = []
    first: dict[str, int] = {}
    for i, p in enumerate(planners):
        if p.study_role is None:
            continue
        if p.study_role in first:
            issues.append(Issue(f"planners[{i}].study_role", f"a second planner with study_role = {p.study_role!r} "
                                f"(also planners[{first[p.study_role]}])", p.study_role,
                                f"at most one {p.study_role!r} entry"))
        first.setdefault(p.study_role, i)
    return issues


_REGISTRY: dict[str, type[PlannerSpec]] = {}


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
        kind = registered_kind(c, PlannerSpec, _REGISTRY, "planner", "plan", "plan(self, problem) -> PlannerResult")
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


PlannerEntry = Annotated[SerializeAsAny[PlannerSpec], WrapValidator(kind_dispatcher(_REGISTRY, PlannerSpec, "planner"))]
"""The type of a ``[[planners]]`` entry: validated by the registered class of its kind."""
