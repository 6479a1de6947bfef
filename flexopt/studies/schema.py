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

Limits and export.  ``[limits]`` declares symmetric bounds of the plan,
one number (every joint) or one per joint: ``torque`` (N m, on the Eq. (10)
feedforward), ``velocity`` (rad/s), ``acceleration`` (rad/s^2), ``jerk``
(rad/s^3); the rule is :class:`flexopt.control.limits.JointLimits`'.
``[export]`` names the joints (``joint_names``, default joint1..n), the default
controller ``rate`` (Hz, 1000), the ROS ``frame_id`` and the
``continuity_margin`` of ``flexopt export``::

    [limits]
    torque = [20.0, 2.0]
    velocity = 3.0

    [export]
    joint_names = ["shoulder", "elbow"]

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
from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from ..diagnostics import OptionError
from .errors import MISSING, Issue, StudyError, did_you_mean, format_path
from .planners import (CollocationPlanner, OptimalPlanner, PlannerEntry, PlannerSpec, QuinticPlanner, RigidPlanner,
                       ShapedPlanner, planner_class, study_role_issues)
from .robustness_spec import RobustnessSpec, check_robustness
from .controllers import (DEFAULT_KIND, ConstantController, ControllerEntry, ControllerSpec, ScheduledController,
                          controller_class, controller_kinds)
from .specs import (AdaptSpec, TF_DIGITS, TF_MIN, ArmSpec, LimitsSpec,
                    LinkSpec, MotionSpec, Pos, RecordSpec, RunSelector, ScenarioSpec, Section,
                    SimulationSpec, check_name)

__all__ = [
    "LinkSpec", "ArmSpec", "MotionSpec", "QuinticPlanner", "OptimalPlanner", "CollocationPlanner",
    "RigidPlanner", "ShapedPlanner", "PlannerSpec", "ConstantController", "ScheduledController", "ControllerSpec",
    "RunSelector", "ControllerEntry", "controller_kinds",
    "SimulationSpec", "ScenarioSpec", "TfGrid", "SweepSpec", "ReportSpec", "LimitsSpec", "ExportSpec", "AdaptSpec", "Study",
    "LoadedStudy", "load_study", "parse_study", "study_from_data", "check_study", "sweep_issues", "parse_tf_grid",
    "spec_hash", "MAX_GRID", "MAX_STUDY_BYTES",
]

MAX_GRID = 2000
MIN_STEP = 1e-6
"""Smallest t_f grid step (s): grid values are rounded to 1e-9 s, finer steps would merge points."""
MAX_STUDY_BYTES = 1 << 20
"""Largest study file read (bytes); the shipped studies are a few kB."""


# ----------------------------------------------------------------------------- [sweep]
class TfGrid(Section):
    """A t_f grid: ``{start, stop, step}`` (stop included) or explicit ``values``."""

    start: Annotated[float, Field(ge=TF_MIN)] | None = None
    stop: Annotated[float, Field(ge=TF_MIN)] | None = None
    step: Annotated[float, Field(ge=MIN_STEP)] | None = None
    values: list[Annotated[float, Field(ge=TF_MIN)]] | None = None

    @model_validator(mode="after")
    def _shape(self):
        if self.values is not None:
            if any(x is not None for x in (self.start, self.stop, self.step)):
                raise ValueError("give either a list of t_f values or {start, stop, step}, not both")
            if not self.values:
                raise ValueError("needs at least one t_f value (an empty sweep computes nothing)")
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
        return sorted({round(float(v), TF_DIGITS) for v in vals})


def _grid_input(v):
    return {"values": v} if isinstance(v, list) else v


class SweepSpec(Section):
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
class ReportSpec(Section):
    """``[report]``: output formats and title."""

    formats: list[Literal["html", "pdf"]] = Field(default_factory=lambda: ["html", "pdf"], min_length=1)
    title: str | None = None


# ----------------------------------------------------------------------------- [export]
JOINT_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_/]{0,63}$")


