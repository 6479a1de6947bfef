"""``[robustness]``: sensitivity curves, a 2-D sensitivity map and a Monte Carlo over uncertain plants.

::

    [robustness]
    planners = ["quintic", "optimal", "rigid", "zvd"]   # default: every planner
    tf = [5.0, 3.0]                # default: each planner's own t_f
    reference = "rigid"            # the percentage's reference run (default: the first rigid planner,
                                   # else an implicit rigid computed torque)
    controller = "paper"           # default: the first controller (must be sampled)
    scenario = "nominal"           # the base plant (default: the nominal plant)
    chunk_size = 25                # plants per point (one point = one chunk of plants of one plan)

    [robustness.sensitivity]
    parameters = ["EI_scale", "m_tip_scale", "payload_scale", "plant_damping"]
    range = [0.6, 1.4]             # the scale factors' range
    ranges = { plant_damping = [0.0, 0.05] }   # per parameter (needed for payload_mass, payload_inertia)
    points = 41
    tolerance_pct = 5.0            # % of the reference's residual on the same plant
    tolerance_mm = 2.0             # absolute (optional)

    [robustness.map]               # one 2-D map, default EI x tip mass
    x = "EI_scale"
    y = "m_tip_scale"
    points = 9                     # or [nx, ny]

    [robustness.monte_carlo]
    n = 200
    seed = 1
    tolerance_mm = 2.0
    [robustness.monte_carlo.distributions]
    EI_scale = { dist = "uniform", low = 0.8, high = 1.2 }
    "m_tip_scale[2]" = { dist = "normal", mean = 1.0, std = 0.05 }
    dtheta0 = { dist = "uniform", low = -0.01, high = 0.01 }
    noise = 1.6e-5                 # a number: fixed

``planners`` and ``tf`` may also be given in each subsection (a subset of the
section's).  The parameter names, their domains and defaults are those of
:mod:`flexopt.simulation.robustness` (:data:`~flexopt.simulation.robustness.PARAMETER_KINDS`);
the distributions build :class:`~flexopt.simulation.robustness.Distribution`
and report its :class:`~flexopt.diagnostics.OptionError` at the key it names.
Cross-section checks (names of planners, controllers, scenarios; parameter
indices against the arm; ranges around the nominal) are :func:`check_robustness`.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, field_validator, model_validator

from ..diagnostics import OptionError
from ..simulation.robustness import (DEFAULT_POINTS, DEFAULT_RANGE, DEFAULT_TOLERANCE_PCT, DISTRIBUTIONS,
                                     Distribution, plant_parameter, sensitivity_grid)
from .errors import MISSING, Issue, did_you_mean
from .specs import DomainSection, Pos, Section, TfList

__all__ = ["RobustnessSpec", "SensitivitySpec", "MapSpec", "MonteCarloSpec", "DistributionSpec", "check_robustness",
           "MAX_PLANTS", "DEFAULT_SENSITIVITY_PARAMETERS", "DEFAULT_CHUNK", "base_plant", "reference_planner",
           "analysis_pairs", "monte_carlo_plants", "monte_carlo_tfs", "REFERENCE_NAME", "parameter_range",
           "sensitivity_values", "map_values"]

MAX_PLANTS = 100_000
DEFAULT_CHUNK = 25
DEFAULT_SENSITIVITY_PARAMETERS = ("EI_scale", "m_tip_scale", "payload_scale", "plant_damping")

Range = Annotated[list[float], Field(min_length=2, max_length=2)]


class _Selection(Section):
    planners: list[str] | None = Field(default=None, min_length=1)
    """The planners (names) this analysis runs (default: the section's)."""
    tf: TfList = None
    """The t_f values (s) it runs at (default: the section's)."""
    tolerance_pct: Pos = DEFAULT_TOLERANCE_PCT
    """Relative tolerance: % of the reference run's residual on the same plant."""
    tolerance_mm: Pos | None = None
    """Absolute tolerance on the residual (mm)."""


def _range(v: list[float], what: str) -> list[float]:
    if not v[0] < v[1]:
        raise ValueError(f"{what} must be [low, high] with low < high, got {v}")
    return v


class SensitivitySpec(_Selection):
    """``[robustness.sensitivity]``: 1-D curves of the residual against each parameter, and their widths."""

    parameters: list[str] = Field(default_factory=lambda: list(DEFAULT_SENSITIVITY_PARAMETERS), min_length=1,
                                  max_length=16)
    range: Range = Field(default_factory=lambda: list(DEFAULT_RANGE))
    """Range of the scale factors (default 0.6-1.4)."""
    ranges: dict[str, Range] = Field(default_factory=dict)
    """Per-parameter ranges (override ``range``; required for parameters without a default range)."""
    points: Annotated[int, Field(ge=3, le=401)] = DEFAULT_POINTS

    @field_validator("range")
    @classmethod
    def _r(cls, v):
        return _range(v, "range")

    @field_validator("ranges")
    @classmethod
    def _rs(cls, v):
        for k, r in v.items():
            _range(r, f"ranges.{k}")
        return v


def grid_points(v: Any) -> int | list[int]:
    """Grid points per axis of the 2-D map: an integer in [3, 41], or two of them [nx, ny]."""
    vals = v if isinstance(v, list) else [v]
    if len(vals) not in (1, 2) or any(isinstance(x, bool) or not isinstance(x, int) or not 3 <= x <= 41
                                      for x in vals):
        raise ValueError("points must be an integer between 3 and 41, or two of them [nx, ny]")
    return v


#: grid points per axis: one integer for both axes, or [nx, ny]
GridPoints = Annotated[int | list[int], BeforeValidator(grid_points)]


class MapSpec(_Selection):
    """``[robustness.map]``: the residual over a grid of two parameters (default EI x tip mass)."""

    x: str = "EI_scale"
    y: str = "m_tip_scale"
    x_range: Range | None = None
    """Range of x (default: the sensitivity range for a scale factor, else the parameter's default)."""
    y_range: Range | None = None
    points: GridPoints = 9
    """Grid points per axis: one number, or [nx, ny] (3-41 each)."""

    @field_validator("x_range", "y_range")
    @classmethod
    def _r(cls, v, info):
        return None if v is None else _range(v, info.field_name)

    @property
    def shape(self) -> tuple[int, int]:
        """(nx, ny)."""
        return (self.points, self.points) if isinstance(self.points, int) else tuple(self.points)


def _distribution_input(v):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return {"dist": "fixed", "value": float(v)}
    return v


class DistributionSpec(DomainSection):
    """One ``[robustness.monte_carlo.distributions]`` entry: ``{dist = "uniform", low, high}``, ``{dist =
    "normal", mean, std}`` (optionally truncated by ``low``, ``high``), or a number (fixed)."""

    dist: Literal[DISTRIBUTIONS]
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    value: float | None = None

    def build(self) -> Distribution:
        """The :class:`~flexopt.simulation.robustness.Distribution`."""
        return Distribution(self.dist, self.low, self.high, self.mean, self.std, self.value)


class MonteCarloSpec(_Selection):
    """``[robustness.monte_carlo]``: N seeded plants, the distribution of the residual per planner."""

    n: Annotated[int, Field(ge=1, le=MAX_PLANTS)] = 200
    seed: Annotated[int, Field(ge=0)] | None = None
    """Seed of the draws (default: simulation.seed)."""
    distributions: dict[str, DistributionSpec] = Field(min_length=1)

    @field_validator("distributions", mode="before")
    @classmethod
    def _numbers(cls, v):
        return {k: _distribution_input(x) for k, x in v.items()} if isinstance(v, dict) else v

    def built(self) -> dict[str, Distribution]:
        """Parameter name -> Distribution."""
        return {k: d.build() for k, d in self.distributions.items()}


class RobustnessSpec(_Selection):
    """``[robustness]``: which plans, against which reference, on which base plant; and the three analyses."""

    reference: str | None = None
    """The planner whose run on the same plant is 100 % (default: the first rigid planner, else an implicit one)."""
    controller: str | None = None
    """The Eq. (13) controller (default: the first); it must be sampled."""
    controllers: dict[str, str] = Field(default_factory=dict)
    """Per-planner controllers instead of ``controller`` (planner name -> controller name), e.g. a robust plan
    with the ``designed`` gains it was shaped for."""
    scenario: str | None = None
    """The base plant (a scenario name; default: the nominal plant)."""
    chunk_size: Annotated[int, Field(ge=1, le=1000)] = DEFAULT_CHUNK
    """Plants per point (a point is one chunk of plants of one plan)."""
    stability: bool = True
    """Compute each plant's sampled-loop spectral radius (sampled_spectral_radius column)."""
    sensitivity: SensitivitySpec | None = None
    map: MapSpec | None = None
    monte_carlo: MonteCarloSpec | None = None

    @model_validator(mode="after")
    def _something(self):
        if self.sensitivity is None and self.map is None and self.monte_carlo is None:
            raise ValueError("[robustness] needs at least one of [robustness.sensitivity], [robustness.map], "
                             "[robustness.monte_carlo]")
        return self

    def controller_for(self, study, planner: str):
        """The controller spec that runs ``planner``'s plants (``controllers``, else ``controller``, else the first)."""
        name = self.controllers.get(planner, self.controller)
        return study.controller_named(name) if name else study.controller_specs[0]

    def analyses(self) -> list[tuple[str, _Selection]]:
        """The declared analyses: ("sensitivity" | "map" | "monte_carlo", spec)."""
        return [(k, getattr(self, k)) for k in ("sensitivity", "map", "monte_carlo") if getattr(self, k) is not None]


# ----------------------------------------------------------------------------- cross-section checks
def _name_issue(path: str, name: str, known, what: str) -> Issue:
    hint = did_you_mean(name, known)
    return Issue(path, f"no {what} of this name" + (f"; did you mean {hint!r}?" if hint else ""), name,
                 "one of: " + ", ".join(known))


def _param_issue(path: str, name: str, arm, sensitivity: bool) -> tuple[Any, list[Issue]]:
    try:
        return plant_parameter(name, arm, sensitivity=sensitivity), []
    except OptionError as exc:
        return None, [Issue(path, str(exc), name, exc.expected)]


def _tf_close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=0, abs_tol=1e-9)


