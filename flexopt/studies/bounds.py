"""Resource bounds of a study, estimated before anything runs: samples, memory, equation generation.

A study file can ask for more than any machine gives: ``sample_period = 1e-9``
(7e9 controller samples per run), ``t_after = 1e6``, ``tf = 1e6``, a fine
``output_period`` under continuous control, a long sweep, an arm whose
equations take hours to derive.  :func:`estimate` computes, from the study
alone (nothing is built or run), what every task will need; :meth:`StudyEstimate.issues`
compares the totals with the :class:`Limits` and names the key responsible
and the estimate.  The runner refuses a study that exceeds a limit (exit 2,
nothing written); the CLI raises a limit with its option.

The limits are declared once, in :data:`LIMITS` (name, default, CLI option,
unit, what it bounds); :class:`Limits` and the CLI options are built from it.

==================  =========  ====================  =================================================
limit               default    CLI option            bounds
==================  =========  ====================  =================================================
``max_samples``     2e7        ``--max-samples``     total work: controller samples of every closed loop
                                                     (times the plant's integrator steps per sample when
                                                     the plant is stiffer) plus the integrator steps of
                                                     every backward recursion
``max_memory``      4 GiB      ``--max-memory``      peak memory: the ``workers`` largest tasks at once,
                                                     the tables of the stored time series, the processes
``max_generation``  600 s      ``--max-generation``  tracing and compiling the kernels of an arm
                                                     structure that are not in the cache yet
==================  =========  ====================  =================================================

The estimates are conservative models calibrated on the development machine
(see the constants below): per closed-loop sample ~40 + 7.5 N doubles
(measured 545 B at N = 4 and 660 B at N = 6, with a 1.5 margin), a backward
recursion ~10 DOP853 steps per period of the fastest clamped mode, and the
time to a ready model from an empty cache (:func:`generation_seconds`): the
straight-line kernels of a small structure grow with its traced operations
(at most :data:`flexopt.model.unrolled.DEFAULT_BUDGET`), the generic kernels
beyond are compiled once for every structure.  The recursive model bounds
that time for every valid arm (up to 6 links x 6 modes) well inside the
default limit; the limit stays for a user who wants a tighter one (a CI
job on a cold cache).  They bound orders of magnitude, not seconds.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields, replace
from functools import lru_cache
from typing import Any

from .errors import Issue

__all__ = ["LIMITS", "LimitSpec", "Limits", "TaskEstimate", "StudyEstimate", "estimate", "parse_quantity",
           "format_quantity", "generation_seconds"]


# ----------------------------------------------------------------------------- the limits (declared once)
_SIZES = {"": 1, "b": 1, "k": 1e3, "kb": 1e3, "m": 1e6, "mb": 1e6, "g": 1e9, "gb": 1e9, "t": 1e12, "tb": 1e12,
          "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}


def parse_quantity(text: str, unit: str) -> float:
    """``"8GiB"``, ``"500MB"``, ``"1e8"``, ``"20m"`` (minutes for seconds) -> a positive number; ValueError."""
    s = str(text).strip().lower().replace(" ", "")
    m = re.fullmatch(r"([0-9.]+(?:e[+-]?[0-9]+)?)([a-z]*)", s)
    if not m:
        raise ValueError(f"{text!r} is not a number")
    x, suffix = float(m.group(1)), m.group(2)
    if unit == "bytes":
        if suffix not in _SIZES:
            raise ValueError(f"{text!r}: unknown size suffix {suffix!r} (use e.g. 512MiB, 8GiB, 8GB)")
        x *= _SIZES[suffix]
    elif unit == "s":
        scale = {"": 1, "s": 1, "m": 60, "min": 60, "h": 3600}
        if suffix not in scale:
            raise ValueError(f"{text!r}: unknown time suffix {suffix!r} (use s, min or h)")
        x *= scale[suffix]
    elif suffix:
        raise ValueError(f"{text!r}: expected a plain number")
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"{text!r} must be a positive number")
    return x


def format_quantity(x: float, unit: str) -> str:
    """A value for people: bytes as kiB/MiB/GiB/TiB, seconds as s/min/h, counts as 1.2e+07."""
    if unit == "bytes":
        for suffix, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("kiB", 2**10)):
            if x >= size:
                return f"{x / size:.3g} {suffix}"
        return f"{x:.0f} B"
    if unit == "s":
        return f"{x / 3600:.3g} h" if x >= 7200 else f"{x / 60:.3g} min" if x >= 120 else f"{x:.3g} s"
    return f"{x:.3g}"


@dataclass(frozen=True)
class LimitSpec:
    """One resource limit: its name (a :class:`Limits` field), default, unit, CLI option and meaning."""

    name: str
    default: float
    unit: str
    option: str
    help: str

    def parse(self, text: str) -> float:
        """The CLI text of the limit as a number in its unit (ValueError naming the option)."""
        try:
            return parse_quantity(text, self.unit)
        except ValueError as exc:
            raise ValueError(f"{self.option}: {exc}") from None


LIMITS: dict[str, LimitSpec] = {s.name: s for s in (
    LimitSpec("max_samples", 2e7, "samples", "--max-samples",
              "Largest total work: controller samples of every closed loop plus backward-recursion steps "
              "(default 2e7)."),
    LimitSpec("max_memory", 4 * 2**30, "bytes", "--max-memory",
              "Largest estimated peak memory, e.g. 8GiB (default 4GiB)."),
    LimitSpec("max_generation", 600.0, "s", "--max-generation",
              "Longest estimated compilation of an arm's kernels not yet cached, e.g. 30min (default 600 s)."),
)}
"""The resource limits, declared once: the :class:`Limits` fields and the CLI options come from here."""


@dataclass(frozen=True)
class Limits:
    """Resource limits of a run (defaults: :data:`LIMITS`)."""

    max_samples: float = LIMITS["max_samples"].default
    max_memory: float = LIMITS["max_memory"].default
    max_generation: float = LIMITS["max_generation"].default

    @classmethod
    def from_text(cls, **texts: str | None) -> "Limits":
        """Limits from CLI texts (``max_memory="8GiB"``); None keeps the default; ValueError on bad text."""
        return cls(**{k: LIMITS[k].parse(v) for k, v in texts.items() if v is not None})


assert {f.name for f in fields(Limits)} == set(LIMITS)  # one declaration

# ----------------------------------------------------------------------------- calibration constants
BYTES_PER_SAMPLE = (8.0 * 1.5 * 40.0, 8.0 * 1.5 * 7.5)
"""(base, per coordinate) bytes of one closed-loop controller sample (desired motion, plant state, torques,
measurements, gains, noise, metrics), with a 1.5 margin on the measured 545 B (N = 4), 660 B (N = 6)."""
BYTES_PER_STORED_VALUE = 200.0
"""One stored time-series value in the main process: the point's JSON list and the long timeseries table."""
BYTES_PER_PROCESS = 300 * 2**20
"""A worker process: interpreter, numpy, numba, compiled kernels."""
STEPS_PER_PERIOD = 10.0
"""DOP853 steps per period of the fastest mode at rtol = 1e-8 (measured 3-7, Table-1 arm)."""
STEP_OVERHEAD = 50.0
"""Steps of a recursion besides the oscillation (start, the end of the motion)."""
BYTES_PER_STEP_AND_STATE = 8.0 * 11
"""Dense output of a recursion per step and per elastic state (nodes, values, 8 dense rows, margin)."""
GENERIC_READY_S = 90.0
"""Seconds to compile the generic kernels (model, backward recursion, sample loop) from an empty cache: once
for every structure beyond the straight-line budget.  Measured on the development machine (one core, CPU
time): the generic model kernels of 4 links x 2 modes alone, 15 s; the whole pipeline is not measured for
the generic kernels: this is the straight-line figure of the largest budget rounded up."""
UNROLLED_READY_S = (50.0, 0.012)
"""(base, per traced operation) seconds to trace and compile a straight-line structure's kernels (the model's
and its copies of the recursion and the sample loop) from an empty cache, up to
:data:`flexopt.model.unrolled.DEFAULT_BUDGET` operations.  Fitted to the development machine (CPU time of a
fresh process running a recursion and a closed loop, ``bench/compile_bench.py``'s child, empty
``FLEXOPT_CACHE``): Table 1, 2 x 2 (578 operations), 56 s; three_link, 3 x 2 (1350 operations), 65 s."""
REF_PERIOD, REF_SPAN, REF_OUTPUT = 1e-3, 10.0, 1e-2
"""Typical controller period, simulated span and output period (s): to name the key that drives an estimate."""


