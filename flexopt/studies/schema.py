"""Study files: a typed, validated TOML schema (pydantic v2, one model per section).

A study names an arm, a rest-to-rest motion (Eq. 6), the joint-trajectory
planners to compare (quintic of Sec. 3.2, the optimal Eq. (15)-(16) polynomial,
collocation, two baselines), the Eq. (13) controller, the simulation options,
perturbation scenarios (Sec. 4.2), a t_f sweep (Fig. 3) and the report.

Controllers.  One ``[controller]`` table (every run uses it), or a
``[[controllers]]`` list: each entry has a ``name`` (default: its kind), a
``kind`` (``constant`` gains, or the ``scheduled`` k(t)[I, ratio I] of Figs. 4
and 25), an optional ``sample_period`` overriding ``simulation.sample_period``
for its runs, and optional ``runs`` selectors (``planner``, ``tf``,
``scenario``, each a value or a list) naming the planner x t_f x scenario runs
it drives (default: all of them)::

    [[controllers]]
    name = "paper"
    kind = "constant"

    [[controllers]]
    name = "scheduled"
    kind = "scheduled"
    sample_period = 1e-4
    runs = [{ planner = "quintic", tf = 5.0, scenario = "nominal" }]

Every run must be driven by at least one controller; ``sweep.controller``
names the one of the sweep's closed loops (default: the first).

Every section forbids unknown keys.  :func:`load_study` reads a file and
either returns a :class:`LoadedStudy` or raises
:class:`~flexopt.studies.errors.StudyError` naming the file, the key path, the
value and what was expected.  Checks that involve several sections (vector
lengths against the number of links, planner names used by the sweep, ...)
are in :func:`check_study`.

Example
-------
>>> text = '''
... [arm]
... preset = "table1"
... [motion]
... theta0 = [0.0, 0.0]
... thetaf = [1.5707963, 1.5707963]
... tf = 5.0
... [[planners]]
... kind = "quintic"
... '''
>>> study = parse_study(text, "example.toml").study
>>> study.planners[0].label
'quintic'
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import MISSING, Issue, StudyError, did_you_mean, format_path

__all__ = [
    "LinkSpec", "ArmSpec", "MotionSpec", "QuinticPlanner", "OptimalPlanner", "CollocationPlanner",
    "RigidPlanner", "ShapedPlanner", "PlannerSpec", "ConstantController", "ScheduledController", "ControllerSpec",
    "RunSelector", "CONTROLLER_KINDS",
    "SimulationSpec", "ScenarioSpec", "TfGrid", "SweepSpec", "ReportSpec", "Study", "LoadedStudy",
    "PLANNER_KINDS", "load_study", "parse_study", "check_study", "parse_tf_grid", "spec_hash",
]

PLANNER_KINDS = ("quintic", "optimal", "collocation", "rigid", "shaped")
OPTIMIZERS = ("nelder-mead", "l-bfgs-b", "slsqp", "least-squares")
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+\-]{0,47}$")
MAX_MODES = 6
MAX_GRID = 2000

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]


def _check_name(v, what: str = "a name"):
    """Names used in file names and tables: letters, digits, '_', '.', '+', '-' (max 48)."""
    if v is not None and not NAME_RE.match(v):
        raise ValueError(f"{what} must start with a letter or digit and use only letters, digits, "
                         "'_', '.', '+', '-' (at most 48 characters)")
    return v


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


# ----------------------------------------------------------------------------- helpers
def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _float_list(v: Any, what: str, *, positive: bool = False, nonneg: bool = False,
                allow_scalar: bool = False) -> list[float] | float:
    """Validate a number or a list of numbers (used where TOML allows either)."""
    if allow_scalar and isinstance(v, (int, float)) and not isinstance(v, bool):
        vals, scalar = [v], True
    elif isinstance(v, list) and v:
        vals, scalar = v, False
    else:
        raise ValueError(f"{what} must be {'a number or ' if allow_scalar else ''}a non-empty list of numbers")
    for i, x in enumerate(vals):
        where = "" if scalar else f" entry {i} ({x!r})"
        if not _is_number(x):
            raise ValueError(f"{what}{where} must be a finite number")
        if positive and x <= 0:
            raise ValueError(f"{what}{where} must be > 0")
        if nonneg and x < 0:
            raise ValueError(f"{what}{where} must be >= 0")
    out = [float(x) for x in vals]
    return out[0] if scalar else out


def _weight(v: Any, what: str) -> str | list[float]:
    if v == "identity":
        return "identity"
    if isinstance(v, str):
        raise ValueError(f'{what} must be "identity" or a list of positive diagonal entries')
    return _float_list(v, what, positive=True)


def _tf_values(v: Any, what: str) -> list[float] | None:
    if v is None:
        return None
    vals = _float_list(v, what, positive=True, allow_scalar=True)
    return [vals] if isinstance(vals, float) else vals


# ----------------------------------------------------------------------------- [arm]
class LinkSpec(_Section):
    """One ``[[arm.links]]`` entry (Table 1 columns, SI units)."""

    length: Pos
    rho: Pos
    EI: Pos
    m_tip: NonNeg = 0.0
    J_tip: NonNeg = 0.0
    J_hub: NonNeg = 0.0


class ArmSpec(_Section):
    """``[arm]``: a preset name or explicit links, the modes per link, damping (Remark 2), gravity."""

    preset: str | None = None
    links: list[LinkSpec] | None = Field(default=None, min_length=1, max_length=4)
    modes: Any = 2
    damping: Annotated[float, Field(ge=0, lt=1)] = 0.0
    gravity: NonNeg = 0.0
    boundary_loads: Literal["own", "distal"] = "own"
    name: str | None = None

    @field_validator("preset")
    @classmethod
    def _known_preset(cls, v):
        from ..model.links import PRESETS

        if v is not None and v not in PRESETS:
            hint = did_you_mean(v, PRESETS)
            raise ValueError(f"unknown arm preset {v!r}; known presets: {', '.join(sorted(PRESETS))}"
                             + (f"; did you mean {hint!r}?" if hint else ""))
        return v

    @field_validator("modes", mode="before")
    @classmethod
    def _modes(cls, v):
        vals = v if isinstance(v, list) else [v]
        if not vals:
            raise ValueError("modes must be an integer >= 1 or a list of them, one per link")
        for x in vals:
            if isinstance(x, bool) or not isinstance(x, int):
                raise ValueError(f"modes must be integers, got {x!r}")
            if not 1 <= x <= MAX_MODES:
                raise ValueError(f"modes per link must be between 1 and {MAX_MODES}, got {x}")
        return v

    @model_validator(mode="after")
    def _one_source(self):
        if (self.preset is None) == (self.links is None):
            raise ValueError('give exactly one of arm.preset (e.g. "table1") or [[arm.links]]')
        return self

    @property
    def n_links(self) -> int:
        """Number of links n."""
        if self.links is not None:
            return len(self.links)
        from ..model.links import preset

        return preset(self.preset).n

    def modes_tuple(self) -> tuple[int, ...]:
        """Modes per link (m_1, ..., m_n)."""
        return tuple(self.modes) if isinstance(self.modes, list) else (int(self.modes),) * self.n_links

    def build(self):
        """The :class:`~flexopt.model.links.Arm` of this section."""
        from ..model.links import Arm, Link, preset

        if self.links is not None:
            arm = Arm(links=tuple(Link(**l.model_dump()) for l in self.links), name=self.name or "custom")
        else:
            arm = preset(self.preset)
        modes = self.modes_tuple()
        arm = arm.with_modes(modes)
        if self.damping:
            arm = arm.with_damping(self.damping)
        from dataclasses import replace

        return replace(arm, gravity=float(self.gravity), boundary_loads=self.boundary_loads,
                       name=self.name or arm.name)


# ----------------------------------------------------------------------------- [motion]
class MotionSpec(_Section):
    """``[motion]``: Eq. (6) end positions (rad) and the travelling time(s) t_f (s)."""

    theta0: list[float] = Field(min_length=1)
    thetaf: list[float] = Field(min_length=1)
    tf: Any

    @field_validator("tf", mode="before")
    @classmethod
    def _tf(cls, v):
        return _tf_values(v, "tf")

    @property
    def tf_list(self) -> list[float]:
        return list(self.tf)


# ----------------------------------------------------------------------------- [[planners]]
class _Named(_Section):
    """A planner or controller entry: optional ``name``, labelled by its ``kind`` otherwise."""

    name: str | None = None

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return _check_name(v)

    @property
    def label(self) -> str:
        return self.name or self.kind


class _PlannerBase(_Named):
    tf: Any = None
    """Travelling times for this planner (default: motion.tf)."""

    @field_validator("tf", mode="before")
    @classmethod
    def _tf(cls, v):
        return _tf_values(v, "tf")



class _WeightedMixin(_Section):
    K1: Any = "identity"
    K2: Any = "identity"
    torque_weight: NonNeg = 0.0
    u_max: Any = None

    @field_validator("K1", "K2", mode="before")
    @classmethod
    def _w(cls, v, info):
        return _weight(v, info.field_name)

    @field_validator("u_max", mode="before")
    @classmethod
    def _umax(cls, v):
        return None if v is None else _float_list(v, "u_max", positive=True)


class QuinticPlanner(_PlannerBase):
    """The Sec. 3.2 quintic with the backward recursion (the method for slow motion)."""

    kind: Literal["quintic"]


class OptimalPlanner(_PlannerBase, _WeightedMixin):
    """Eq. (15)-(16): polynomial with m free coefficients per joint minimising Eq. (14) (shooting)."""

    kind: Literal["optimal"]
    m: Annotated[int, Field(ge=1, le=12)] = 5
    optimizer: Literal["nelder-mead", "l-bfgs-b", "slsqp", "least-squares"] = "nelder-mead"
    maxiter: Annotated[int, Field(ge=1, le=100000)] | None = None
    target_ratio: Annotated[float, Field(gt=0, lt=1)] | None = None
    """Stop as soon as J~ <= target_ratio x J~ of the quintic (e.g. 1e-6)."""
    compare_m: list[Annotated[int, Field(ge=1, le=12)]] = Field(default_factory=list, max_length=8)
    """Further m values planned (no simulation) for the Fig. 18 comparison."""


class CollocationPlanner(_PlannerBase, _WeightedMixin):
    """Eq. (16) by direct collocation (pyomo.dae + Ipopt); ``free = true``: free joint trajectory."""

    kind: Literal["collocation"]
    m: Annotated[int, Field(ge=1, le=12)] = 5
    nfe: Annotated[int, Field(ge=2, le=400)] = 20
    ncp: Annotated[int, Field(ge=1, le=6)] = 3
    scheme: Literal["LAGRANGE-RADAU", "LAGRANGE-LEGENDRE"] | None = None
    free: bool = False
    """``true``: the joint motion itself is collocated (jerk-driven), a bound for every polynomial planner."""
    jerk_weight: Pos | None = None
    """Free trajectory only: jerk regularisation relative to the quintic's J~."""
    u_bound: Any = None
    """Free trajectory only: hard torque bounds |u_i| <= u_bound_i (N m)."""

    @field_validator("u_bound", mode="before")
    @classmethod
    def _ubound(cls, v):
        return None if v is None else _float_list(v, "u_bound", positive=True, allow_scalar=True)

    @model_validator(mode="after")
    def _free_only(self):
        if not self.free and (self.jerk_weight is not None or self.u_bound is not None):
            raise ValueError("jerk_weight and u_bound apply to the free trajectory only (free = true)")
        return self


