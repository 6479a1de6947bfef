"""Study sections that build domain objects: each spec's ``build()`` returns what the layers below use.

=====================  =============================================================
spec                   ``build()`` returns
=====================  =============================================================
:class:`ArmSpec`       :class:`~flexopt.model.links.Arm` (``model()``: its ArmModel)
:class:`ScenarioSpec`  :class:`~flexopt.simulation.Perturbation`
:class:`SimulationSpec` :class:`~flexopt.simulation.SimulationOptions` (optionally
                       with a controller's own period)
controllers            an Eq. (13) gain: see :mod:`flexopt.studies.controllers`
:class:`LimitsSpec`    :class:`~flexopt.control.limits.JointLimits` (``[limits]``)
planners               see :mod:`flexopt.studies.planners` (``plan()``)
=====================  =============================================================

Tasks carry these specs as plain JSON (``model_dump(mode="json")``), re-validate
them in the worker and call ``build()``: nothing rebuilds a domain object key by
key.  A rule that a domain constructor checks (a difference velocity needs a
sampled controller, noise needs a sampled controller, vector sizes, ...) is
not declared again here: the specs build the domain object and report its
:class:`~flexopt.diagnostics.OptionError` at the key it names.

The task functions import this module: it is part of the code that determines
results (:func:`flexopt.studies.jobs.code_hash` hashes the tasks' import closure).
"""

from __future__ import annotations

import math
import re
from dataclasses import MISSING as MISSING_FIELD
from dataclasses import fields as dataclass_fields
from dataclasses import replace
from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, create_model, field_validator, model_validator
from pydantic_core import PydanticCustomError

from ..diagnostics import OptionError
from ..model.links import LINK_KEYS, Link
from ..model.links import PRESETS as ARM_PRESETS
from ..simulation.options import VELOCITY_ESTIMATES
from ..simulation.parameters import IDENTIFIABLE
from ..simulation.perturbation import PRESETS as PERTURBATION_PRESETS
from ..planners.options import DESIGN_JOINT_TOL, DESIGN_KD_FRACTIONS, DESIGN_KP_SCALES, ENSEMBLE_RULES
from .errors import did_you_mean

__all__ = [
    "Unit", "Section", "DomainSection", "Named", "Numbers", "NumberList", "NonNegList", "PosList", "PosBound", "TfList",
    "SamplePeriod", "OptionalSamplePeriod", "LinkSpec", "LinkOverride", "LINK_UNITS", "LINK_DESCRIPTIONS", "ActuatorSpec", "ArmSpec", "MotionSpec", "RunSelector", "EnsembleKeys",
    "GainDesignKeys", "SimulationSpec", "ScenarioSpec", "LimitsSpec", "sample_period_value", "loop_values",
    "option_error", "OUTPUT_PERIOD", "float_list", "tf_values", "check_name",
    "TF_MIN", "TF_DIGITS", "AdaptSpec", "RecordSpec",
]

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+\-]{0,47}$")
MAX_MODES = 6
MAX_LINKS = 6
TF_MIN = 1e-3
"""Shortest travelling time t_f (s).  Grids round t_f to 1e-9 s (stable cache keys); far above that, a
rest-to-rest motion of a manipulator in under a millisecond is not a motion the model describes."""
TF_DIGITS = 9
"""t_f values are rounded to 10**-TF_DIGITS s: two t_f that round alike are the same point."""
OUTPUT_PERIOD = 0.01  # s, default spacing of the stored time series (metrics use every sample)

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]


class Unit(str):
    """The unit of a study key, declared once on its field: ``t_after: Annotated[NonNeg, Unit("s")]``.

    Pydantic keeps it in the field's metadata (it validates nothing); the study-file reference
    (:mod:`flexopt.studies.reference`, ``flexopt schema``) prints it.
    """

    __slots__ = ()


