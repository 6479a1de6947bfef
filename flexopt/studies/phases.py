"""The jobs of a study's parts: plans, closed-loop runs, the t_f sweep and ``[adapt]`` (the robustness part's
chunks are in :mod:`flexopt.studies.robustness`).

Each builder turns the validated study into :class:`~flexopt.studies.jobs.Job` lists: a task record
(:mod:`flexopt.studies.records`), the key of everything that determines its result
(:func:`~flexopt.studies.jobs.key`), the labels the tables need and a cost hint.  Orchestration only:
not part of the cache key.
"""

from __future__ import annotations

from dataclasses import replace

from ..simulation import Perturbation

from .jobs import Job, Labels, key, tf_label
from .records import AdaptTask, PlanTask, RunRecord, RunTask, Setup, SpecRef, SweepTask
from .robustness_spec import monte_carlo_plants, monte_carlo_tfs
from .schema import Study, TfGrid
from .tables import RemediesSetup

__all__ = ["setup_of", "planner_ref", "controller_data", "run_cost", "plan_job", "plan_jobs", "run_jobs",
           "sweep_jobs", "adapt_jobs", "adapt_setup", "remedies_setup", "SAMPLES_PER_RECURSION"]

#: closed-loop samples costing about one backward recursion (orders tasks; never part of a result)
SAMPLES_PER_RECURSION = 50.0


def setup_of(study: Study) -> Setup:
    """What every task of ``study`` shares (:class:`~flexopt.studies.records.Setup`)."""
    return Setup(arm=study.arm.model_dump(mode="json"), theta0=list(study.motion.theta0),
                 thetaf=list(study.motion.thetaf), rtol=study.simulation.rtol, atol=study.simulation.atol,
                 limits=study.limits.model_dump(mode="json"))


def planner_ref(p) -> SpecRef:
    """A planner spec as task data: its physics and the module that registers its kind."""
    return SpecRef(p.physics(), type(p).__module__)


def _sizes(study: Study) -> tuple[int, int]:
    """(n joints, n_e modes) of the study's arm."""
    return study.arm.n_links, sum(study.arm.modes_tuple())


def run_cost(tf: float, sim: dict) -> float:
    """Rough cost of one closed-loop run, in recursions: its samples (a 1 ms guess for continuous control)."""
    Ts = sim["sample_period"]
    Ts = float(Ts) if isinstance(Ts, (int, float)) and Ts > 0 else 1e-3
    return 1.0 + (tf + float(sim["t_after"])) / Ts / SAMPLES_PER_RECURSION


def controller_data(study: Study, c) -> tuple[SpecRef, dict]:
    """(the controller as task data, simulation data with the controller's period) of one controller's runs."""
    sim = (study.simulation if c.loop is None else study.simulation.on_loop(c.loop)).model_dump(mode="json")
    if c.sample_period is not None:
        sim["sample_period"] = c.sample_period
    return SpecRef(c.physics(), type(c).__module__), sim


def _controller_labels(c, sim: dict) -> dict:
    sp = sim["sample_period"]
    return {"controller": c.label, "controller_kind": c.kind, "sample_period": None if sp == "continuous" else float(sp),
            "loop": sim["loop"] or "custom"}


def plan_job(study: Study, p, q, tf: float, setup: Setup, variant: bool = False) -> Job:
    """The plan job of planner entry ``p`` (or its variant ``q``) at ``t_f``."""
    ref = planner_ref(q)
    m = q.physics()["m"] if "m" in q.physics() else None
    name = f"{p.label}-{tf_label(tf)}" + (f"-m{m}" if variant else "")
    k = key("plan", setup.arm, setup.theta0, setup.thetaf, tf, ref.data, setup.rtol, setup.atol,
            *([setup.limits] if q.uses_limits else []))
    labels = Labels(tf=tf, planner=p.label, kind=p.kind, role=p.role, m=m, variant=variant,
                    cross_check=getattr(p, "cross_check", None))
    return Job("points/plan", name, k, PlanTask(setup=setup, tf=tf, planner=ref), labels,
               cost=q.cost_hint(*_sizes(study)))