class RigidPlanner(_PlannerBase):
    """Baseline 1: quintic with the rigid computed torque (Q_d = 0) plus the same PD."""

    kind: Literal["rigid"]


class ShapedPlanner(_PlannerBase):
    """Baseline 2: ZV/ZVD input-shaped quintic tuned to the first locked mode at Theta_f."""

    kind: Literal["shaped"]
    shaper: Literal["zv", "zvd"] = "zvd"


PlannerSpec = Annotated[
    Union[QuinticPlanner, OptimalPlanner, CollocationPlanner, RigidPlanner, ShapedPlanner],
    Field(discriminator="kind"),
]


# ----------------------------------------------------------------------------- [controller] / [[controllers]]
def _sample_period(v: Any) -> float | str:
    """A controller period: a positive number of seconds (at most 1 s) or "continuous"."""
    if v == "continuous":
        return v
    if not _is_number(v) or v <= 0:
        raise ValueError('sample_period must be a positive number of seconds or "continuous"')
    if v > 1.0:
        raise ValueError("sample_period must be at most 1 s")
    return float(v)


def _names(v: Any, what: str) -> list[str] | None:
    if v is None:
        return None
    vals = [v] if isinstance(v, str) else v
    if not isinstance(vals, list) or not vals or not all(isinstance(x, str) for x in vals):
        raise ValueError(f"{what} must be a name or a non-empty list of names")
    return list(vals)