class Section(BaseModel):
    """A study section: unknown keys are errors, values are strict and frozen, no NaN/inf.  The attribute
    docstring under a field is its description (the study-file reference, :mod:`flexopt.studies.reference`,
    reads it from the source; pydantic's ``use_attribute_docstrings`` would parse every class's source at
    import, which ``flexopt validate`` would pay)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


# ----------------------------------------------------------------------------- value helpers
def check_name(v, what: str = "a name"):
    """Names used in file names and tables: letters, digits, '_', '.', '+', '-' (max 48)."""
    if v is not None and not NAME_RE.match(v):
        raise ValueError(f"{what} must start with a letter or digit and use only letters, digits, "
                         "'_', '.', '+', '-' (at most 48 characters)")
    return v


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def float_list(v: Any, what: str, *, positive: bool = False, nonneg: bool = False,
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


def tf_values(v: Any, what: str) -> list[float] | None:
    """One t_f or a list of them (s, >= :data:`TF_MIN`, no duplicates) as a list; None stays None."""
    if v is None:
        return None
    vals = float_list(v, what, positive=True, allow_scalar=True)
    vals = [vals] if isinstance(vals, float) else vals
    seen: dict[float, int] = {}
    for i, x in enumerate(vals):
        where = f" entry {i} ({x!r})" if len(vals) > 1 else ""
        if x < TF_MIN:
            raise ValueError(f"{what}{where} must be >= {TF_MIN:g} s")
        key = round(x, TF_DIGITS)
        if key in seen:
            raise ValueError(f"{what}{where} repeats entry {seen[key]}: each t_f once (duplicate runs)")
        seen[key] = i
    return vals


def sample_period_value(v: Any) -> float | str:
    """A controller period: a positive number of seconds or "continuous" (its longest value is the domain's,
    :data:`~flexopt.simulation.closed_loop.MAX_SAMPLE_PERIOD`, checked where the spec builds its options)."""
    if v == "continuous":
        return v
    if not _is_number(v) or v <= 0:
        raise ValueError('sample_period must be a positive number of seconds or "continuous"')
    return float(v)


# ----------------------------------------------------------------------------- typed keys (declared once)
def _numbers(**rule) -> BeforeValidator:
    """The :func:`float_list` rule of a key (its name in the messages), None passing through."""
    return BeforeValidator(lambda v, info: None if v is None else float_list(v, info.field_name, **rule))


Numbers = Annotated[float | list[float] | None, _numbers(allow_scalar=True)]
"""A number or a list of numbers (e.g. ``dtheta0``, ``theta_min``)."""
NumberList = Annotated[list[float] | None, _numbers()]
"""A non-empty list of numbers (e.g. ``dq0``)."""
NonNegList = Annotated[list[float] | None, _numbers(nonneg=True)]
"""A list of numbers >= 0, one per joint (gains)."""
PosList = Annotated[list[float] | None, _numbers(positive=True)]
"""A list of numbers > 0, one per joint (``u_max``, a designed ``Kp``)."""
PosBound = Annotated[float | list[float] | None, _numbers(positive=True, allow_scalar=True)]
"""A number > 0 for every joint or link, or one per joint or link (limits, scales)."""
TfList = Annotated[list[float] | None, BeforeValidator(lambda v, info: tf_values(v, info.field_name))]
"""One t_f or a list of them (s; :func:`tf_values`)."""
SamplePeriod = Annotated[float | Literal["continuous"], BeforeValidator(lambda v: sample_period_value(v))]
"""A controller period (s) or "continuous" (:func:`sample_period_value`)."""
OptionalSamplePeriod = Annotated[float | Literal["continuous"] | None,
                                 BeforeValidator(lambda v: None if v is None else sample_period_value(v))]
"""A controller's own period, or None (the simulation's)."""


def _names(v: Any, what: str) -> list[str] | None:
    if v is None:
        return None
    vals = [v] if isinstance(v, str) else v
    if not isinstance(vals, list) or not vals or not all(isinstance(x, str) for x in vals):
        raise ValueError(f"{what} must be a name or a non-empty list of names")
    return list(vals)


def modes_value(v: Any) -> int | list[int]:
    """The modes per link: an integer in [1, MAX_MODES] or a non-empty list of them (one per link)."""
    vals = v if isinstance(v, list) else [v]
    if not vals:
        raise ValueError("modes must be an integer >= 1 or a list of them, one per link")
    for x in vals:
        if isinstance(x, bool) or not isinstance(x, int):
            raise ValueError(f"modes must be integers, got {x!r}")
        if not 1 <= x <= MAX_MODES:
            raise ValueError(f"modes per link must be between 1 and {MAX_MODES}, got {x}")
    return v


#: modes per link: one integer for every link or one per link
Modes = Annotated[int | list[int], BeforeValidator(modes_value)]
#: a name or a non-empty list of names (None: no selection)
Names = Annotated[list[str] | None, BeforeValidator(lambda v, info: _names(v, info.field_name))]


def option_error(exc: OptionError, keys: dict[str, str] | None = None) -> PydanticCustomError:
    """A domain :class:`OptionError` as a pydantic error the schema reports at the key it names.

    ``keys`` maps domain option names to the spec's keys where they differ.
    """
    key = (keys or {}).get(exc.option, exc.option)
    return PydanticCustomError("option_error", "{message}",
                               {"message": str(exc), "key": key, "expected": exc.expected or ""})


class DomainSection(Section):
    """A section whose rules are its domain object's: validated by building it, the domain's
    :class:`~flexopt.diagnostics.OptionError` reported at the key it names (``option_keys`` maps a domain
    option to the section's key where they differ)."""

    option_keys: ClassVar[dict[str, str]] = {}

    def build(self):
        """The domain object (each section defines it)."""
        raise NotImplementedError

    @model_validator(mode="after")
    def _domain_rules(self):
        try:
            self.build()
        except OptionError as exc:
            raise option_error(exc, self.option_keys) from None
        return self


class Named(Section):
    """A planner or controller entry: optional ``name``, labelled by its ``kind`` otherwise."""

    name: str | None = None

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return check_name(v)

    @property
    def label(self) -> str:
        """The entry's name, or its kind."""
        return self.name or self.kind


# ----------------------------------------------------------------------------- [arm]
class _LinkEntry(DomainSection):
    def build(self):
        """The :class:`~flexopt.model.links.Link` of this entry (one mode; the arm sets its modes)."""
        return Link(**self.model_dump())


LINK_UNITS = {"length": "m", "rho": "kg/m", "EI": "N m^2", "m_tip": "kg", "J_tip": "kg m^2", "J_hub": "kg m^2"}
"""The unit of each ``[[arm.links]]`` key (:data:`~flexopt.model.links.LINK_KEYS`)."""
LINK_DESCRIPTIONS = {"length": "Beam length L_i (> 0).", "rho": "Mass per unit length (> 0).",
                     "EI": "Flexural rigidity (> 0).", "m_tip": "Tip-load mass (>= 0).",
                     "J_tip": "Tip-load rotary inertia about the tip (>= 0).",
                     "J_hub": "Hub (rotor) inertia at the joint driving this link (>= 0)."}
"""What each ``[[arm.links]]`` key is (the rules are :class:`~flexopt.model.links.Link`'s)."""

LinkSpec = create_model(
    "LinkSpec", __base__=_LinkEntry, __module__=__name__,
    **{f.name: (Annotated[float, Unit(LINK_UNITS[f.name])],
                Field(... if f.default is MISSING_FIELD else f.default, description=LINK_DESCRIPTIONS[f.name]))
       for f in dataclass_fields(Link) if f.name in LINK_KEYS})
LinkSpec.__doc__ = """One ``[[arm.links]]`` entry (Table 1 columns, SI units): the keys and the rules are
:class:`~flexopt.model.links.Link`'s (:data:`~flexopt.model.links.LINK_KEYS`), declared there once."""

LinkOverride = create_model(
    "LinkOverride", __base__=Section, __module__=__name__,
    **{name: (Annotated[float | None, Unit(LINK_UNITS[name])], Field(None, description=LINK_DESCRIPTIONS[name]))
       for name in LINK_KEYS})
LinkOverride.__doc__ = """Keys of a preset's link to change, ``links.<i>.<key> = value`` under ``[arm] preset`` (the
rules are :class:`~flexopt.model.links.Link`'s, checked when the arm is built)."""


def _link_overrides(table: Any) -> dict[int, Any]:
    """``links.<i>.<key>`` tables under a preset, validated: {link number: LinkOverride}."""
    from pydantic import ValidationError

    out: dict[int, Any] = {}
    for k, v in table.items():
        if not (isinstance(k, str) and k.isdigit() and int(k) >= 1):
            raise ValueError(f"arm.links.{k}: under a preset, links.<i>.<key> needs a link number i >= 1 "
                             "(e.g. links.2.m_tip = 0.8)")
        if not isinstance(v, dict):
            raise ValueError(f"arm.links.{k}: expected a table of link keys (e.g. links.{k}.m_tip = 0.8)")
        unknown = sorted(set(v) - set(LINK_KEYS))
        if unknown:
            hint = did_you_mean(unknown[0], LINK_KEYS)
            raise ValueError(f"arm.links.{k}: unknown key {unknown[0]!r}" + (f"; did you mean {hint!r}?" if hint else "")
                             + f"; link keys: {', '.join(LINK_KEYS)}")
        try:
            out[int(k)] = LinkOverride.model_validate(v)
        except ValidationError as exc:
            e = exc.errors()[0]
            where = ".".join(str(x) for x in e["loc"])
            raise ValueError(f"arm.links.{k}.{where}: {e['msg']} (got {e.get('input')!r})") from None
    return out


class ActuatorSpec(Section):
    """One ``[[arm.actuators]]`` entry: a joint's geared motor and friction (:class:`~flexopt.model.Actuator`).

    The rotor appears on the joint as ``rotor_inertia * gear_ratio**2`` (in the
    planning model and the plant); the friction acts in the plant only.
    """

    rotor_inertia: Annotated[NonNeg, Unit("kg m^2")] = 0.0
    """Motor rotor inertia J_m, on the motor side of the gear."""
    gear_ratio: Pos = 1.0
    """Reduction N (motor turns per joint turn)."""
    viscous: Annotated[NonNeg, Unit("N m s/rad")] = 0.0
    """Viscous joint friction b: torque -b theta'."""
    coulomb: Annotated[NonNeg, Unit("N m")] = 0.0
    """Coulomb joint friction tau_c: torque -tau_c tanh(theta'/v_c)."""
    coulomb_velocity: Annotated[Pos, Unit("rad/s")] = 0.01
    """Smoothing velocity v_c of the Coulomb term."""

    def build(self):
        """The :class:`~flexopt.model.links.Actuator`."""
        from ..model.links import Actuator

        return Actuator(**self.model_dump())


class ArmSpec(Section):
    """``[arm]``: a preset name or explicit links (1 to 6), the modes per link, damping (Remark 2), gravity
    (default: the preset's, 0 for explicit links), and optional ``[[arm.actuators]]`` (one for every joint,
    or one per joint)."""

    preset: str | None = None
    """An arm preset (``flexopt arm PRESET`` prints one): table1, three_link, table1_vertical."""
    links: list[LinkSpec] | None = Field(default=None, min_length=1, max_length=MAX_LINKS)
    """``[[arm.links]]``: the links from the hub outwards (instead of a preset)."""
    modes: Modes = 2
    """Clamped assumed modes per link: one integer for every link, or one per link (1 to 6)."""
    damping: Annotated[float, Field(ge=0, lt=1)] = 0.0
    """Modal damping ratio of every mode (Remark 2); 0 is undamped."""
    gravity: Annotated[NonNeg | None, Unit("m/s^2")] = None
    """Gravity along -y of the plane (default: the preset's, 0 for explicit links)."""
    boundary_loads: Literal["own", "distal"] = "own"
    """Which tip loads the clamped modes of a link carry: its own tip load, or everything distal to it."""
    name: str | None = None
    """The arm's name in the tables (default: the preset's, "custom" for explicit links)."""
    actuators: list[ActuatorSpec] | None = Field(default=None, min_length=1, max_length=MAX_LINKS)
    """``[[arm.actuators]]``: one for every joint, or one per joint."""
    link_overrides: dict[int, LinkOverride] | None = None
    """A preset's links changed key by key: written ``links.<i>.<key> = value`` under ``preset`` (i = 1 is the
    link at the hub), e.g. ``links.2.m_tip = 0.8``."""
    m_tip_scale: PosBound = None
    """Factor on the tip masses (one number, or one per link): an identified plant (``flexopt identify``)."""
    EI_scale: PosBound = None
    """Factor on the flexural rigidities (one number, or one per link): an identified plant."""

    @model_validator(mode="before")
    @classmethod
    def _preset_links_table(cls, data):
        """``links`` as a table (``links.2.m_tip = 0.8``) under a preset: per-key overrides of its links."""
        if isinstance(data, dict) and isinstance(data.get("links"), dict):
            if data.get("preset") is None:
                raise ValueError("arm.links.<i>.<key> = value changes a preset's links: give arm.preset too, or "
                                 "write the links of your own arm as [[arm.links]] entries")
            table = data["links"]
            data = {k: v for k, v in data.items() if k != "links"}
            data["link_overrides"] = _link_overrides(table)
        return data

    @field_validator("preset")
    @classmethod
    def _known_preset(cls, v):
        if v is not None and v not in ARM_PRESETS:
            hint = did_you_mean(v, ARM_PRESETS)
            raise ValueError(f"unknown arm preset {v!r}; known presets: {', '.join(sorted(ARM_PRESETS))}"
                             + (f"; did you mean {hint!r}?" if hint else ""))
        return v

    @model_validator(mode="after")
    def _one_source(self):
        if (self.preset is None) == (self.links is None):
            raise ValueError('give exactly one of arm.preset (e.g. "table1") or [[arm.links]]')
        if self.link_overrides:
            n = self.n_links
            bad = sorted(i for i in self.link_overrides if not 1 <= i <= n)
            if bad:
                raise ValueError(f"arm.links.{bad[0]}: the preset {self.preset!r} has links 1 to {n}")
            try:
                self.build()
            except OptionError as exc:
                raise ValueError(f"arm.links: {exc}") from None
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
        from ..model.links import Arm, preset

        if self.links is not None:
            arm = Arm(links=tuple(l.build() for l in self.links), name=self.name or "custom")
        else:
            arm = preset(self.preset)
            if self.link_overrides:
                links = list(arm.links)
                for i, ov in self.link_overrides.items():
                    links[i - 1] = replace(links[i - 1], **ov.model_dump(exclude_none=True))
                arm = replace(arm, links=tuple(links))
        arm = arm.with_modes(self.modes_tuple())
        if self.damping:
            arm = arm.with_damping(self.damping)
        if self.actuators is not None:
            acts = [a.build() for a in self.actuators]
            arm = arm.with_actuators(acts[0] if len(acts) == 1 else tuple(acts))
        arm = self._scaled(arm)
        gravity = arm.gravity if self.gravity is None else float(self.gravity)
        return replace(arm, gravity=gravity, boundary_loads=self.boundary_loads, name=self.name or arm.name)

    def _scaled(self, arm):
        """``arm`` with ``m_tip_scale`` and ``EI_scale`` applied (OptionError for a list of the wrong length)."""
        links = list(arm.links)
        for key, attr in (("m_tip_scale", "m_tip"), ("EI_scale", "EI")):
            v = getattr(self, key)
            if v is None:
                continue
            vals = list(v) if isinstance(v, list) else [float(v)] * len(links)
            if len(vals) != len(links):
                raise OptionError(key, f"arm.{key} has {len(vals)} values for {len(links)} links",
                                  f"one number, or {len(links)}")
            links = [replace(l, **{attr: getattr(l, attr) * float(f)}) for l, f in zip(links, vals)]
        return replace(arm, links=tuple(links))

    def model(self):
        """The :class:`~flexopt.model.dynamics.ArmModel` of :meth:`build`."""
        from ..model.dynamics import ArmModel

        return ArmModel(self.build())


# ----------------------------------------------------------------------------- [motion]
class MotionSpec(Section):
    """``[motion]``: Eq. (6) end positions (rad) and the travelling time(s) t_f (s)."""

    theta0: Annotated[list[float], Unit("rad")] = Field(min_length=1)
    """Joint angles at the start, one per joint (radians, not degrees)."""
    thetaf: Annotated[list[float], Unit("rad")] = Field(min_length=1)
    """Joint angles at the end, one per joint (radians, not degrees)."""
    tf: Annotated[TfList, Unit("s")]
    """The travelling time t_f, or a list of them (one run each)."""

    @property
    def tf_list(self) -> list[float]:
        """The travelling times (s)."""
        return list(self.tf)


# ----------------------------------------------------------------------------- [controller] / [[controllers]]
class RunSelector(Section):
    """One ``[[controllers.runs]]`` entry: which planner x t_f x scenario runs use the controller.

    Each key is a value or a list; an absent key matches everything.
    """

    planner: Names = None
    tf: TfList = None
    scenario: Names = None

    def matches(self, planner: str, tf: float, scenario: str) -> bool:
        """Whether the run (planner name, t_f, scenario name) is selected."""
        return ((self.planner is None or planner in self.planner)
                and (self.tf is None or any(math.isclose(tf, x, rel_tol=0, abs_tol=1e-9) for x in self.tf))
                and (self.scenario is None or scenario in self.scenario))


class EnsembleKeys(Section):
    """An ensemble of plants: ``ranges`` of m_tip_scale, EI_scale, plant_damping, the ``rule`` (corners or
    Gauss-Hermite nodes) and ``order``; the rules are :class:`~flexopt.planners.robust.Ensemble`'s."""

    ranges: dict[str, list[float]] = Field(default_factory=lambda: {"m_tip_scale": [1.0, 1.2],
                                                                     "EI_scale": [0.8, 1.0]})
    """Parameter ranges [low, high] of the ensemble (m_tip_scale, EI_scale, plant_damping)."""
    rule: Literal[ENSEMBLE_RULES] = "corners"
    order: Annotated[int, Field(ge=1, le=7)] = 3
    """Gauss-Hermite nodes per parameter (rule = "gauss-hermite")."""

    def ensemble(self):
        """The declared ensemble (:meth:`~flexopt.planners.robust.Ensemble.from_ranges`)."""
        from ..planners.ensemble import Ensemble

        return Ensemble.from_ranges(self.ranges, self.rule, self.order)

    def ensemble_issues(self) -> list:
        """The ensemble's rule violations as issues at their keys (``ranges.<parameter>``)."""
        from .errors import Issue

        try:
            self.ensemble()
        except OptionError as exc:
            key = f"ranges.{exc.option}" if exc.option in self.ranges else exc.option
            return [Issue(key, str(exc), self.ranges.get(exc.option, self.ranges), exc.expected)]
        return []


class GainDesignKeys(Section):  # used with EnsembleKeys (ranges, rule, order)
    """The candidates of :func:`~flexopt.planners.robust.design_gains` (robustness-aware Eq. 13 gains)."""

    kp_scales: list[Pos] = Field(default_factory=lambda: list(DESIGN_KP_SCALES), min_length=1, max_length=32)
    """Kp candidates as factors on the base Kp."""
    kd_fractions: list[Annotated[float, Field(gt=0, lt=1)]] = Field(
        default_factory=lambda: list(DESIGN_KD_FRACTIONS), min_length=1, max_length=32)
    """Kd candidates as fractions of the sampled-loop bound 2 J_j / Ts (inside it)."""
    joint_tol: Pos = DESIGN_JOINT_TOL
    """Largest |Theta(t_f + t_after) - Theta_f| (rad) a candidate may leave on an ensemble plant."""

    def design_kwargs(self) -> dict:
        """Keyword arguments of :func:`~flexopt.planners.robust.design_gains`."""
        return {"kp_scales": tuple(self.kp_scales), "kd_fractions": tuple(self.kd_fractions),
                "joint_tol": float(self.joint_tol)}

    def design_signature(self, base_Kp, window: float) -> str:
        """What determines a design (ensemble, candidates, tolerance, base Kp, window), as one string: a plan
        shaped for designed gains records it, and a ``designed`` controller with the same signature runs the
        plan with exactly those gains."""
        import json

        return json.dumps({"ranges": {k: [float(x) for x in v] for k, v in self.ranges.items()},
                           "rule": self.rule, "order": int(self.order), **{k: list(v) if isinstance(v, tuple) else v
                                                                            for k, v in self.design_kwargs().items()},
                           "Kp": [float(x) for x in base_Kp], "window": float(window)}, sort_keys=True)


# ----------------------------------------------------------------------------- [simulation]
def loop_values(loop: str) -> dict:
    """The keys a declared loop (:data:`~flexopt.simulation.options.LOOPS`) sets, as ``[simulation]`` data
    (records as tables, tuples as lists; ``loop`` itself left out)."""
    from dataclasses import asdict

    from ..simulation.options import LOOPS

    def plain(v):
        if hasattr(v, "__dataclass_fields__"):
            return {k: plain(x) for k, x in asdict(v).items()}
        return list(v) if isinstance(v, tuple) else v

    return {k: plain(v) for k, v in LOOPS[loop].items() if k != "loop"}


class GaugesSpec(Section):
    """``[simulation.gauges]``: one strain-gauge signal per link (:class:`~flexopt.simulation.StrainGauges`:
    the rules are declared there)."""

    signal: Literal["tip", "curvature"] = "tip"
    """What a gauge reads: the tip deflection (m) or the base curvature (1/m)."""
    noise: PosBound | Literal[0] = 0.0
    """Half-width of the uniform noise on each reading (signal units), e.g. 1e-4 m."""
    bias: Numbers = 0.0
    """Constant offset of each reading (signal units)."""
    filter_hz: Pos | None = None
    """Cutoff of the gauges' first-order filter (Hz)."""

    def build(self):
        """The :class:`~flexopt.simulation.StrainGauges`."""
        from ..simulation.options import StrainGauges

        tup = lambda v: tuple(v) if isinstance(v, list) else v  # noqa: E731
        return StrainGauges(self.signal, tup(self.noise), tup(self.bias), self.filter_hz)


class FrictionSpec(Section):
    """``[simulation.friction]``: the joints' friction in the simulated plant, b theta' + tau_c tanh(theta'/v_c)
    (:class:`~flexopt.simulation.JointFriction`)."""

    viscous: PosBound | Literal[0] = 0.0
    """b (N m s/rad): one number or one per joint."""
    coulomb: PosBound | Literal[0] = 0.0
    """tau_c (N m): one number or one per joint."""
    coulomb_velocity: Pos = 0.05
    """v_c (rad/s) of the smooth sign."""

    def build(self):
        """The :class:`~flexopt.simulation.JointFriction`."""
        from ..simulation.options import JointFriction

        tup = lambda v: tuple(v) if isinstance(v, list) else v  # noqa: E731
        return JointFriction(tup(self.viscous), tup(self.coulomb), float(self.coulomb_velocity))


class SimulationSpec(DomainSection):
    """``[simulation]``: digital controller period (or "continuous"), residual window, tolerances."""

    sample_period: Annotated[SamplePeriod, Unit("s")] = 0.002
    """Period of the zero-order-hold digital controller, or "continuous"."""
    t_after: Annotated[NonNeg, Unit("s")] = 2.0
    """Residual window simulated after t_f (the residual vibration is measured there)."""
    rtol: Annotated[float, Field(gt=0, lt=1)] = 1e-8
    """Relative tolerance of the ODE integration (and of the backward recursion)."""
    atol: Pos = 1e-10
    """Absolute tolerance of the ODE integration (and of the backward recursion)."""
    seed: Annotated[int, Field(ge=0)] = 0
    """Seed of the random parts (measurement noise, Monte Carlo draws)."""
    output_period: Annotated[Pos | None, Unit("s")] = None
    """Spacing of the stored time series (default 0.01 s; the metrics use every sample)."""
    validity_threshold: Pos = 0.10
    """Largest tip deflection over link length for which a run counts as valid (small deflections)."""
    velocity: Literal[VELOCITY_ESTIMATES] = "exact"
    """Joint velocity fed back: the plant's, or the testbed's filtered backward difference (Sec. 4.1)."""
    velocity_filter_hz: Annotated[Pos | None, Unit("Hz")] = None
    """Cut-off of the filtered backward-difference velocity (``velocity = "difference"``)."""
    encoder_counts: Any = None
    """Encoder counts per revolution (one, or one per joint), e.g. the testbed's [14400, 2000] (the rule is
    :class:`~flexopt.simulation.SimulationOptions`': positive integers, a sampled controller)."""
    u_limit: Annotated[PosBound, Unit("N m")] = None
    """Torque saturation |u_i| <= u_limit_i (N m): one number or one per joint."""
    loop: Literal["ideal", "testbed"] | None = None
    """A declared loop whose values are the defaults of this section's keys: ``"ideal"`` (the paper's
    simulations) or ``"testbed"`` (:data:`~flexopt.simulation.loop.TESTBED`: encoders, filtered difference,
    one-sample delay, strain gauges, joint friction)."""
    delay_samples: Annotated[int, Field(ge=0, le=16)] = 0
    """Computation delay: the feedback acts this many samples after its measurement."""
    gauges: GaugesSpec | None = None
    """``[simulation.gauges]``: the strain-gauge signals the controller reads (one per link)."""
    friction: FrictionSpec | None = None
    """``[simulation.friction]``: the joints' friction in the simulated plant."""

    @model_validator(mode="before")
    @classmethod
    def _loop_defaults(cls, data):
        """``loop = "ideal"`` / ``"testbed"``: the preset's values for every key the section does not give."""
        if isinstance(data, dict) and data.get("loop") in ("ideal", "testbed"):
            data = {**loop_values(data["loop"]), **data}
        return data

    def on_loop(self, loop: str) -> "SimulationSpec":
        """The section with the declared loop ``loop``'s values in place of its own loop keys (a controller's
        ``loop``: the same runs on another loop)."""
        return SimulationSpec.model_validate({**self.model_dump(mode="json"), **loop_values(loop), "loop": loop})

    def build(self, sample_period: float | str | None = None):
        """The :class:`~flexopt.simulation.SimulationOptions`; ``sample_period`` overrides this section's.

        The stored time series are spaced by ``output_period`` (default 10 ms),
        rounded to a whole number of sample periods.
        """
        from ..simulation.options import SimulationOptions

        sp = self.sample_period if sample_period is None else sample_period
        Ts = None if sp == "continuous" else float(sp)
        out = self.output_period
        if out is None:
            out = Ts * max(1, round(OUTPUT_PERIOD / Ts)) if Ts else OUTPUT_PERIOD
        elif Ts:
            out = Ts * max(1, round(float(out) / Ts))
        counts, ulim = self.encoder_counts, self.u_limit
        kw = {
            "loop": self.loop or "custom",
            "velocity": self.velocity,
            "velocity_filter_hz": None if self.velocity_filter_hz is None else float(self.velocity_filter_hz),
            "encoder_counts": tuple(counts) if isinstance(counts, list) else counts,
            "delay_samples": int(self.delay_samples),
            "gauges": None if self.gauges is None else self.gauges.build(),
            "friction": None if self.friction is None else self.friction.build(),
        }
        return SimulationOptions(
            sample_period=Ts, t_after=float(self.t_after), rtol=float(self.rtol), atol=float(self.atol),
            output_period=float(out), validity_threshold=float(self.validity_threshold),
            u_limit=tuple(ulim) if isinstance(ulim, list) else ulim, **kw)


# ----------------------------------------------------------------------------- [limits]
class LimitsSpec(DomainSection):
    """``[limits]``: symmetric per-joint bounds of the plan (one number: every joint; a list: one per joint).

    The rule is :class:`~flexopt.control.limits.JointLimits`' (declared there,
    once); ``flexopt export`` checks every sample against it, and planners that
    respect limits read the same section.
    """

    torque: Annotated[PosBound, Unit("N m")] = None
    """|u_ff,i| <= torque_i (N m): the Eq. (10) feedforward torque (the exported effort)."""
    velocity: Annotated[PosBound, Unit("rad/s")] = None
    """|theta_d,i'| <= velocity_i (rad/s)."""
    acceleration: Annotated[PosBound, Unit("rad/s^2")] = None
    """|theta_d,i''| <= acceleration_i (rad/s^2)."""
    jerk: Annotated[PosBound, Unit("rad/s^3")] = None
    """|theta_d,i'''| <= jerk_i (rad/s^3)."""

    def build(self):
        """The :class:`~flexopt.control.limits.JointLimits` of this section."""
        from ..control.limits import JointLimits

        return JointLimits(**{k: tuple(v) if isinstance(v, list) else v for k, v in self.model_dump().items()})

    def check_sizes(self, n: int) -> None:
        """Raise OptionError when a per-joint list does not fit n joints (the domain rule)."""
        self.build().check_sizes(n)


# ----------------------------------------------------------------------------- [[scenarios]]
class ScenarioSpec(DomainSection):
    """A perturbation scenario (Sec. 4.2); ``preset = "paper"`` is the paper's disturbed plant.

    Explicit keys override the preset's values.  The keys are those of
    :class:`~flexopt.simulation.Perturbation`, except ``noise`` (both noise
    half-widths) and ``dq0_first_mode`` (the first mode of every link).
    """

    bookkeeping: ClassVar[frozenset[str]] = frozenset({"name"})
    special: ClassVar[frozenset[str]] = frozenset({"name", "preset", "seed", "noise", "dq0_first_mode"})
    """Keys handled by :meth:`build` itself; every other key is a :class:`~flexopt.simulation.Perturbation` field."""
    option_keys: ClassVar[dict[str, str]] = {"noise_theta": "noise", "noise_dtheta": "noise"}

    name: str = "nominal"
    preset: Literal[tuple(PERTURBATION_PRESETS)] = "nominal"
    m_tip_scale: PosBound = None
    """Factor on the tip masses: one number, or one per link."""
    EI_scale: PosBound = None
    """Factor on the flexural rigidities: one number, or one per link."""
    J_tip_scale: PosBound = None
    """Factor on the tip rotary inertias: one number, or one per link."""
    payload_scale: NonNeg | None = None
    """Factor on the payload (the last link's tip mass and inertia)."""
    payload_mass: Annotated[NonNeg | None, Unit("kg")] = None
    """Mass added at the last link's tip (kg)."""
    payload_inertia: Annotated[NonNeg | None, Unit("kg m^2")] = None
    """Rotary inertia added at the last link's tip (kg m^2)."""
    dtheta0: Annotated[Numbers, Unit("rad")] = None
    """Initial joint-angle error: one number for every joint, or one per joint."""
    dq0: NumberList = None
    """Initial elastic coordinates, one per mode of the arm."""
    dq0_first_mode: float | None = None
    """Initial value of every link's first elastic coordinate."""
    noise: Annotated[NonNeg | None, Unit("rad")] = None
    """Standard deviation of the joint-angle measurement noise (a sampled controller)."""
    plant_damping: float | None = None
    """Modal damping ratio of the plant (its domain: Perturbation's, :data:`~flexopt.simulation.perturbation.DAMPING_RANGE`)."""
    seed: Annotated[int, Field(ge=0)] | None = None

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        return check_name(v)

    @model_validator(mode="after")
    def _one_dq0(self):
        if self.dq0 is not None and self.dq0_first_mode is not None:
            raise PydanticCustomError("option_error", "{message}", {
                "message": "give dq0 or dq0_first_mode, not both", "key": "dq0_first_mode", "expected": ""})
        return self

    def physics(self) -> dict:
        """The keys that determine the perturbation (not the name)."""
        return self.model_dump(mode="json", exclude=set(self.bookkeeping))

    def build(self, seed: int = 0):
        """The :class:`~flexopt.simulation.Perturbation`: the preset's, then the explicit keys.

        ``seed`` is the study's seed, used when the scenario gives none.
        """
        base = PERTURBATION_PRESETS[self.preset](seed=int(self.seed if self.seed is not None else seed))
        upd: dict[str, Any] = {k: getattr(self, k) for k in type(self).model_fields
                               if k not in self.special and getattr(self, k) is not None}
        if self.dq0 is None and self.dq0_first_mode is not None:
            upd["dq0"] = float(self.dq0_first_mode)  # scalar: the first mode of each link
        if self.noise is not None:
            upd["noise_theta"] = upd["noise_dtheta"] = float(self.noise)
        return replace(base, **upd) if upd else base

    def check_sizes(self, n: int, ne: int) -> None:
        """Raise OptionError when a vector does not fit n joints and ne elastic coordinates (the domain rule)."""
        self.build().check_sizes(n, ne)


# ----------------------------------------------------------------------------- [adapt]
class AdaptSpec(Section):
    """``[adapt]``: run-to-run identification and re-planning (flexopt.planners.adaptive).

    Iteration 0 runs the nominal optimal plan on the true plant (``scenario``), each
    further iteration identifies the plant's scales from the last run's sensors and
    re-plans (recursion and Eq. 16) on the identified model.
    """

    iterations: Annotated[int, Field(ge=1, le=10)] = 2
    """Re-plans after the nominal run (runs = iterations + 1)."""
    scenario: str | None = None
    """The true plant (a scenario name); default: the first scenario that changes the parameters."""
    planner: str | None = None
    """An ``optimal`` planner whose m, optimizer and cost re-plan; default m = 5 by least squares."""
    controller: str | None = None
    """The controller of the runs (default: the first of the study)."""
    tf: TfList = None
    """Motion times (default: motion.tf)."""
    identify: list[Literal[IDENTIFIABLE]] = Field(default_factory=lambda: ["m_tip", "EI"], min_length=1)
    """What is identified (one scale per kind for all links unless per_link)."""
    per_link: bool = False
    strain_gauge_noise: NonNeg = 1e-4
    """Half-width (m) of the strain gauges' uniform noise (paper Sec. 4.1 testbed)."""


# ----------------------------------------------------------------------------- [record]
class RecordSpec(Section):
    """``[record]``: where a recorded run's signals are, how much of it may be wrong, and what to identify
    (``flexopt identify``, :mod:`flexopt.studies.recorded`)."""

    joint_states: str = "/joint_states"
    """rosbag2 topic of the ``sensor_msgs/msg/JointState`` messages."""
    strain: str = "/strain_gauges"
    """rosbag2 topic of the strain gauges' ``std_msgs/msg/Float64MultiArray`` (tip deflections, m)."""
    strain_field: str = "data"
    """The field of the strain message holding the tip deflections."""
    reference_topic: str = "/flexopt/reference_sha256"
    """rosbag2 topic of the ``std_msgs/msg/String`` naming the reference sent (its time: the motion's start)."""
    reference_sha256: str | None = None
    """The reference's hash when the record does not carry it (a CSV)."""
    csv_time: str = "t_s"
    csv_theta: list[str] | None = None
    """CSV columns of the joint angles (rad); default ``theta_<i>_rad``."""
    csv_effort: list[str] | None = None
    """CSV columns of the commanded torques (N m); default ``u_<i>_Nm``."""
    csv_tip: list[str] | None = None
    """CSV columns of the strain-gauge tip deflections (m); default ``w_tip_<i>_m``."""
    max_jitter: Annotated[float, Field(gt=0, lt=0.5)] = 0.3
    """Largest |stamp - grid time| accepted, in sample periods."""
    max_dropped: Annotated[float, Field(ge=0, lt=1)] = 0.01
    """Largest fraction of grid samples a signal may miss (interpolated)."""
    t_after: NonNeg | None = None
    """Residual window the record must cover after t_f (s); default ``[simulation] t_after``."""
    theta_noise: NonNeg = 1.6e-5
    """Half-width (rad) of the angle noise (the identification's weights)."""
    tip_noise: NonNeg = 1e-4
    """Half-width (m) of the strain gauges' noise."""
    identify: list[str] = Field(default_factory=lambda: ["m_tip", "EI", "viscous"], min_length=1)
    """What to identify, of m_tip, EI, damping, viscous, coulomb."""
    per_link: bool = False
    """One scale per link (and one friction per joint) instead of one per kind."""
    max_nfev: Annotated[int, Field(ge=1, le=500)] = 30
    """Cost evaluations per horizon of the least-squares fit."""

    @field_validator("identify")
    @classmethod
    def _identifiable(cls, v):
        bad = [k for k in v if k not in IDENTIFIABLE]
        if bad:
            raise ValueError(f"{bad} cannot be identified; expected some of {', '.join(IDENTIFIABLE)}")
        return v

    def sensors(self):
        """The declared noise of the record (the fit's weights): a :class:`~flexopt.simulation.identification.SensorModel`."""
        from ..simulation.identification import SensorModel

        return SensorModel(theta_noise=self.theta_noise, tip_noise=self.tip_noise)