def plan_jobs(study: Study, setup: Setup) -> list[Job]:
    """Every planner entry (and its variants) at each of its t_f."""
    return [plan_job(study, p, q, tf, setup, q is not p) for p in study.planners for tf in study.planner_tfs(p)
            for q in [p, *p.variants()]]


def _not_run(plan: Job) -> RunRecord:
    """The record of a run whose plan did not succeed (never computed)."""
    r = plan.result
    status = "skipped" if r is not None and r.status in ("skipped", "diverged") else "failed"
    return RunRecord(status=status, message=f"plan {r.status if r else 'missing'}: {r.message if r else ''}")


def run_jobs(study: Study, setup: Setup, plans: list[Job]) -> list[Job]:
    """Every planned run (planner x t_f x scenario x controller); the key of a run needs its plan's trajectory:
    before the plans ran these are the names only (a run of a failed plan is recorded, never computed)."""
    jobs = []
    many = len(study.controller_specs) > 1
    for pj in plans:
        if pj.labels.variant:
            continue
        for sc in study.scenarios:
            scd = sc.physics()
            for c in study.controller_specs:
                if not c.applies(pj.labels.planner, pj.labels.tf, sc.name):
                    continue
                ctrl, sim = controller_data(study, c)
                name = f"{pj.name}-{sc.name}" + (f"-{c.label}" if many else "")
                labels = replace(pj.labels, scenario=sc.name, **_controller_labels(c, sim))
                cost = run_cost(pj.labels.tf, sim)
                plan = pj.result
                if plan is None or plan.status != "success":
                    jobs.append(Job("points/run", name, "", None, labels, cost, plan=pj, result=_not_run(pj)))
                    continue
                planned = plan.planned_gain  # the gains a plan was shaped for, if it records them
                task = RunTask(setup=setup, planner=pj.task.planner, trajectory=plan.trajectory, controller=ctrl,
                               simulation=sim, scenario=scd, series=True, planned_gain=planned or None)
                k = key("run", setup.arm, plan.trajectory, task.planner.data, ctrl.data, sim, scd, setup.rtol,
                        setup.atol, *([planned] if planned else []))
                jobs.append(Job("points/run", name, k, task, labels, cost, plan=pj))
    return jobs


def adapt_setup(study: Study) -> tuple:
    """(scenario, controller, re-planning planner or None, t_f list) of the study's ``[adapt]`` section."""
    a = study.adapt
    sc = (next(s for s in study.scenarios if s.name == a.scenario) if a.scenario is not None
          else next(s for s in study.scenarios if s.build(0).changes_parameters))
    c = study.controller_named(a.controller) if a.controller is not None else study.controller_specs[0]
    p = study.planner(a.planner) if a.planner is not None else None
    return sc, c, p, (list(a.tf) if a.tf is not None else study.motion.tf_list)


def adapt_jobs(study: Study, setup: Setup) -> list[Job]:
    """One ``adapt`` task per t_f of ``[adapt]``."""
    sc, c, p, tfs = adapt_setup(study)
    ctrl, sim = controller_data(study, c)
    mc = monte_carlo_plants(study)  # each adapted plan also runs on the Monte Carlo plants (the same draw)
    mc_plants = [pert.as_dict() for pert in mc[0]] if mc is not None else []
    mc_tfs = monte_carlo_tfs(study)
    adapt = study.adapt.model_dump(mode="json")
    jobs = []
    for tf in tfs:
        ref = planner_ref(p) if p is not None else None
        plants = mc_plants if mc_tfs is None or any(abs(float(tf) - x) <= 1e-9 for x in mc_tfs) else []
        task = AdaptTask(setup=setup, tf=float(tf), adapt=adapt, planner=ref, controller=ctrl, simulation=sim,
                         scenario=sc.physics(), plants=tuple(plants))
        k = key("adapt", setup.arm, float(tf), adapt, None if ref is None else ref.data, ctrl.data, sim, sc.physics(),
                setup.rtol, setup.atol, setup.theta0, setup.thetaf, *([plants] if plants else []))
        labels = Labels(tf=float(tf), scenario=sc.name, controller=c.label, plants=len(plants))
        jobs.append(Job("points/adapt", f"adapt-{tf_label(tf)}-{sc.name}", k, task, labels,
                        cost=(50.0 + study.adapt.iterations * len(plants)) * run_cost(tf, sim)))
    return jobs