def check_robustness(study, n: int, ne: int) -> list[Issue]:
    """Checks of ``[robustness]`` against the rest of the study (names, t_f, parameters, ranges, distributions)."""
    rb = study.robustness
    if rb is None:
        return []
    issues: list[Issue] = []
    planners = [p.label for p in study.planners]
    for path, spec in [("robustness", rb)] + [(f"robustness.{k}", s) for k, s in rb.analyses()]:
        for j, name in enumerate(spec.planners or []):
            if name not in planners:
                issues.append(_name_issue(f"{path}.planners[{j}]", name, planners, "planner"))
    if rb.reference is not None and rb.reference not in planners:
        issues.append(_name_issue("robustness.reference", rb.reference, planners, "planner"))
    controllers = [c.label for c in study.controller_specs]
    if rb.controller is not None and rb.controller not in controllers:
        issues.append(_name_issue("robustness.controller", rb.controller, controllers, "controller"))
    for pname, cname in rb.controllers.items():
        if pname not in planners:
            issues.append(_name_issue(f"robustness.controllers.{pname}", pname, planners, "planner"))
        if cname not in controllers:
            issues.append(_name_issue(f"robustness.controllers.{pname}", cname, controllers, "controller"))
    scenarios = [s.name for s in study.scenarios]
    if rb.scenario is not None and rb.scenario not in scenarios:
        issues.append(_name_issue("robustness.scenario", rb.scenario, scenarios, "scenario"))
    if issues:
        return issues
    for key, ctrl in [("robustness.controller", rb.controller_for(study, None))] + [
            (f"robustness.controllers.{p}", study.controller_named(c)) for p, c in rb.controllers.items()]:
        period = ctrl.sample_period if ctrl.sample_period is not None else study.simulation.sample_period
        if period == "continuous":
            issues.append(Issue(key, "the robustness runs need a sampled controller; "
                                f"controller {ctrl.label!r} is continuous", ctrl.label,
                                "a controller with a numeric sample_period"))
    for path, spec in [("robustness", rb)] + [(f"robustness.{k}", s) for k, s in rb.analyses()]:
        sel = spec.planners or rb.planners or planners
        tfs = sorted({tf for p in study.planners if p.label in sel for tf in study.planner_tfs(p)})
        for k, tf in enumerate(spec.tf or []):
            if not any(_tf_close(tf, x) for x in tfs):
                issues.append(Issue(f"{path}.tf" + (f"[{k}]" if len(spec.tf) > 1 else ""),
                                    "no selected planner runs at this t_f", tf,
                                    "one of: " + ", ".join(f"{x:g}" for x in tfs) + " (s)"))
    arm = study.arm.build()
    base = base_plant(study)
    if rb.sensitivity is not None:
        issues += _check_sensitivity(rb.sensitivity, arm, base)
    if rb.map is not None:
        issues += _check_map(rb.map, rb.sensitivity, arm, base)
    if rb.monte_carlo is not None:
        for name, d in rb.monte_carlo.distributions.items():
            path = f"robustness.monte_carlo.distributions.{name}"
            p, bad = _param_issue(path, name, arm, sensitivity=False)
            issues += bad
            if p is not None:
                try:
                    d.build().check(p.kind)
                except OptionError as exc:
                    issues.append(Issue(f"{path}.{exc.option}", str(exc), getattr(d, exc.option, MISSING),
                                        exc.expected))
    return issues