class RunSelector(_Section):
    """One ``[[controllers.runs]]`` entry: which planner x t_f x scenario runs use the controller.

    Each key is a value or a list; an absent key matches everything.
    """

    planner: Any = None
    tf: Any = None
    scenario: Any = None

    @field_validator("planner", "scenario", mode="before")
    @classmethod
    def _n(cls, v, info):
        return _names(v, info.field_name)

    @field_validator("tf", mode="before")
    @classmethod
    def _tf(cls, v):
        return _tf_values(v, "tf")

    def matches(self, planner: str, tf: float, scenario: str) -> bool:
        """Whether the run (planner name, t_f, scenario name) is selected."""
        return ((self.planner is None or planner in self.planner)
                and (self.tf is None or any(math.isclose(tf, x, rel_tol=0, abs_tol=1e-9) for x in self.tf))
                and (self.scenario is None or scenario in self.scenario))


class _ControllerBase(_Named):
    sample_period: Any = None
    """Controller period for this controller's runs (default: simulation.sample_period)."""
    runs: list[RunSelector] = Field(default_factory=list, max_length=64)
    """Where the controller is used (default: every planner x t_f x scenario)."""

    @field_validator("sample_period", mode="before")
    @classmethod
    def _period(cls, v):
        return None if v is None else _sample_period(v)


    def applies(self, planner: str, tf: float, scenario: str) -> bool:
        """Whether this controller runs the closed loop of (planner, t_f, scenario)."""
        return not self.runs or any(r.matches(planner, tf, scenario) for r in self.runs)

    def physics(self) -> dict:
        """The options that determine the gains (not the name, the selection or the period)."""
        return self.model_dump(mode="json", exclude={"name", "runs", "sample_period"})


class ConstantController(_ControllerBase):
    """Eq. (13) with constant diagonal gains (default: the paper's experiment, 13/0.2 and 10/0.2)."""

    kind: Literal["constant"]
    Kp: Any = None
    Kd: Any = None

    @field_validator("Kp", "Kd", mode="before")
    @classmethod
    def _gains(cls, v, info):
        return None if v is None else _float_list(v, info.field_name, nonneg=True)


class ScheduledController(_ControllerBase):
    """Eq. (13) with K = k(t)[I, ratio I], k(t) from frozen-time stability (Figs. 4, 25).

    In the Table-1 model it needs a short period (sample_period <= ~0.15 ms; 2 J_hub,2 / K_theta'2).
    """

    kind: Literal["scheduled"]
    ratio: Pos = 0.5
    margin: Pos | None = None