class ExportSpec(Section):
    """``[export]``: what ``flexopt export`` writes for a real controller (no result depends on it)."""

    joint_names: list[str] | None = None
    """Joint names of the files (ROS 2 ``joint_names``); default ``joint1 .. jointn``."""
    rate: Pos = 1000.0
    """Default controller rate (Hz) of ``flexopt export`` (``--rate`` overrides it)."""
    frame_id: str = ""
    """``header.frame_id`` of the ROS 2 JointTrajectory."""
    continuity_margin: Annotated[float, Field(ge=0, le=1)] = 0.05
    """Margin of the continuity check, |x_{k+1} - x_k| <= (1 + margin) Ts max|x'| (see flexopt.control.limits)."""

    @field_validator("joint_names")
    @classmethod
    def _names(cls, v):
        if v is None:
            return v
        if not v:
            raise ValueError("joint_names must list one name per joint")
        for i, name in enumerate(v):
            if not JOINT_NAME_RE.match(name):
                raise ValueError(f"joint name {name!r} (entry {i}) must start with a letter or '_' and use only "
                                 "letters, digits, '_' and '/' (at most 64 characters; ROS 2 names)")
        dup = sorted({x for x in v if v.count(x) > 1})
        if dup:
            raise ValueError(f"joint names must be unique; repeated: {', '.join(dup)}")
        return v

    def names(self, n: int) -> list[str]:
        """The n joint names (the declared ones, or joint1 .. jointn)."""
        return list(self.joint_names) if self.joint_names is not None else [f"joint{i + 1}" for i in range(n)]


# ----------------------------------------------------------------------------- [adapt]
# ----------------------------------------------------------------------------- root
class Study(Section):
    """A whole study file."""

    name: str | None = None
    description: str = ""
    arm: ArmSpec
    motion: MotionSpec
    planners: list[PlannerEntry] = Field(min_length=1, max_length=32)
    """``[[planners]]``: each entry is validated by the registered spec class of its ``kind``."""
    controller: ControllerEntry = Field(default_factory=lambda: ConstantController(kind="constant"))
    """The single ``[controller]`` table (kept for older studies); see ``controllers``."""
    controllers: list[ControllerEntry] | None = Field(default=None, min_length=1, max_length=8)
    """``[[controllers]]``: several Eq. (13) controllers, each optionally restricted to some runs."""
    simulation: SimulationSpec = Field(default_factory=SimulationSpec)
    scenarios: list[ScenarioSpec] = Field(default_factory=lambda: [ScenarioSpec()], min_length=1, max_length=16)
    sweep: SweepSpec | None = None
    robustness: RobustnessSpec | None = None
    """``[robustness]``: sensitivity curves, a 2-D map, a Monte Carlo (:mod:`~flexopt.studies.robustness_spec`)."""
    report: ReportSpec = Field(default_factory=ReportSpec)
    limits: LimitsSpec = Field(default_factory=LimitsSpec)
    """``[limits]``: torque, velocity, acceleration and jerk bounds of the plan (checked by the export)."""
    export: ExportSpec = Field(default_factory=ExportSpec)
    """``[export]``: joint names, default rate, ROS frame of ``flexopt export``."""
    adapt: AdaptSpec | None = None
    """``[adapt]``: run-to-run identification and re-planning."""
    record: RecordSpec | None = None
    """``[record]``: a recorded run's topics / columns and what ``flexopt identify`` identifies from it."""

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return check_name(v, "a study name")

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
        """The study's name (default: the file's stem)."""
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
        if origin is dict:
            return "dict", typing.get_args(ann)[1]
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            return "model", ann
        return "other", ann