def base_plant(study):
    """The base plant (Perturbation) of the robustness runs."""
    from ..simulation.perturbation import Perturbation

    rb = study.robustness
    if rb is None or rb.scenario is None:
        return Perturbation()
    sc = next(s for s in study.scenarios if s.name == rb.scenario)
    return sc.build(study.simulation.seed)


def parameter_range(spec_range, name: str, p, default_scale_range) -> tuple[list[float] | None, str]:
    """The range of parameter ``p``: its own (``spec_range``), the scale range, or its kind's default."""
    if spec_range is not None:
        return list(spec_range), "own"
    if p.kind.name.endswith("_scale"):
        return list(default_scale_range), "scale"
    return (list(p.kind.default_range) if p.kind.default_range is not None else None), "default"


def _check_range(path: str, rng, p, arm, base) -> list[Issue]:
    nominal = p.nominal(base, arm)
    if rng is None:
        return [Issue(path, f"{p.name} has no default range ({p.kind.unit or 'no unit'}): give one", MISSING,
                      f"[low, high] around the nominal {nominal:g}")]
    bad = [v for v in rng if not p.kind.contains(v)]
    if bad:
        return [Issue(path, f"{p.name} = {bad[0]:g} is outside its domain {p.kind.domain_text()}", rng,
                      f"a range inside {p.kind.domain_text()}")]
    if not rng[0] <= nominal <= rng[1]:
        return [Issue(path, f"the range must contain the nominal value of {p.name} ({nominal:g})", rng,
                      f"[low, high] with low <= {nominal:g} <= high")]
    return []