ControllerSpec = Annotated[Union[ConstantController, ScheduledController], Field(discriminator="kind")]
CONTROLLER_KINDS = ("constant", "scheduled")


def _default_controller_kind(v):
    if isinstance(v, dict) and "kind" not in v:
        return {"kind": "constant", **v}
    return v


# ----------------------------------------------------------------------------- [simulation]
class SimulationSpec(_Section):
    """``[simulation]``: digital controller period (or "continuous"), residual window, tolerances."""

    sample_period: Any = 0.002
    t_after: NonNeg = 2.0
    rtol: Annotated[float, Field(gt=0, lt=1)] = 1e-8
    atol: Pos = 1e-10
    seed: Annotated[int, Field(ge=0)] = 0
    output_period: Pos | None = None
    validity_threshold: Pos = 0.10
    velocity: Literal["exact", "difference"] = "exact"
    """Joint velocity fed back: the plant's, or the testbed's filtered backward difference (Sec. 4.1)."""
    velocity_filter_hz: Pos | None = None
    encoder_counts: Any = None
    """Encoder counts per revolution (one, or one per joint), e.g. the testbed's [14400, 2000]."""
    u_limit: Any = None
    """Torque saturation |u_i| <= u_limit_i (N m): one number or one per joint."""

    @field_validator("encoder_counts", mode="before")
    @classmethod
    def _counts(cls, v):
        if v is None:
            return v
        vals = v if isinstance(v, list) else [v]
        if not vals or any(isinstance(x, bool) or not isinstance(x, int) or x < 4 for x in vals):
            raise ValueError("encoder_counts must be an integer >= 4 or a list of them, one per joint")
        return v

    @field_validator("u_limit", mode="before")
    @classmethod
    def _ulim(cls, v):
        return None if v is None else _float_list(v, "u_limit", positive=True, allow_scalar=True)

    @model_validator(mode="after")
    def _sampled_only(self):
        if self.sample_period == "continuous":
            if self.velocity != "exact" or self.encoder_counts is not None:
                raise ValueError('velocity = "difference" and encoder_counts need a sampled controller '
                                 '(numeric sample_period)')
        if self.velocity_filter_hz is not None and self.velocity != "difference":
            raise ValueError('velocity_filter_hz needs velocity = "difference"')
        return self

    @field_validator("sample_period", mode="before")
    @classmethod
    def _period(cls, v):
        return _sample_period(v)


# ----------------------------------------------------------------------------- [[scenarios]]
class ScenarioSpec(_Section):
    """A perturbation scenario (Sec. 4.2); ``preset = "paper"`` is the paper's disturbed plant.

    Explicit keys override the preset's values.
    """

    name: str = "nominal"
    preset: Literal["nominal", "paper"] = "nominal"
    m_tip_scale: Pos | None = None
    EI_scale: Pos | None = None
    dtheta0: Any = None
    dq0: Any = None
    dq0_first_mode: float | None = None
    noise: NonNeg | None = None
    plant_damping: Annotated[float, Field(ge=0, lt=1)] | None = None
    seed: Annotated[int, Field(ge=0)] | None = None

    @field_validator("dtheta0", mode="before")
    @classmethod
    def _dth(cls, v):
        return None if v is None else _float_list(v, "dtheta0", allow_scalar=True)

    @field_validator("dq0", mode="before")
    @classmethod
    def _dq(cls, v):
        return None if v is None else _float_list(v, "dq0")

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return _check_name(v)


# ----------------------------------------------------------------------------- [sweep]
class TfGrid(_Section):
    """A t_f grid: ``{start, stop, step}`` (stop included) or explicit ``values``."""

    start: Pos | None = None
    stop: Pos | None = None
    step: Pos | None = None
    values: list[Pos] | None = None

    @model_validator(mode="after")
    def _shape(self):
        if self.values is not None:
            if any(x is not None for x in (self.start, self.stop, self.step)):
                raise ValueError("give either a list of t_f values or {start, stop, step}, not both")
            if len(self.values) > MAX_GRID:
                raise ValueError(f"at most {MAX_GRID} t_f values")
            return self
        if None in (self.start, self.stop, self.step):
            raise ValueError("a t_f range needs start, stop and step")
        if self.stop < self.start:
            raise ValueError(f"stop ({self.stop}) must be >= start ({self.start})")
        if (self.stop - self.start) / self.step + 1 > MAX_GRID:
            raise ValueError(f"this range has more than {MAX_GRID} points")
        return self

    def grid(self) -> list[float]:
        """The t_f values (s), rounded to 1e-9 s so that points are stable cache keys."""
        if self.values is not None:
            vals = self.values
        else:
            k = int(math.floor((self.stop - self.start) / self.step + 1e-9))
            vals = [self.start + i * self.step for i in range(k + 1)]
        return sorted({round(float(v), 9) for v in vals})


def _grid_input(v):
    return {"values": v} if isinstance(v, list) else v