def _walk(loc, data) -> tuple[list, list, Any, Any]:
    """Map a pydantic loc onto the user's key path.

    Returns (path parts, model class chain, the annotation reached, the user's value there).
    A ``[[planners]]`` entry resolves to the registered class of its ``kind``.
    """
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
                new = _model_of(ann, node)
                models += new
                if new and issubclass(new[0], tuple(_KINDED)):
                    ann = new[0]
        elif kind == "list" and isinstance(comp, int):
            parts.append(comp)
            ann = payload
            node = node[comp] if isinstance(node, list) and comp < len(node) else None
            models += _model_of(ann, node)
            if models[-1] is not Study and issubclass(models[-1], tuple(_KINDED)):
                ann = models[-1]
        elif kind == "dict" and isinstance(comp, str):  # a table of named entries (e.g. distributions)
            parts.append(comp)
            ann = payload
            node = node.get(comp) if isinstance(node, dict) else None
            models += _model_of(ann, node)
        else:
            parts.append(comp)
            ann = Any
    return parts, models, ann, node


#: the registries of kinded entries: base class -> (class of a kind, the kind of an entry without one)
_KINDED = {PlannerSpec: (planner_class, None), ControllerSpec: (controller_class, DEFAULT_KIND)}


def _model_of(ann, node) -> list:
    """[the model class of a value of annotation ``ann``] (a planner or controller entry: the class of its
    kind), or []."""
    kind, payload = _unwrap(ann)
    if kind != "model":
        return []
    if payload in _KINDED and isinstance(node, dict):
        lookup, default = _KINDED[payload]
        k = node["kind"] if "kind" in node else default
        if isinstance(k, str):
            try:
                return [lookup(k)]
            except KeyError:
                return [payload]
    return [payload]


def _literal_options(ann) -> list[str]:
    """The allowed values of a Literal annotation (inside Optional/Annotated), as strings."""
    while True:
        origin = typing.get_origin(ann)
        if origin is Literal:
            return [str(a) for a in typing.get_args(ann)]
        if origin is Annotated:
            ann = typing.get_args(ann)[0]
        elif origin is Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
            args = [a for a in typing.get_args(ann) if a is not type(None)]
            lits = [o for a in args for o in _literal_options(a)]
            return lits
        elif origin in (list, tuple):
            ann = typing.get_args(ann)[0]
        else:
            return []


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
        parts, models, _, _ = _walk(loc[:-1], data)
        key = loc[-1]
        allowed = sorted(models[-1].model_fields) if models else []
        hint = did_you_mean(str(key), allowed)
        msg = f"unknown key {key!r}" + (f"; did you mean {hint!r}?" if hint else "")
        return Issue(format_path([*parts, key]), msg, value, "one of: " + ", ".join(allowed))
    parts, models, ann, node = _walk(loc, data)
    path = format_path(parts)
    if typ == "missing":
        return Issue(path, "missing required key")
    if typ == "option_error":  # a domain constructor's rule (specs.option_error), at the key it names
        key = ctx.get("key")
        sub = node.get(key, MISSING) if isinstance(node, dict) and key else MISSING
        return Issue(format_path([*parts, key] if key else parts), str(ctx.get("message", err.get("msg", ""))),
                     sub, ctx.get("expected") or None)
    if typ in ("planner_kind_unknown", "controller_kind_unknown"):
        return Issue(format_path([*parts, "kind"]), f"unknown kind{ctx.get('hint', '')}", ctx.get("tag"),
                     "one of: " + str(ctx.get("kinds", "")))
    if typ == "planner_kind_missing":
        return Issue(format_path([*parts, "kind"]), "missing required key 'kind'", MISSING,
                     "one of: " + str(ctx.get("kinds", "")))
    if typ == "union_tag_invalid":
        tag = ctx.get("tag")
        tags = [t.strip(" '") for t in str(ctx.get("expected_tags", "")).split(",")]
        hint = did_you_mean(str(tag), tags)
        return Issue(format_path([*parts, "kind"]), "unknown kind" + (f"; did you mean {hint!r}?" if hint else ""),
                     tag, "one of: " + ", ".join(tags))
    if typ == "union_tag_not_found":
        return Issue(format_path([*parts, "kind"]), "missing required key 'kind'", MISSING)
    if typ == "literal_error":
        opts = _literal_options(ann)
        hint = did_you_mean(str(value), opts) if isinstance(value, str) else None
        return Issue(path, "not an allowed value" + (f"; did you mean {hint!r}?" if hint else ""), value,
                     "one of: " + ", ".join(repr(o) for o in opts) if opts else str(ctx.get("expected", "")))
    if typ in ("value_error", "assertion_error") and ctx.get("error") is not None:
        msg = str(ctx["error"])  # the validator's own message, without pydantic's prefix
    else:
        msg = _MESSAGES[typ].format(**ctx) if typ in _MESSAGES else str(err.get("msg", "invalid value"))
    if isinstance(value, dict) and typ in ("value_error", "assertion_error"):
        value = MISSING
    return Issue(path, msg, value)