def _check_sensitivity(s: SensitivitySpec, arm, base) -> list[Issue]:
    issues: list[Issue] = []
    seen = set()
    for j, name in enumerate(s.parameters):
        path = f"robustness.sensitivity.parameters[{j}]"
        if name in seen:
            issues.append(Issue(path, "duplicate parameter", name, "each parameter once"))
            continue
        seen.add(name)
        p, bad = _param_issue(path, name, arm, sensitivity=True)
        issues += bad
        if p is None:
            continue
        try:
            p.nominal(base, arm)
        except OptionError as exc:
            issues.append(Issue(path, str(exc), name, exc.expected))
            continue
        rng, how = parameter_range(s.ranges.get(name), name, p, s.range)
        at = f"robustness.sensitivity.ranges.{name}" if how != "scale" else "robustness.sensitivity.range"
        issues += _check_range(at, rng, p, arm, base)
    for name in s.ranges:
        if name not in s.parameters:
            issues.append(_name_issue(f"robustness.sensitivity.ranges.{name}", name, s.parameters, "parameter"))
    return issues


def _check_map(m: MapSpec, sens: SensitivitySpec | None, arm, base) -> list[Issue]:
    issues: list[Issue] = []
    scale = sens.range if sens is not None else list(DEFAULT_RANGE)
    ps = []
    for axis in ("x", "y"):
        path = f"robustness.map.{axis}"
        p, bad = _param_issue(path, getattr(m, axis), arm, sensitivity=True)
        issues += bad
        ps.append(p)
        if p is None:
            continue
        rng, _ = parameter_range(getattr(m, f"{axis}_range"), p.name, p, scale)
        issues += _check_range(f"robustness.map.{axis}_range", rng, p, arm, base)
    if not issues and ps[0].name == ps[1].name:
        issues.append(Issue("robustness.map.y", "the map needs two different parameters", m.y,
                            f"a parameter other than {m.x!r}"))
    return issues