class SweepSpec(_Section):
    """``[sweep]``: Fig. 3 |e|^2(t_f) of the quintic and closed-loop planner comparison across t_f."""

    tf: TfGrid
    planners: list[str] = Field(default_factory=list)
    planner_tf: TfGrid | None = None
    """Grid for the closed-loop planner comparison (default: ``tf``)."""
    scenario: str | None = None
    controller: str | None = None
    """Controller of the closed loops (default: the first of the study)."""
    e2_threshold: Pos | None = None
    """Level naming the critical t_f: a factor on the slowest point's |e|^2 envelope
    (``e2_relative = true``, default 100) or an absolute |e|^2 level."""
    e2_relative: bool = True

    @field_validator("tf", "planner_tf", mode="before")
    @classmethod
    def _grid(cls, v):
        return _grid_input(v)


# ----------------------------------------------------------------------------- [report]
class ReportSpec(_Section):
    """``[report]``: output formats and title."""

    formats: list[Literal["html", "pdf"]] = Field(default_factory=lambda: ["html", "pdf"], min_length=1)
    title: str | None = None


# ----------------------------------------------------------------------------- root
class Study(_Section):
    """A whole study file."""

    name: str | None = None
    description: str = ""
    arm: ArmSpec
    motion: MotionSpec
    planners: list[PlannerSpec] = Field(min_length=1, max_length=32)
    controller: ControllerSpec = Field(default_factory=lambda: ConstantController(kind="constant"))
    """The single ``[controller]`` table (kept for older studies); see ``controllers``."""
    controllers: list[ControllerSpec] | None = Field(default=None, min_length=1, max_length=8)
    """``[[controllers]]``: several Eq. (13) controllers, each optionally restricted to some runs."""
    simulation: SimulationSpec = Field(default_factory=SimulationSpec)
    scenarios: list[ScenarioSpec] = Field(default_factory=lambda: [ScenarioSpec()], min_length=1, max_length=16)
    sweep: SweepSpec | None = None
    report: ReportSpec = Field(default_factory=ReportSpec)

    @field_validator("controller", mode="before")
    @classmethod
    def _default_kind(cls, v):
        return _default_controller_kind(v)

    @field_validator("controllers", mode="before")
    @classmethod
    def _default_kinds(cls, v):
        return [_default_controller_kind(x) for x in v] if isinstance(v, list) else v

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return _check_name(v, "a study name")

    def planner(self, name: str):
        """The planner called ``name``."""
        for p in self.planners:
            if p.label == name:
                return p
        raise KeyError(name)

    def planner_tfs(self, p) -> list[float]:
        """Travelling times a planner runs at."""
        return list(p.tf) if p.tf is not None else self.motion.tf_list

    @property
    def controller_specs(self) -> tuple:
        """The study's controllers: the ``[[controllers]]`` list, or the single ``[controller]``."""
        return tuple(self.controllers) if self.controllers is not None else (self.controller,)

    @property
    def controller_key(self) -> str:
        """Key path of the controllers in the file (``controllers`` or ``controller``)."""
        return "controllers" if self.controllers is not None else "controller"

    def controller_named(self, name: str):
        """The controller labelled ``name``."""
        for c in self.controller_specs:
            if c.label == name:
                return c
        raise KeyError(name)

    def sweep_controller(self):
        """The controller of the sweep's closed loops (``sweep.controller``, default the first)."""
        if self.sweep is not None and self.sweep.controller is not None:
            return self.controller_named(self.sweep.controller)
        return self.controller_specs[0]

    def closed_loop_runs(self) -> list[tuple]:
        """Every (planner, t_f, scenario, controller) closed-loop run the study asks for."""
        return [(p, tf, sc, c) for p in self.planners for tf in self.planner_tfs(p) for sc in self.scenarios
                for c in self.controller_specs if c.applies(p.label, tf, sc.name)]


@dataclass(frozen=True)
class LoadedStudy:
    """A validated study with where it came from."""

    study: Study
    path: str
    sha256: str
    text: str

    @property
    def name(self) -> str:
        return self.study.name or "study"


# ----------------------------------------------------------------------------- error translation
def _unwrap(ann):
    """Strip Annotated/Optional wrappers; return (origin-kind, payload)."""
    while True:
        origin = typing.get_origin(ann)
        if origin is Annotated:
            ann = typing.get_args(ann)[0]
            continue
        if origin is Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
            args = [a for a in typing.get_args(ann) if a is not type(None)]
            models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
            if len(args) == 1:
                ann = args[0]
                continue
            if models:
                return "union", models
            return "other", ann
        if origin in (list, tuple):
            return "list", typing.get_args(ann)[0]
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            return "model", ann
        return "other", ann


def _walk(loc, data) -> tuple[list, list]:
    """Map a pydantic loc onto the user's key path; return (path parts, model class chain)."""
    parts: list = []
    models: list = [Study]
    ann: Any = Study
    node: Any = data
    for comp in loc:
        kind, payload = _unwrap(ann)
        if kind == "union":
            tags = {}
            for mdl in payload:
                f = mdl.model_fields.get("kind")
                if f is not None:
                    for t in typing.get_args(f.annotation):
                        tags[t] = mdl
            if comp in tags:  # pydantic's discriminator step: not in the user's file
                ann = tags[comp]
                models.append(ann)
                continue
            kind, payload = "model", payload[0]
        if kind == "model" and isinstance(comp, str):
            if comp == "values" and payload is TfGrid and isinstance(node, list):
                ann = payload.model_fields["values"].annotation  # the list form of a t_f grid
                continue
            parts.append(comp)
            fld = payload.model_fields.get(comp)
            ann = fld.annotation if fld is not None else Any
            node = node.get(comp) if isinstance(node, dict) else None
            if fld is not None:
                k2, p2 = _unwrap(ann)
                if k2 == "model":
                    models.append(p2)
        elif kind == "list" and isinstance(comp, int):
            parts.append(comp)
            ann = payload
            node = node[comp] if isinstance(node, list) and comp < len(node) else None
            k2, p2 = _unwrap(ann)
            if k2 == "model":
                models.append(p2)
        else:
            parts.append(comp)
            ann = Any
    return parts, models