# ----------------------------------------------------------------------------- cross-section checks
def check_study(study: Study) -> list[Issue]:
    """Checks across sections: vector lengths against n and n_e, unique names, references.

    Size rules and sampled-controller rules are the domain objects' own
    (:class:`~flexopt.simulation.SimulationOptions`,
    :class:`~flexopt.simulation.Perturbation`, the planners' checks); this
    function builds them and reports their errors at the key they name.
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
    if arm.actuators is not None and len(arm.actuators) not in (1, n):
        issues.append(Issue("arm.actuators", f"has {len(arm.actuators)} entries but the arm has {n} joints",
                            MISSING, f"one [[arm.actuators]] table for every joint, or {n} (one per joint)"))
    for key in ("theta0", "thetaf"):
        v = getattr(study.motion, key)
        if len(v) != n:
            issues.append(Issue(f"motion.{key}", f"has {len(v)} entries but the arm has {n} links", v,
                                f"{n} joint angles (rad)"))
    if study.sweep is not None and not issues:
        issues += sweep_issues(study)
    seen: dict[str, int] = {}
    for i, p in enumerate(study.planners):
        if p.label in seen:
            issues.append(Issue(f"planners[{i}].name", f"duplicate planner name (also planners[{seen[p.label]}])",
                                p.label, "a unique name per planner"))
        seen.setdefault(p.label, i)
    issues += study_role_issues(study.planners)
    for i, p in enumerate(study.planners):
        issues += [_at(f"planners[{i}]", x) for x in p.check(study, n, ne)]
    issues += _domain_issue_at("limits", study.limits, lambda: study.limits.check_sizes(n))
    names = study.export.joint_names
    if names is not None and len(names) != n:
        issues.append(Issue("export.joint_names", f"has {len(names)} entries but the arm has {n} joints", names,
                            f"{n} joint names"))
    opts = study.simulation.build()
    for key, fn in (("encoder_counts", opts.quantisation_steps), ("u_limit", opts.torque_limits)):
        issues += _domain_issue(f"simulation.{key}", getattr(study.simulation, key), lambda: fn(n))
    names: dict[str, int] = {}
    for i, s in enumerate(study.scenarios):
        if s.name in names:
            issues.append(Issue(f"scenarios[{i}].name", f"duplicate scenario name (also scenarios[{names[s.name]}])",
                                s.name, "a unique name per scenario"))
        names.setdefault(s.name, i)
        try:
            s.check_sizes(n, ne)
        except OptionError as exc:
            issues.append(Issue(f"scenarios[{i}].{exc.option}", str(exc), getattr(s, exc.option, MISSING),
                                exc.expected))
        uses_default_period = [c for c in study.controller_specs if c.sample_period is None
                               and any(c.applies(p.label, tf, s.name) for p in study.planners
                                       for tf in study.planner_tfs(p))]
        if uses_default_period:
            try:
                _check_setup(opts, s.build(study.simulation.seed))
            except OptionError as exc:
                issues.append(Issue(f"scenarios[{i}].noise", f"{exc} (simulation.sample_period is "
                                    f"{study.simulation.sample_period!r})", s.noise if s.noise is not None else MISSING,
                                    "noise = 0.0, or a numeric simulation.sample_period"))
    issues += _check_controllers(study, n, seen, names)
    issues += check_robustness(study, n, ne)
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
    issues += _check_adapt(study, seen, names)
    return issues


def _check_adapt(study: Study, planners: dict, scenarios: dict) -> list[Issue]:
    """[adapt]: its planner (an ``optimal`` one), scenario and controller exist."""
    a = study.adapt
    if a is None:
        return []
    issues: list[Issue] = []
    labels = [c.label for c in study.controller_specs]
    for key, name, known in (("planner", a.planner, planners), ("scenario", a.scenario, scenarios),
                             ("controller", a.controller, labels)):
        if name is not None and name not in known:
            hint = did_you_mean(name, known)
            issues.append(Issue(f"adapt.{key}", f"no {key} of this name" + (f"; did you mean {hint!r}?" if hint else ""),
                                name, "one of: " + ", ".join(known)))
    if a.planner is not None and a.planner in planners and study.planner(a.planner).kind != "optimal":
        issues.append(Issue("adapt.planner", f"re-planning needs an `optimal` planner, {a.planner!r} is "
                            f"{study.planner(a.planner).kind!r}", a.planner, "the name of a kind = \"optimal\" planner"))
    if a.scenario is None and not any(s.build(0).changes_parameters for s in study.scenarios):
        issues.append(Issue("adapt.scenario", "no scenario changes the plant's parameters: nothing to identify",
                            MISSING, "a scenario with m_tip_scale / EI_scale (e.g. preset = \"paper\")"))
    return issues


def sweep_issues(study: Study) -> list[Issue]:
    """What makes a t_f sweep of the study meaningless (used for ``[sweep]`` and ``flexopt sweep --tf``):
    with theta_f = theta_0 there is no motion, |e|^2 = 0 at every t_f and no critical t_f exists."""
    m = study.motion
    if len(m.theta0) == len(m.thetaf) and max(abs(a - b) for a, b in zip(m.theta0, m.thetaf)) < 1e-9:
        return [Issue("motion.thetaf", "equals motion.theta0: with no motion |e|^2 = 0 at every t_f, "
                      "the t_f sweep has no critical t_f", m.thetaf,
                      "thetaf != theta0 (a rest-to-rest motion) for a t_f sweep")]
    return []


def _at(prefix: str, issue: Issue) -> Issue:
    """An entry's issue (path relative to the entry) at its place in the file."""
    from dataclasses import replace

    return replace(issue, path=f"{prefix}.{issue.path}" if issue.path else prefix)


