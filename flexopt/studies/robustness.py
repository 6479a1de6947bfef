"""The robustness part of a study run (``parts=("robustness",)``, ``flexopt robustness STUDY``).

Orchestration only (not part of the cache key): the physics is in
:mod:`flexopt.simulation.robustness`, the task in
:func:`flexopt.studies.tasks.robustness_task`, the tables in
:mod:`flexopt.studies.robustness_tables`.

1. The plans: every selected planner at every selected t_f, and the reference
   (the rigid computed torque) at the same t_f: the same plan points as the
   ``runs`` part (``points/plan``, same keys), so plans made by ``flexopt run``
   are reused and vice versa.
2. The plants: per analysis, one list of :class:`~flexopt.simulation.Perturbation`
   of the base plant (the curve's values, the map's grid, the seeded Monte
   Carlo draws: the same plants for every planner, so that the percentage
   against the reference is paired).
3. The points: one point = one chunk of ``chunk_size`` plants of one plan
   (``robustness/points/<analysis>-<planner>-<tf>-c<k>-<key>.json``), keyed by
   a hash of the plan, the controller, the simulation options and the chunk's
   plants: a re-run (or a larger N, whose first plants are unchanged) computes
   only what is missing.  Tasks are plain data, so every registered backend
   runs them.
4. The results: :class:`~flexopt.simulation.robustness.SensitivityCurve`,
   :class:`~flexopt.simulation.robustness.SensitivityMap`,
   :class:`~flexopt.simulation.robustness.MonteCarloResult` per planner x t_f,
   written as ``sensitivity.csv``, ``sensitivity_map.csv``,
   ``monte_carlo.parquet`` and the summary ``robustness.csv``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .results import MONTE_CARLO, ROBUSTNESS, SENSITIVITY, SENSITIVITY_MAP, ResultStore
from .robustness_spec import _base, map_values, sensitivity_values
from . import robustness_tables as rtables

__all__ = ["RobustnessPart", "Analysis", "run_robustness", "analyses_of", "reference_planner",
           "monte_carlo_plants", "monte_carlo_tfs",
           "ROBUSTNESS_GROUP", "REFERENCE_NAME"]

ROBUSTNESS_GROUP = "robustness/points"
REFERENCE_NAME = "reference"
"""Name of the implicit rigid computed-torque reference when the study has no ``rigid`` planner."""


@dataclass
class Analysis:
    """One declared analysis, resolved: its plants and the (planner, t_f) pairs it runs."""

    kind: str
    name: str
    spec: Any
    pairs: list
    plants: list
    extra: dict = field(default_factory=dict)


@dataclass
class RobustnessPart:
    """What the robustness part did: its jobs per group (for the counts and failures), files, results."""

    jobs: dict
    files: list
    results: list
    missing: list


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


def _pairs(study, spec) -> list:
    rb = study.robustness
    sel = spec.planners or rb.planners or [p.label for p in study.planners]
    tfs = spec.tf or rb.tf
    return [(p, tf) for p in study.planners if p.label in sel for tf in study.planner_tfs(p)
            if tfs is None or any(abs(tf - x) <= 1e-9 for x in tfs)]


def analyses_of(study) -> list[Analysis]:
    """The declared analyses with their plants (the Monte Carlo drawn here, seeded)."""
    from ..simulation.robustness import curve_plants, map_plants, plant_parameter

    rb = study.robustness
    arm = study.arm.build()
    base = _base(study)
    out = []
    if rb.sensitivity is not None:
        s = rb.sensitivity
        for name in s.parameters:
            p = plant_parameter(name, arm, sensitivity=True)
            values = sensitivity_values(s, p, arm, base)
            out.append(Analysis("sensitivity", f"sensitivity-{p.name}", s, _pairs(study, s),
                                curve_plants(p, values, arm, base),
                                {"parameter": p.name, "values": values, "nominal": p.nominal(base, arm)}))
    if rb.map is not None:
        m = rb.map
        px, py = plant_parameter(m.x, arm, sensitivity=True), plant_parameter(m.y, arm, sensitivity=True)
        xs, ys = map_values(m, rb.sensitivity, px, py, arm, base)
        out.append(Analysis("map", "map", m, _pairs(study, m), map_plants(px, py, xs, ys, arm, base),
                            {"x_parameter": px.name, "y_parameter": py.name, "x": xs, "y": ys,
                             "nominal": (px.nominal(base, arm), py.nominal(base, arm))}))
    if rb.monte_carlo is not None:
        plants, draws, seed = monte_carlo_plants(study)
        out.append(Analysis("monte_carlo", "monte_carlo", rb.monte_carlo, _pairs(study, rb.monte_carlo), plants,
                            {"draws": draws, "seed": seed}))
    return out


def monte_carlo_plants(study) -> tuple[list, Any, int] | None:
    """(plants, drawn values, seed) of ``[robustness.monte_carlo]`` (None without one): the one draw of the
    Monte Carlo plants, used by the analysis and by ``[adapt]`` (each adapted plan runs on the same plants)."""
    from ..simulation.robustness import draw_plants

    rb = study.robustness
    if rb is None or rb.monte_carlo is None:
        return None
    mc = rb.monte_carlo
    seed = mc.seed if mc.seed is not None else study.simulation.seed
    plants, draws = draw_plants(mc.built(), mc.n, seed, study.arm.build(), _base(study))
    return plants, draws, seed


def monte_carlo_tfs(study) -> list[float] | None:
    """The t_f values the Monte Carlo runs at (None: every planner's own)."""
    rb = study.robustness
    if rb is None or rb.monte_carlo is None:
        return None
    return rb.monte_carlo.tf or rb.tf


def run_robustness(study, common: dict, store: ResultStore, backend, progress) -> RobustnessPart:
    """Plan, run every chunk of plants of every plan (cached per point), build the results, write the tables."""
    from .runner import _controller_data, _execute, _Job, _key, _plan_job, _planner_payload, _run_cost, _tf_label

    rb = study.robustness
    ref = reference_planner(study)
    analyses = analyses_of(study)
    plans: dict[tuple[str, float], _Job] = {}
    for a in analyses:
        for p, tf in a.pairs + [(ref, tf) for tf in dict.fromkeys(tf for _, tf in a.pairs)]:
            if (p.label, tf) not in plans:
                plans[(p.label, tf)] = _plan_job(study, p, p, tf, common)
    _execute(list(plans.values()), store, backend, progress, "robustness plans")

    ctrl_specs: dict[str, object] = {}
    size = rb.chunk_size
    chunks: list[_Job] = []
    for a in analyses:
        labels = list(dict.fromkeys([(p.label, tf) for p, tf in a.pairs]
                                    + [(ref.label, tf) for _, tf in a.pairs]))
        plant_data = [pert.as_dict() for pert in a.plants]
        for label, tf in labels:
            pj = plans[(label, tf)]
            if (pj.result or {}).get("status") != "success":
                continue
            pl = {k: pj.payload[k] for k in ("planner", "planner_module")}
            ctrl_specs[label] = rb.controller_for(study, label)
            ctrl, sim = _controller_data(study, ctrl_specs[label])
            for c, start in enumerate(range(0, len(plant_data), size)):
                part = plant_data[start:start + size]
                planned = pj.result.get("planned_gain")  # the gains a plan was shaped for, if it records them
                payload = {**common, "task": "robustness", **pl, "trajectory": pj.result["trajectory"],
                           "controller": ctrl, "simulation": sim, "plants": part, "stability": rb.stability,
                           **({"planned_gain": planned} if planned else {})}
                key = _key("robustness", common["arm"], pj.result["trajectory"], pl["planner"], ctrl, sim, part,
                           common["rtol"], common["atol"], rb.stability, *([planned] if planned else []))
                chunks.append(_Job(ROBUSTNESS_GROUP, f"{a.name}-{label}-{_tf_label(tf)}-c{c:03d}", key, payload,
                                   meta={"analysis": a.name, "planner": label, "tf": tf, "start": start,
                                         "count": len(part), "cost": len(part) * _run_cost(tf, sim)}))
    _execute(chunks, store, backend, progress, "robustness")

    results, missing = rtables.build_results(analyses, ref, plans, chunks,
                                             lambda label: rb.controller_for(study, label).label)
    store.write_csv(SENSITIVITY, rtables.sensitivity_table(results))
    store.write_csv(SENSITIVITY_MAP, rtables.map_table(results))
    store.write_parquet(MONTE_CARLO, rtables.monte_carlo_table(results))
    store.write_csv(ROBUSTNESS, rtables.summary_table(results, missing))
    return RobustnessPart(jobs={"robustness_plan": list(plans.values()), "robustness": chunks},
                          files=[SENSITIVITY, SENSITIVITY_MAP, MONTE_CARLO, ROBUSTNESS], results=results,
                          missing=missing)