_MESSAGES = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "finite_number": "must be a finite number",
    "int_type": "must be an integer",
    "int_from_float": "must be an integer",
    "float_type": "must be a number",
    "bool_type": "must be true or false",
    "string_type": "must be a string",
    "list_type": "must be a list",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
    "dict_type": "must be a table",
    "too_short": "needs at least {min_length} entries",
    "too_long": "allows at most {max_length} entries",
}


def _issue_from_pydantic(err: dict, data: dict) -> Issue:
    loc = tuple(err.get("loc", ()))
    typ = err.get("type", "")
    ctx = err.get("ctx") or {}
    value = err.get("input", MISSING)
    if typ == "extra_forbidden":
        parts, models = _walk(loc[:-1], data)
        key = loc[-1]
        allowed = sorted(models[-1].model_fields) if models else []
        hint = did_you_mean(str(key), allowed)
        msg = f"unknown key {key!r}" + (f"; did you mean {hint!r}?" if hint else "")
        return Issue(format_path([*parts, key]), msg, value, "one of: " + ", ".join(allowed))
    parts, models = _walk(loc, data)
    path = format_path(parts)
    if typ == "missing":
        return Issue(path, "missing required key")
    if typ == "union_tag_invalid":
        tag = ctx.get("tag")
        tags = [t.strip(" '") for t in str(ctx.get("expected_tags", "")).split(",")]
        hint = did_you_mean(str(tag), tags)
        return Issue(format_path([*parts, "kind"]), "unknown kind" + (f"; did you mean {hint!r}?" if hint else ""),
                     tag, "one of: " + ", ".join(tags))
    if typ == "union_tag_not_found":
        return Issue(format_path([*parts, "kind"]), "missing required key 'kind'", MISSING,
                     "one of: " + ", ".join(PLANNER_KINDS) if parts[:1] == ["planners"] else None)
    if typ == "literal_error":
        expected = str(ctx.get("expected", ""))
        opts = re.findall(r"'([^']*)'", expected)
        hint = did_you_mean(str(value), opts) if isinstance(value, str) else None
        return Issue(path, "not an allowed value" + (f"; did you mean {hint!r}?" if hint else ""), value, expected)
    msg = _MESSAGES[typ].format(**ctx) if typ in _MESSAGES else str(err.get("msg", "invalid value"))
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if isinstance(value, dict) and typ in ("value_error", "assertion_error"):
        value = MISSING
    return Issue(path, msg, value)