_STRUCTURES: dict[tuple, tuple[str, str, int]] = {}


def _structure(arm) -> tuple[str, str, int]:
    """(backend, structure key, traced operations) of the model of ``arm``, memoised per structure.

    Describes the :class:`~flexopt.model.dynamics.ArmModel` (:func:`flexopt.model.structure.arm_structure`:
    mode shapes and the backend's choice, a trace of the structure for small arms), never builds its compiled
    kernels nor imports them."""
    key = (arm.n, tuple(arm.modes), arm.gravity != 0)
    if key not in _STRUCTURES:
        from ..model import unrolled
        from ..model.structure import arm_structure

        try:
            st = arm_structure(arm)
            _STRUCTURES[key] = (st.backend, st.key, st.operations)
        except Exception:  # noqa: BLE001 - an estimate: the run reports the model's own error
            small = arm.n + sum(arm.modes) <= 12
            return ("unrolled", "", unrolled.DEFAULT_BUDGET) if small else ("generic", "generic", 0)
    return _STRUCTURES[key]


def generation_seconds(arm, cached: bool | None = None) -> float:
    """Estimated seconds before a process can compute with ``arm``: tracing and compiling its kernels (the
    model's, the backward recursion's, the sample loop's) from an empty cache; 0 when they are cached
    (``cached=None``: look in the per-user cache, :mod:`flexopt.numerics.paths`)."""
    from ..numerics.paths import cache_root, numba_cache_dir

    backend, key, ops = _structure(arm)
    if cached is None:
        if backend == "unrolled":
            cached = (cache_root() / "generated" / f"flexopt_unrolled_{key}.py").exists()
        else:
            cached = any((numba_cache_dir() / "model").glob("kernels.forward_dynamics-*.nbi"))
    if cached:
        return 0.0
    if backend == "unrolled":
        base, per_op = UNROLLED_READY_S
        return base + per_op * ops
    return GENERIC_READY_S