def _domain_issue(path: str, value, check) -> list[Issue]:
    """[the Issue of a domain check's OptionError at ``path``], or [] when ``check()`` passes."""
    try:
        check()
    except OptionError as exc:
        return [Issue(path, str(exc), value, exc.expected)]
    return []


def _domain_issue_at(section: str, spec, check) -> list[Issue]:
    """[the Issue of a domain check's OptionError at ``section.<option>``], or []."""
    try:
        check()
    except OptionError as exc:
        return [Issue(f"{section}.{exc.option}", str(exc), getattr(spec, exc.option, MISSING), exc.expected)]
    return []


def _check_setup(options, perturbation) -> None:
    from ..simulation.options import check_setup

    check_setup(options, perturbation)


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
        issues += [_at(at, x) for x in c.check(study, n)]
        issues += _check_selectors(study, c, at, planners, scenarios)
        if c.sample_period is not None:
            try:
                opts = study.simulation.build(c.sample_period)
            except OptionError as exc:
                issues.append(Issue(f"{at}.sample_period", f"{exc} ([simulation] {exc.option})", c.sample_period,
                                    "a positive number of seconds"))
                continue
            noisy = []
            for sc in dict.fromkeys(sc for (_, _, sc, cc) in study.closed_loop_runs() if cc is c):
                try:
                    _check_setup(opts, sc.build(study.simulation.seed))
                except OptionError as exc:
                    noisy.append((sc.name, exc))
            if noisy:
                issues.append(Issue(f"{at}.sample_period", f"{noisy[0][1]} (scenario "
                                    f"{', '.join(name for name, _ in noisy)})", c.sample_period,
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


def parse_study(text: str, file: str = "<study>", sha256: str | None = None, base_dir=None) -> LoadedStudy:
    """Parse and validate study TOML text; raise :class:`StudyError` on any problem.

    A leading UTF-8 byte-order mark is ignored; ``sha256`` (default: of the text) identifies the study.
    ``[arm] from = "FILE"`` (a fragment such as ``flexopt identify`` writes) is resolved against
    ``base_dir`` (the study file's directory) and inlined: the LoadedStudy's text (the results' study
    copy) and its sha256 are those of the resolved study (:func:`include_arm`).
    """
    text = text[1:] if text.startswith("\ufeff") else text
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise StudyError(file, (Issue("<toml>", "nested too deeply to parse (arrays or tables inside each "
                                      "other hundreds of levels deep)"),), kind="TOML syntax error") from None
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = _TOML_POS.search(msg)
        line, col = (int(m.group(1)), int(m.group(2))) if m else (None, None)
        clean = _TOML_POS.sub("", msg).strip()
        lines = text.splitlines()
        src = lines[line - 1] if line is not None and 0 < line <= len(lines) else None
        raise StudyError(file, (Issue("<toml>", clean, line=line, column=col, source=src),),
                         kind="TOML syntax error") from None
    arm = data["arm"] if isinstance(data.get("arm"), dict) else {}
    if "from" in arm:
        text = include_arm(text, arm, file, base_dir)
        data = tomllib.loads(text)
        sha256 = None  # the resolved study's own hash (a changed fragment changes the study)
    return study_from_data(data, file, text, sha256)


_ARM_HEADER = re.compile(r"^\s*\[\s*arm\s*\]\s*(#.*)?$")
_FROM_LINE = re.compile(r"""^\s*from\s*=\s*(?:"[^"]*"|'[^']*')\s*(#.*)?$""")
_TABLE_HEADER = re.compile(r"^\s*\[")


def toml_value(v) -> str:
    """TOML text of a scalar, a list or an inline table of them (the values a fragment's ``[arm]`` holds)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if isinstance(v, int) or math.isfinite(v) else ("nan" if math.isnan(v) else
                                                                        ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML text for {type(v).__name__}")


def include_arm(text: str, arm: dict, file: str, base_dir) -> str:
    """The study text with ``[arm] from = "FILE"`` replaced by FILE's ``[arm]`` keys (StudyError otherwise).

    The fragment's keys must not be given in the study's ``[arm]`` too; the line ``from = ...`` must sit
    in a ``[arm]`` table of its own (not an inline or dotted key).
    """
    ref = arm["from"]
    if not isinstance(ref, str) or not ref.strip():
        raise StudyError(file, (Issue("arm.from", "expected the path of a TOML file with an [arm] table", ref),))
    if base_dir is None:
        raise StudyError(file, (Issue("arm.from", "is resolved only for a study read from a file "
                                      "(flexopt run STUDY.toml)", ref),))
    path = Path(base_dir) / ref
    try:
        frag = tomllib.loads(path.read_text("utf-8"))
    except OSError as exc:
        raise StudyError(file, (Issue("arm.from", f"cannot read {path} ({exc.strerror or exc})", ref),)) from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(file, (Issue("arm.from", f"{path} is not valid TOML ({exc})", ref),)) from None
    body = frag.get("arm")
    if not isinstance(body, dict) or not body:
        raise StudyError(file, (Issue("arm.from", f"{path} has no [arm] table", ref),))
    if "from" in body:
        raise StudyError(file, (Issue("arm.from", f"{path} includes another file (arm.from): one level only", ref),))
    both = sorted(set(body) & (set(arm) - {"from"}))
    if both:
        raise StudyError(file, tuple(Issue(f"arm.{k}", f"given both in the study and in {ref}", arm[k]) for k in both))
    lines = text.splitlines()
    in_arm, hit = False, None
    for i, line in enumerate(lines):
        if _TABLE_HEADER.match(line):
            in_arm = bool(_ARM_HEADER.match(line))
        elif in_arm and _FROM_LINE.match(line):
            hit = i
            break
    if hit is None:
        raise StudyError(file, (Issue("arm.from", 'write it as a line `from = "FILE"` in an [arm] table', ref),))
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    inlined = [f"# from {ref} (sha256 {digest}), inlined by flexopt"]
    inlined += [f"{k} = {toml_value(v)}" for k, v in body.items()]
    return "\n".join(lines[:hit] + inlined + lines[hit + 1:]) + "\n"


def study_from_data(data: dict, file: str = "<study>", text: str = "", sha256: str | None = None) -> LoadedStudy:
    """Validate parsed study data (the TOML's dict); raise :class:`StudyError` naming the key of every problem."""
    try:
        study = Study.model_validate(data)
    except ValidationError as exc:
        issues = [_issue_from_pydantic(e, data) for e in exc.errors()]
        raise StudyError(file, tuple(issues)) from None
    except RecursionError:
        raise StudyError(file, (Issue("<top level>", "values nested too deeply"),)) from None
    issues = check_study(study)
    if issues:
        raise StudyError(file, tuple(issues))
    if study.name is None:
        stem = Path(file).stem
        safe = re.sub(r"[^A-Za-z0-9_.+\-]", "_", stem)[:48] or "study"
        study = study.model_copy(update={"name": safe})
    digest = sha256 or hashlib.sha256(text.encode()).hexdigest()
    return LoadedStudy(study=study, path=str(file), sha256=digest, text=text)


def _read_study_bytes(p: Path) -> bytes:
    """The bytes of a regular study file (never blocks on a FIFO or a device; bounded size)."""
    import os
    import stat

    def cannot(msg: str) -> StudyError:
        return StudyError(str(p), (Issue("<file>", msg),), kind="cannot read study")

    try:
        st = os.stat(p)
    except OSError as exc:
        raise cannot(exc.strerror or str(exc)) from None
    if not stat.S_ISREG(st.st_mode):
        what = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "a socket"
                if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise cannot(f"is {what}, not a regular file")
    if st.st_size > MAX_STUDY_BYTES:
        raise cannot(f"is {st.st_size} bytes; a study file has at most {MAX_STUDY_BYTES} bytes")
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))  # a file swapped for a FIFO: never block
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise cannot("is not a regular file")
            return fh.read(MAX_STUDY_BYTES + 1)
    except OSError as exc:
        raise cannot(exc.strerror or str(exc)) from None


def load_study(path: str | Path) -> LoadedStudy:
    """Read and validate a study file; raise :class:`StudyError` naming the file on any problem.

    Only regular files of at most :data:`MAX_STUDY_BYTES` are read (a FIFO or a device is refused, never
    waited on); the text is UTF-8, with or without a byte-order mark.
    """
    p = Path(path)
    raw = _read_study_bytes(p)
    if len(raw) > MAX_STUDY_BYTES:
        raise StudyError(str(p), (Issue("<file>", f"has more than {MAX_STUDY_BYTES} bytes"),),
                         kind="cannot read study")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise StudyError(str(p), (Issue("<file>", f"not UTF-8 text ({exc.reason} at byte {exc.start})"),),
                         kind="cannot read study") from None
    return parse_study(text, str(p), hashlib.sha256(raw).hexdigest(), base_dir=p.parent)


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
        ctx = e.get("ctx") or {}
        err, typ = ctx.get("error"), e.get("type", "")
        msg = str(err) if err is not None else (_MESSAGES[typ].format(**ctx) if typ in _MESSAGES
                                                else str(e.get("msg", "")))
        where = format_path(e.get("loc", ())) if e.get("loc") else ""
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