# ----------------------------------------------------------------------------- cross-section checks
def check_study(study: Study) -> list[Issue]:
    """Checks across sections: vector lengths against n and n_e, unique names, references.

    Returns the list of issues (empty when the study is consistent).
    """
    issues: list[Issue] = []
    arm = study.arm
    n = arm.n_links
    if isinstance(arm.modes, list) and len(arm.modes) != n:
        issues.append(Issue("arm.modes", f"has {len(arm.modes)} entries but the arm has {n} links", arm.modes,
                            f"{n} integers (one per link) or one integer"))
        return issues
    ne = sum(arm.modes_tuple())
    for key in ("theta0", "thetaf"):
        v = getattr(study.motion, key)
        if len(v) != n:
            issues.append(Issue(f"motion.{key}", f"has {len(v)} entries but the arm has {n} links", v,
                                f"{n} joint angles (rad)"))
    seen: dict[str, int] = {}
    for i, p in enumerate(study.planners):
        if p.label in seen:
            issues.append(Issue(f"planners[{i}].name", f"duplicate planner name (also planners[{seen[p.label]}])",
                                p.label, "a unique name per planner"))
        seen.setdefault(p.label, i)
        if isinstance(p, (OptimalPlanner, CollocationPlanner)):
            for key, size, what in (("K1", ne, "n_e"), ("K2", ne, "n_e"), ("u_max", n, "n")):
                v = getattr(p, key)
                if isinstance(v, list) and len(v) != size:
                    issues.append(Issue(f"planners[{i}].{key}", f"has {len(v)} entries", v,
                                        f"{size} entries ({what} = {size})"))
            if p.torque_weight > 0 and p.u_max is None:
                issues.append(Issue(f"planners[{i}].u_max", "required when torque_weight > 0", MISSING,
                                    f"{n} positive torque limits (N m)"))
    sim = study.simulation
    for key in ("encoder_counts", "u_limit"):
        v = getattr(sim, key)
        if isinstance(v, list) and len(v) != n:
            issues.append(Issue(f"simulation.{key}", f"has {len(v)} entries but the arm has {n} joints", v,
                                f"one value or {n} values"))
    names: dict[str, int] = {}
    for i, s in enumerate(study.scenarios):
        if s.name in names:
            issues.append(Issue(f"scenarios[{i}].name", f"duplicate scenario name (also scenarios[{names[s.name]}])",
                                s.name, "a unique name per scenario"))
        names.setdefault(s.name, i)
        if isinstance(s.dtheta0, list) and len(s.dtheta0) != n:
            issues.append(Issue(f"scenarios[{i}].dtheta0", f"has {len(s.dtheta0)} entries", s.dtheta0,
                                f"{n} joint offsets (rad) or one number"))
        if s.dq0 is not None and len(s.dq0) != ne:
            issues.append(Issue(f"scenarios[{i}].dq0", f"has {len(s.dq0)} entries", s.dq0,
                                f"{ne} elastic coordinates (n_e = {ne})"))
        continuous = [c for c in study.controller_specs if c.sample_period is None
                      and any(c.applies(p.label, tf, s.name) for p in study.planners for tf in study.planner_tfs(p))]
        if study.simulation.sample_period == "continuous" and _noisy(s) and continuous:
            issues.append(Issue(f"scenarios[{i}].noise", "measurement noise needs a sampled controller "
                                "(simulation.sample_period is \"continuous\")",
                                s.noise if s.noise is not None else MISSING,
                                "noise = 0.0, or a numeric simulation.sample_period"))
        if s.dq0 is not None and s.dq0_first_mode is not None:
            issues.append(Issue(f"scenarios[{i}].dq0_first_mode", "give dq0 or dq0_first_mode, not both",
                                s.dq0_first_mode))
    issues += _check_controllers(study, n, seen, names)
    if study.sweep is not None:
        sw = study.sweep
        for j, name in enumerate(sw.planners):
            if name not in seen:
                hint = did_you_mean(name, seen)
                issues.append(Issue(f"sweep.planners[{j}]", "no planner of this name"
                                    + (f"; did you mean {hint!r}?" if hint else ""), name,
                                    "one of: " + ", ".join(seen)))
        if sw.scenario is not None and sw.scenario not in names:
            hint = did_you_mean(sw.scenario, names)
            issues.append(Issue("sweep.scenario", "no scenario of this name"
                                + (f"; did you mean {hint!r}?" if hint else ""), sw.scenario,
                                "one of: " + ", ".join(names)))
        labels = [c.label for c in study.controller_specs]
        if sw.controller is not None and sw.controller not in labels:
            hint = did_you_mean(sw.controller, labels)
            issues.append(Issue("sweep.controller", "no controller of this name"
                                + (f"; did you mean {hint!r}?" if hint else ""), sw.controller,
                                "one of: " + ", ".join(labels)))
    return issues


def _noisy(s: ScenarioSpec) -> bool:
    return (s.noise or 0) > 0 or (s.preset == "paper" and s.noise is None)


def _check_controllers(study: Study, n: int, planners: dict, scenarios: dict) -> list[Issue]:
    """[controller] / [[controllers]]: gain lengths, unique names, run selectors, per-controller periods."""
    issues: list[Issue] = []
    if study.controllers is not None and "controller" in study.model_fields_set:
        return [Issue("controller", "give either one [controller] table or a [[controllers]] list, not both",
                      expected="[[controllers]] entries only (a single [controller] is the same as one entry)")]
    key = study.controller_key
    many = study.controllers is not None
    seen: dict[str, int] = {}
    for i, c in enumerate(study.controller_specs):
        at = f"{key}[{i}]" if many else key
        if c.label in seen:
            issues.append(Issue(f"{at}.name", f"duplicate controller name (also {key}[{seen[c.label]}])",
                                c.label, "a unique name per controller (default: its kind)"))
        seen.setdefault(c.label, i)
        if isinstance(c, ConstantController):
            for g in ("Kp", "Kd"):
                v = getattr(c, g)
                if v is None and n != 2:
                    issues.append(Issue(f"{at}.{g}", f"required: the paper's default gains are for 2 joints, "
                                        f"this arm has {n}", MISSING, f"{n} gains"))
                elif v is not None and len(v) != n:
                    issues.append(Issue(f"{at}.{g}", f"has {len(v)} entries but the arm has {n} joints", v,
                                        f"{n} gains"))
        issues += _check_selectors(study, c, at, planners, scenarios)
        if c.sample_period == "continuous":
            sim = study.simulation
            if sim.velocity != "exact" or sim.encoder_counts is not None:
                issues.append(Issue(f"{at}.sample_period", 'velocity = "difference" and encoder_counts (in '
                                    '[simulation]) need a sampled controller', c.sample_period,
                                    "a positive number of seconds"))
            noisy = sorted({sc.name for (_, _, sc, cc) in study.closed_loop_runs() if cc is c and _noisy(sc)})
            if noisy:
                issues.append(Issue(f"{at}.sample_period", "measurement noise needs a sampled controller "
                                    f"(scenario {', '.join(noisy)})", c.sample_period,
                                    "a positive number of seconds, or runs without the noisy scenarios"))
    if not issues:
        for p in study.planners:
            for tf in study.planner_tfs(p):
                for sc in study.scenarios:
                    if not any(c.applies(p.label, tf, sc.name) for c in study.controller_specs):
                        issues.append(Issue(key, f"no controller runs planner {p.label!r} at t_f = {tf:g} s, "
                                            f"scenario {sc.name!r}", expected="a controller without `runs` "
                                            "(it applies everywhere), or a selector covering that run"))
                        return issues
    return issues