# ----------------------------------------------------------------------------- estimates
@dataclass(frozen=True)
class TaskEstimate:
    """What one task needs: work (samples and steps), peak memory, and the key that drives it."""

    what: str
    samples: float
    memory: float
    key: str
    value: Any
    formula: str
    stored: float = 0.0


@dataclass(frozen=True)
class StudyEstimate:
    """Every task's estimate, the generation of the arm's equations, and the totals (see :func:`estimate`)."""

    tasks: tuple[TaskEstimate, ...]
    workers: int
    generation_s: float = 0.0
    generation_key: str = "arm.modes"
    generation_value: Any = None
    structure: str = ""

    @property
    def total_samples(self) -> float:
        """Total integration samples and steps of the study."""
        return float(sum(t.samples for t in self.tasks))

    @property
    def stored_values(self) -> float:
        """Time-series values the tables hold."""
        return float(sum(t.stored for t in self.tasks))

    @property
    def peak_memory(self) -> float:
        """The ``workers`` largest tasks at once, the tables, and the processes (bytes)."""
        big = sorted((t.memory for t in self.tasks), reverse=True)[: max(1, self.workers)]
        return float(sum(big) + self.stored_values * BYTES_PER_STORED_VALUE
                     + BYTES_PER_PROCESS * (1 + (self.workers if self.workers > 1 else 0)))

    def describe(self) -> str:
        """One line: total samples, peak memory, generation time."""
        out = (f"~{format_quantity(self.total_samples, 'samples')} samples, "
               f"peak ~{format_quantity(self.peak_memory, 'bytes')}")
        if self.generation_s:
            out += f", kernels ~{format_quantity(self.generation_s, 's')} to compile"
        return out

    def issues(self, limits: Limits) -> list[Issue]:
        """The limits this study exceeds, each at the key that drives it, with the estimate."""
        out: list[Issue] = []
        if self.tasks and self.total_samples > limits.max_samples:
            top = max(self.tasks, key=lambda t: t.samples)
            out.append(Issue(top.key, f"the study needs ~{format_quantity(self.total_samples, 'samples')} "
                             f"integration samples (largest: {top.what}, ~{format_quantity(top.samples, 'samples')}"
                             f" = {top.formula}), above the limit of {format_quantity(limits.max_samples, 'x')}",
                             top.value, f"a smaller study, or raise {LIMITS['max_samples'].option}"))
        if self.tasks and self.peak_memory > limits.max_memory:
            top = max(self.tasks, key=lambda t: t.memory + t.stored * BYTES_PER_STORED_VALUE)
            out.append(Issue(top.key, f"the study needs ~{format_quantity(self.peak_memory, 'bytes')} of memory "
                             f"(largest: {top.what}, ~{format_quantity(top.memory, 'bytes')}, {top.formula}), "
                             f"above the limit of {format_quantity(limits.max_memory, 'bytes')}",
                             top.value, f"a smaller study, or raise {LIMITS['max_memory'].option}"))
        if self.generation_s > limits.max_generation:
            out.append(Issue(self.generation_key, f"compiling the kernels of {self.structure} takes "
                             f"~{format_quantity(self.generation_s, 's')} (not in the cache yet), above the "
                             f"limit of {format_quantity(limits.max_generation, 's')}", self.generation_value,
                             f"fewer links or modes, or raise {LIMITS['max_generation'].option}"))
        return out


