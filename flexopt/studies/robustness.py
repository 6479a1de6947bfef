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

from . import robustness_tables as rtables
from .jobs import Job, Labels, execute, key, tf_label
from .phases import controller_data, plan_job, run_cost
from .records import ChunkTask
from .results import MONTE_CARLO, ROBUSTNESS, SENSITIVITY, SENSITIVITY_MAP, ResultStore
from .robustness_spec import (REFERENCE_NAME, analysis_pairs, base_plant, map_values, monte_carlo_plants,
                              monte_carlo_tfs, reference_planner, sensitivity_values)

__all__ = ["RobustnessPart", "Analysis", "run_robustness", "analyses_of", "reference_planner",
           "monte_carlo_plants", "monte_carlo_tfs",
           "ROBUSTNESS_GROUP", "REFERENCE_NAME"]

ROBUSTNESS_GROUP = "robustness/points"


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


def analyses_of(study) -> list[Analysis]:
    """The declared analyses with their plants (the Monte Carlo drawn here, seeded)."""
    from ..simulation.robustness import curve_plants, map_plants, plant_parameter

    rb = study.robustness
    arm = study.arm.build()
    base = base_plant(study)
    out = []
    if rb.sensitivity is not None:
        s = rb.sensitivity
        for name in s.parameters:
            p = plant_parameter(name, arm, sensitivity=True)
            values = sensitivity_values(s, p, arm, base)
            out.append(Analysis("sensitivity", f"sensitivity-{p.name}", s, analysis_pairs(study, s),
                                curve_plants(p, values, arm, base),
                                {"parameter": p.name, "values": values, "nominal": p.nominal(base, arm)}))
    if rb.map is not None:
        m = rb.map
        px, py = plant_parameter(m.x, arm, sensitivity=True), plant_parameter(m.y, arm, sensitivity=True)
        xs, ys = map_values(m, rb.sensitivity, px, py, arm, base)
        out.append(Analysis("map", "map", m, analysis_pairs(study, m), map_plants(px, py, xs, ys, arm, base),
                            {"x_parameter": px.name, "y_parameter": py.name, "x": xs, "y": ys,
                             "nominal": (px.nominal(base, arm), py.nominal(base, arm))}))
    if rb.monte_carlo is not None:
        plants, draws, seed = monte_carlo_plants(study)
        out.append(Analysis("monte_carlo", "monte_carlo", rb.monte_carlo, analysis_pairs(study, rb.monte_carlo), plants,
                            {"draws": draws, "seed": seed}))
    return out


def run_robustness(study, setup, store: ResultStore, backend, progress) -> RobustnessPart:
    """Plan, run every chunk of plants of every plan (cached per point), build the results, write the tables."""
    rb = study.robustness
    ref = reference_planner(study)
    analyses = analyses_of(study)
    plans: dict[tuple[str, float], Job] = {}
    for a in analyses:
        for p, tf in a.pairs + [(ref, tf) for tf in dict.fromkeys(tf for _, tf in a.pairs)]:
            if (p.label, tf) not in plans:
                plans[(p.label, tf)] = plan_job(study, p, p, tf, setup)
    execute(list(plans.values()), store, backend, progress, "robustness plans")

    size = rb.chunk_size
    chunks: list[Job] = []
    for a in analyses:
        labels = list(dict.fromkeys([(p.label, tf) for p, tf in a.pairs]
                                    + [(ref.label, tf) for _, tf in a.pairs]))
        plant_data = [pert.as_dict() for pert in a.plants]
        for label, tf in labels:
            pj = plans[(label, tf)]
            plan = pj.result
            if plan is None or plan.status != "success":
                continue
            ctrl, sim = controller_data(study, rb.controller_for(study, label))
            planned = plan.planned_gain  # the gains a plan was shaped for, if it records them
            for c, start in enumerate(range(0, len(plant_data), size)):
                part = plant_data[start:start + size]
                task = ChunkTask(setup=setup, planner=pj.task.planner, trajectory=plan.trajectory, controller=ctrl,
                                 simulation=sim, plants=tuple(part), stability=rb.stability,
                                 planned_gain=planned or None)
                k = key("robustness", setup.arm, plan.trajectory, task.planner.data, ctrl.data, sim, part, setup.rtol,
                        setup.atol, rb.stability, *([planned] if planned else []))
                chunks.append(Job(ROBUSTNESS_GROUP, f"{a.name}-{label}-{tf_label(tf)}-c{c:03d}", k, task,
                                  Labels(tf=tf, planner=label, analysis=a.name, start=start, count=len(part)),
                                  cost=len(part) * run_cost(tf, sim)))
    execute(chunks, store, backend, progress, "robustness")

    results, missing = rtables.build_results(analyses, ref, plans, chunks,
                                             lambda label: rb.controller_for(study, label).label)
    store.write_csv(SENSITIVITY, rtables.sensitivity_table(results))
    store.write_csv(SENSITIVITY_MAP, rtables.map_table(results))
    store.write_parquet(MONTE_CARLO, rtables.monte_carlo_table(results))
    store.write_csv(ROBUSTNESS, rtables.summary_table(results, missing))
    return RobustnessPart(jobs={"robustness_plan": list(plans.values()), "robustness": chunks},
                          files=[SENSITIVITY, SENSITIVITY_MAP, MONTE_CARLO, ROBUSTNESS], results=results,
                          missing=missing)