def sweep_jobs(study: Study, setup: Setup, grid: TfGrid, planner_grid: TfGrid | None) -> list[Job]:
    """The |e|^2 points of the grid, then the ``[sweep] planners``' closed-loop points on ``planner_grid``."""
    sw = study.sweep
    jobs = []
    for tf in grid.grid():
        k = key("sweep-e2", setup.arm, setup.theta0, setup.thetaf, tf, setup.rtol, setup.atol)
        jobs.append(Job("sweep/points", f"{tf_label(tf)}-e2", k, SweepTask(setup=setup, what="e2", tf=tf),
                        Labels(tf=tf, series="e2"), cost=1.0))
    if sw is None or not sw.planners:
        return jobs
    c = study.sweep_controller()
    ctrl, sim = controller_data(study, c)
    sc = study.scenarios[0] if sw.scenario is None else next(s for s in study.scenarios if s.name == sw.scenario)
    scd = sc.physics()
    for tf in (planner_grid or grid).grid():
        for name in sw.planners:
            p = study.planner(name)
            ref = planner_ref(p)
            task = SweepTask(setup=setup, what="closed_loop", tf=tf, planner=ref, controller=ctrl, simulation=sim,
                             scenario=scd)
            k = key("sweep-cl", setup.arm, setup.theta0, setup.thetaf, tf, ref.data, ctrl.data, sim, scd, setup.rtol,
                    setup.atol, *([setup.limits] if p.uses_limits else []))
            labels = Labels(tf=tf, series=name, kind=p.kind, role=p.role, scenario=sc.name,
                            **_controller_labels(c, sim))
            jobs.append(Job("sweep/points", f"{tf_label(tf)}-{name}", k, task, labels,
                            cost=p.cost_hint(*_sizes(study)) + run_cost(tf, sim)))
    return jobs


def _is_nominal_plant(pert) -> bool:
    """True for the nominal plant: no parameter, initial-state or measurement error (any noise seed)."""
    a, b = pert.as_dict(), Perturbation().as_dict()
    a.pop("seed", None), b.pop("seed", None)
    return a == b


def remedies_setup(study: Study) -> RemediesSetup | None:
    """What :func:`~flexopt.studies.tables.remedies_table` needs of the study (None: the study writes no
    ``remedies.csv``; it does when it declares ``[adapt]`` or ``[robustness.monte_carlo]``).

    ``nominal``: the first scenario without any error; ``disturbed``: the ``[adapt]`` scenario, else the
    first scenario that changes the plant's parameters; ``method``: the ``[adapt]`` planner, else the first
    ``optimal`` planner, else the first planner of role "method"; ``controllers``: per planner, the
    controllers that run it on the nominal or the disturbed plant."""
    rb_mc = study.robustness is not None and study.robustness.monte_carlo is not None
    if study.adapt is None and not rb_mc:
        return None
    seed = study.simulation.seed
    nominal = next((sc.name for sc in study.scenarios if _is_nominal_plant(sc.build(seed))), None)
    if study.adapt is not None:
        disturbed = adapt_setup(study)[0].name
    else:
        disturbed = next((sc.name for sc in study.scenarios if sc.build(seed).changes_parameters), None)
    method = (study.adapt.planner if study.adapt is not None and study.adapt.planner is not None else
              next((p.label for p in study.planners if p.kind == "optimal"),
                   next((p.label for p in study.planners if p.role == "method"), None)))
    scen = [s for s in (nominal, disturbed) if s is not None]
    controllers = {}
    tfs = {}
    for p in study.planners:
        tfs[p.label] = [float(t) for t in study.planner_tfs(p)]
        controllers[p.label] = [c.label for c in study.controller_specs
                                if any(c.applies(p.label, tf, sc) for tf in tfs[p.label] for sc in scen)]
    return RemediesSetup(planners=tuple((p.label, p.kind, p.role) for p in study.planners), tfs=tfs,
                         controllers=controllers, method=method, nominal=nominal, disturbed=disturbed,
                         monte_carlo=rb_mc,
                         adapt_controller=adapt_setup(study)[1].label if study.adapt is not None else None)