@lru_cache(maxsize=64)
def _fastest_mode_hz(links: tuple) -> float:
    """Frequency (Hz) of the fastest clamped mode of the links (the arm's fastest mode, roughly)."""
    from ..model.modes import modes_for_link

    return max(float(max(modes_for_link(l).omega)) for l in links) / (2 * math.pi)


def _recursion_step_cap() -> int:
    """The backward recursion's own step limit (its ``max_steps`` default): a recursion never takes more."""
    from ..control.defaults import RECURSION_MAX_STEPS

    return int(RECURSION_MAX_STEPS)


class _Context:
    """What the estimates need from a study: sizes, the fastest modes, and where each value is declared."""

    def __init__(self, study):
        self.study = study
        arm = study.arm.build()
        self.arm = arm
        self.n = arm.n
        self.N = arm.n + sum(arm.modes)
        self.ne = self.N - self.n
        self.f_max = _fastest_mode_hz(tuple(arm.links))
        self.rtol = float(study.simulation.rtol)

    def steps_factor(self) -> float:
        """DOP853 steps grow like rtol^(-1/8) (8th order)."""
        return (1e-8 / min(self.rtol, 1e-2)) ** 0.125

    def recursion(self, tf: float, tf_key: str, what: str) -> TaskEstimate:
        cap = _recursion_step_cap()
        steps = STEP_OVERHEAD + STEPS_PER_PERIOD * self.steps_factor() * tf * self.f_max
        steps = min(steps, float(cap))  # the recursion stops at its step limit ("failed")
        mem = steps * BYTES_PER_STEP_AND_STATE * 2 * self.ne
        return TaskEstimate(what, steps, mem, tf_key, tf,
                            f"t_f x f_max x {STEPS_PER_PERIOD:g} = {tf:g} s x {self.f_max:.3g} Hz x "
                            f"{STEPS_PER_PERIOD:g} steps (at most {cap})")

    def closed_loop(self, tf: float, tf_key: str, scenario, controller, c_index: int | None, what: str,
                    store: bool, method: bool) -> TaskEstimate:
        sim = self.study.simulation
        period = controller.sample_period if controller.sample_period is not None else sim.sample_period
        if controller.sample_period is None:
            p_key = "simulation.sample_period"
        elif c_index is None:
            p_key = "controller.sample_period"
        else:
            p_key = f"controllers[{c_index}].sample_period"
        out_period, pert = self._built(scenario, controller)
        span = tf + float(sim.t_after)
        stored = (span / out_period + 1) * (1 + 7 * self.n) if store else 0.0
        f_plant = self.f_max * math.sqrt(max(pert.EI_scale, 1e-12) / max(pert.m_tip_scale, 1e-12))
        span_key, span_value = ("simulation.t_after", float(sim.t_after)) if sim.t_after > tf else (tf_key, tf)
        if period == "continuous":
            n_out = span / out_period + 1
            steps = STEP_OVERHEAD + STEPS_PER_PERIOD * span * f_plant
            samples = steps
            mem = n_out * (BYTES_PER_SAMPLE[0] + BYTES_PER_SAMPLE[1] * self.N)
            f_out = REF_OUTPUT / out_period
            key, value = (("simulation.output_period", sim.output_period) if f_out > span / REF_SPAN
                          else (span_key, span_value))
            formula = (f"(t_f + t_after) / output_period = ({tf:g} + {float(sim.t_after):g}) / {out_period:g} "
                       f"stored samples")
        else:
            Ts = float(period)
            ns = span / Ts + 1
            sub = max(1.0, STEPS_PER_PERIOD * Ts * f_plant)  # plant integrator steps per controller sample
            samples = ns * sub
            mem = ns * (BYTES_PER_SAMPLE[0] + BYTES_PER_SAMPLE[1] * self.N)
            key, value = ((p_key, Ts) if REF_PERIOD / Ts >= span / REF_SPAN else (span_key, span_value))
            formula = (f"(t_f + t_after) / sample_period = ({tf:g} + {float(sim.t_after):g}) / {Ts:g} "
                       "controller samples" + (f" x {sub:.3g} plant steps each" if sub > 1 else ""))
            if sub > 1e3 and pert.EI_scale > 1:
                key, value = f"scenarios[{self._scenario_index(scenario)}].EI_scale", pert.EI_scale
        est = TaskEstimate(what, samples, mem, key, value, formula, stored)
        if method:
            rec = self.recursion(tf, tf_key, what)
            est = TaskEstimate(what, est.samples + rec.samples, est.memory + rec.memory, est.key, est.value,
                               est.formula, stored)
        return est

    def _built(self, scenario, controller):
        """(output period, Perturbation) of a scenario under a controller (built once)."""
        key = (id(scenario), id(controller))
        cache = self.__dict__.setdefault("_cache", {})
        if key not in cache:
            sim = self.study.simulation
            cache[key] = (float(sim.build(controller.sample_period).effective_output_period),
                          scenario.build(sim.seed))
        return cache[key]

    def _scenario_index(self, scenario) -> int:
        return next(i for i, s in enumerate(self.study.scenarios) if s is scenario)

    def tf_key(self, planner) -> str:
        i = next(i for i, p in enumerate(self.study.planners) if p is planner)
        return f"planners[{i}].tf" if planner.tf is not None else "motion.tf"

    def generation(self) -> float:
        return generation_seconds(self.arm)