def _check_selectors(study: Study, c, at: str, planners: dict, scenarios: dict) -> list[Issue]:
    issues: list[Issue] = []
    for j, r in enumerate(c.runs):
        where = f"{at}.runs[{j}]"
        bad = False
        for field, known in (("planner", planners), ("scenario", scenarios)):
            for k, name in enumerate(getattr(r, field) or []):
                if name not in known:
                    hint = did_you_mean(name, known)
                    issues.append(Issue(f"{where}.{field}" + (f"[{k}]" if len(getattr(r, field)) > 1 else ""),
                                        f"no {field} of this name" + (f"; did you mean {hint!r}?" if hint else ""),
                                        name, "one of: " + ", ".join(known)))
                    bad = True
        if bad:
            continue
        sel = [p for p in study.planners if r.planner is None or p.label in r.planner]
        tfs = sorted({tf for p in sel for tf in study.planner_tfs(p)})
        for k, tf in enumerate(r.tf or []):
            if not any(math.isclose(tf, x, rel_tol=0, abs_tol=1e-9) for x in tfs):
                issues.append(Issue(f"{where}.tf" + (f"[{k}]" if len(r.tf) > 1 else ""),
                                    "no selected planner runs at this t_f", tf,
                                    "one of: " + ", ".join(f"{x:g}" for x in tfs) + " (s)"))
                bad = True
        if not bad and not any(r.matches(p.label, tf, sc.name) for p in sel for tf in study.planner_tfs(p)
                               for sc in study.scenarios):
            issues.append(Issue(where, "selects no run (no planner runs at these t_f with these scenarios)",
                                r.model_dump(exclude_none=True), "planner, tf, scenario of a run of the study"))
    return issues


# ----------------------------------------------------------------------------- loading
_TOML_POS = re.compile(r"\(at line (\d+), column (\d+)\)")


def parse_study(text: str, file: str = "<study>") -> LoadedStudy:
    """Parse and validate study TOML text; raise :class:`StudyError` on any problem."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = _TOML_POS.search(msg)
        line, col = (int(m.group(1)), int(m.group(2))) if m else (None, None)
        clean = _TOML_POS.sub("", msg).strip()
        lines = text.splitlines()
        src = lines[line - 1] if line is not None and 0 < line <= len(lines) else None
        raise StudyError(file, (Issue("<toml>", clean, line=line, column=col, source=src),),
                         kind="TOML syntax error") from None
    try:
        study = Study.model_validate(data)
    except ValidationError as exc:
        issues = [_issue_from_pydantic(e, data) for e in exc.errors()]
        raise StudyError(file, tuple(issues)) from None
    issues = check_study(study)
    if issues:
        raise StudyError(file, tuple(issues))
    if study.name is None:
        stem = Path(file).stem
        safe = re.sub(r"[^A-Za-z0-9_.+\-]", "_", stem)[:48] or "study"
        study = study.model_copy(update={"name": safe})
    return LoadedStudy(study=study, path=str(file), sha256=hashlib.sha256(text.encode()).hexdigest(), text=text)


def load_study(path: str | Path) -> LoadedStudy:
    """Read and validate a study file; raise :class:`StudyError` naming the file on any problem."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise StudyError(str(p), (Issue("<file>", exc.strerror or str(exc)),), kind="cannot read study") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StudyError(str(p), (Issue("<file>", f"not UTF-8 text ({exc.reason} at byte {exc.start})"),),
                         kind="cannot read study") from None
    return parse_study(text, str(p))


def parse_tf_grid(text: str) -> TfGrid:
    """``"1:8:0.25"`` (start:stop:step) or ``"2,3,5"`` -> :class:`TfGrid`; ValueError on bad input."""
    s = text.strip()
    try:
        if ":" in s:
            bits = s.split(":")
            if len(bits) != 3:
                raise ValueError
            start, stop, step = (float(b) for b in bits)
            data: dict = {"start": start, "stop": stop, "step": step}
        else:
            data = {"values": [float(b) for b in s.split(",") if b.strip()]}
    except ValueError:
        raise ValueError(f"--tf {text!r}: expected START:STOP:STEP (e.g. 1:8:0.25) or a list like 2,3,5") from None
    try:
        return TfGrid.model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        msg = str(e.get("msg", "")).removeprefix("Value error, ")
        where = ".".join(str(x) for x in e.get("loc", ()))
        raise ValueError(f"--tf {text!r}: {where + ': ' if where else ''}{msg}") from None


def spec_hash(obj: Any, n: int = 12) -> str:
    """Stable short hash of plain data (pydantic models dumped to JSON first)."""
    if isinstance(obj, BaseModel):
        obj = obj.model_dump(mode="json")
    blob = json.dumps(obj, sort_keys=True, default=_json_default, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:n]


def _json_default(o):
    if isinstance(o, BaseModel):
        return o.model_dump(mode="json")
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