def sensitivity_values(s: SensitivitySpec, p, arm, base):
    """The grid of parameter ``p`` of a sensitivity curve (its range, ``points``, plus the nominal)."""
    rng, _ = parameter_range(s.ranges.get(p.name), p.name, p, s.range)
    return sensitivity_grid(rng, s.points, p.nominal(base, arm))


def map_values(m: MapSpec, sens: SensitivitySpec | None, px, py, arm, base):
    """The two axes of the map (each its range, its points, plus the nominal)."""
    scale = sens.range if sens is not None else list(DEFAULT_RANGE)
    nx, ny = m.shape
    rx, _ = parameter_range(m.x_range, px.name, px, scale)
    ry, _ = parameter_range(m.y_range, py.name, py, scale)
    return (sensitivity_grid(rx, nx, px.nominal(base, arm)), sensitivity_grid(ry, ny, py.nominal(base, arm)))




# ----------------------------------------------------------------------------- what the analyses run
REFERENCE_NAME = "reference"
"""Name of the implicit rigid computed-torque reference when the study has no ``rigid`` planner."""


def reference_planner(study):
    """The reference planner spec: ``[robustness] reference``, else the first ``rigid`` planner, else an implicit
    :class:`~flexopt.studies.planners.RigidPlanner` named :data:`REFERENCE_NAME`."""
    from .planners import RigidPlanner

    rb = study.robustness
    if rb.reference is not None:
        return study.planner(rb.reference)
    for p in study.planners:
        if p.kind == "rigid":
            return p
    return RigidPlanner(kind="rigid", name=REFERENCE_NAME)


def analysis_pairs(study, spec) -> list:
    """The (planner spec, t_f) pairs an analysis runs: its ``planners`` and ``tf`` selection, else
    ``[robustness]``'s, else every planner at its own t_f."""
    rb = study.robustness
    sel = spec.planners or rb.planners or [p.label for p in study.planners]
    tfs = spec.tf or rb.tf
    return [(p, tf) for p in study.planners if p.label in sel for tf in study.planner_tfs(p)
            if tfs is None or any(_tf_close(tf, x) for x in tfs)]


def monte_carlo_plants(study) -> tuple[list, Any, int] | None:
    """(plants, drawn values, seed) of ``[robustness.monte_carlo]`` (None without one): the one draw of the
    Monte Carlo plants, used by the analysis and by ``[adapt]`` (each adapted plan runs on the same plants)."""
    from ..simulation.robustness import draw_plants

    rb = study.robustness
    if rb is None or rb.monte_carlo is None:
        return None
    mc = rb.monte_carlo
    seed = mc.seed if mc.seed is not None else study.simulation.seed
    plants, draws = draw_plants(mc.built(), mc.n, seed, study.arm.build(), base_plant(study))
    return plants, draws, seed


def monte_carlo_tfs(study) -> list[float] | None:
    """The t_f values the Monte Carlo runs at (None: every planner's own)."""
    rb = study.robustness
    if rb is None or rb.monte_carlo is None:
        return None
    return rb.monte_carlo.tf or rb.tf