_ROBUSTNESS_KEYS = {"sensitivity": "robustness.sensitivity.points", "map": "robustness.map.points",
                    "monte_carlo": "robustness.monte_carlo.n"}


def _robustness_tasks(study, ctx, c_index) -> list[TaskEstimate]:
    """The robustness part: per analysis and (planner, t_f), its plants' closed loops (one task per pair,
    the samples of one closed loop times the plants; nothing stored per plant).  The plants are counted
    from the spec (a sensitivity curve's points and its nominal, the map's grid, the Monte Carlo's n),
    not drawn."""
    from .robustness_spec import analysis_pairs, reference_planner  # numba-heavy: only when there is a [robustness]

    rb = study.robustness
    c = study.controller_named(rb.controller) if rb.controller else study.controller_specs[0]
    sc = study.scenarios[0]
    ref = reference_planner(study)
    analyses = []
    if rb.sensitivity is not None:
        analyses += [("sensitivity", f"sensitivity-{name}", rb.sensitivity, rb.sensitivity.points + 1)
                     for name in rb.sensitivity.parameters]
    if rb.map is not None:
        nx, ny = rb.map.shape
        analyses.append(("map", "map", rb.map, nx * ny))
    if rb.monte_carlo is not None:
        analyses.append(("monte_carlo", "monte_carlo", rb.monte_carlo, rb.monte_carlo.n))
    out = []
    for kind, name, spec, n in analyses:
        pairs = analysis_pairs(study, spec)
        pairs = {(p.label, tf): (p, tf) for p, tf in [*pairs, *[(ref, tf) for _, tf in pairs]]}
        for p, tf in pairs.values():
            one = ctx.closed_loop(tf, "robustness.tf", sc, c, c_index(c), "", False, p.role == "method")
            out.append(replace(one, what=f"robustness {name} of {p.label} at t_f = {tf:g} s ({n} plants)",
                               samples=one.samples * n, key=_ROBUSTNESS_KEYS.get(kind, "robustness"), value=n,
                               formula=f"{n} plants x ({one.formula})"))
    return out


def estimate(study, parts: tuple[str, ...] = ("runs", "sweep"), grid=None, planner_grid=None,
             workers: int = 1) -> StudyEstimate:
    """The resources the parts of a study need (the runner's tasks, from the study alone).

    ``grid``, ``planner_grid``: the sweep's t_f grids (default: ``[sweep]``'s), as the runner uses them.
    """
    ctx = _Context(study)
    tasks: list[TaskEstimate] = []
    controllers = study.controller_specs
    many = study.controllers is not None

    def c_index(c) -> int | None:
        return next(i for i, x in enumerate(controllers) if x is c) if many else None

    if "runs" in parts:
        for p in study.planners:
            for tf in study.planner_tfs(p):
                key = ctx.tf_key(p)
                if p.role == "method":
                    tasks.append(ctx.recursion(tf, key, f"plan {p.label} at t_f = {tf:g} s"))
        for p, tf, sc, c in study.closed_loop_runs():
            tasks.append(ctx.closed_loop(tf, ctx.tf_key(p), sc, c, c_index(c),
                                         f"run {p.label} at t_f = {tf:g} s ({sc.name}, {c.label})", True,
                                         p.role == "method"))
    if "sweep" in parts:
        sw = study.sweep
        grid = grid or (sw.tf if sw is not None else None)
        g_key = "sweep.tf" if sw is not None and grid is sw.tf else "--tf"
        if grid is not None:
            for tf in grid.grid():
                tasks.append(ctx.recursion(tf, g_key, f"sweep |e|^2 at t_f = {tf:g} s"))
            names = sw.planners if sw is not None else []
            pg = planner_grid or (sw.planner_tf if sw is not None else None) or grid
            pg_key = g_key if pg is grid else "sweep.planner_tf"
            if names:
                c = study.sweep_controller()
                sc = (study.scenarios[0] if sw.scenario is None
                      else next(s for s in study.scenarios if s.name == sw.scenario))
                for tf in pg.grid():
                    for name in names:
                        p = study.planner(name)
                        tasks.append(ctx.closed_loop(tf, pg_key, sc, c, c_index(c),
                                                     f"sweep {name} at t_f = {tf:g} s", False, p.role == "method"))
    if "robustness" in parts and getattr(study, "robustness", None) is not None:
        tasks += _robustness_tasks(study, ctx, c_index)
    gen = ctx.generation()
    arm = ctx.arm
    modes = list(arm.modes)
    key = "arm.modes" if max(modes) > 1 else ("arm.links" if study.arm.links is not None else "arm.preset")
    value = study.arm.modes if key == "arm.modes" else (len(arm.links) if key == "arm.links" else study.arm.preset)
    return StudyEstimate(tuple(tasks), max(1, int(workers)), gen, key, value,
                         f"a {arm.n}-link arm with modes {tuple(modes)} (N = {ctx.N})"
                         + (" and gravity" if arm.gravity else ""))
