"""Study layer: schema and error messages, result storage, backends, task functions.

The end-to-end runs (CLI, cache reuse, reports) are in test_cli.py and test_reports.py.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from flexopt.studies import (ProcessBackend, SerialBackend, StudyError, execute_task, load_study, parse_study,
                             parse_tf_grid)
from flexopt.studies import backend as backend_mod
from flexopt.studies import results as results_mod
from flexopt.studies import jobs as jobs_mod
from flexopt.studies import phases as phases_mod
from flexopt.studies import runner as runner_mod
from flexopt.studies.results import ResultStore, atomic_write_text, load_results, ResultsError
from flexopt.studies.records import PlanRecord
from flexopt.studies.schema import spec_hash

ROOT = Path(__file__).resolve().parents[1]
STUDIES = sorted((ROOT / "studies").glob("*.toml"))

BASE = """
[arm]
preset = "table1"

[motion]
theta0 = [0.0, 0.0]
thetaf = [1.5707963, 1.5707963]
tf = 5.0

[[planners]]
kind = "quintic"
"""


def _err(text: str) -> StudyError:
    with pytest.raises(StudyError) as info:
        parse_study(text, "bad.toml")
    return info.value


# ----------------------------------------------------------------------------- schema
def test_minimal_study_gets_defaults():
    ld = parse_study(BASE, "minimal.toml")
    s = ld.study
    assert s.name == "minimal"
    assert s.planners[0].label == "quintic"
    (c,) = s.controller_specs
    assert c.kind == "constant" and c.Kp is None and c.label == "constant"  # the paper's gains in the runner
    assert c.sample_period is None and c.runs == [] and s.sweep_controller() is c
    assert s.simulation.sample_period == 0.002 and s.scenarios[0].name == "nominal"
    assert s.report.formats == ["html", "pdf"]
    assert s.arm.n_links == 2 and s.arm.modes_tuple() == (2, 2)
    assert len(ld.sha256) == 64


@pytest.mark.parametrize("path", STUDIES, ids=[p.name for p in STUDIES])
def test_shipped_studies_are_valid(path):
    ld = load_study(path)
    assert ld.study.planners
    arm = ld.study.arm.build()
    assert arm.n == len(ld.study.motion.theta0)


def test_shipped_studies_exist():
    names = {p.name for p in STUDIES}
    assert {"paper.toml", "quick.toml", "sweep.toml", "planners.toml", "fast_motion.toml", "testbed.toml"} <= names


def test_error_names_file_path_value_and_expected():
    e = _err(BASE + "[[planners]]\nkind = 'optimal'\nm = 0\n")
    assert e.file == "bad.toml"
    (issue,) = e.issues
    assert issue.path == "planners[1].m" and issue.value == 0
    assert "bad.toml" in e.summary and "planners[1].m" in e.summary and ">= 1" in e.summary


def test_unknown_key_suggests_the_close_one():
    e = _err(BASE + "[simulation]\nsample_perod = 0.001\n")
    assert e.issues[0].path == "simulation.sample_perod"
    assert "did you mean 'sample_period'" in e.summary


def test_unknown_planner_kind_lists_kinds_and_suggests():
    e = _err(BASE + "[[planners]]\nkind = 'colocation'\n")
    assert e.issues[0].path == "planners[1].kind"
    assert "did you mean 'collocation'" in e.summary
    assert "quintic" in e.issues[0].expected


def test_toml_syntax_error_has_line_and_column():
    text = BASE + "[[planners]\nkind = 'rigid'\n"
    e = _err(text)
    line = text.splitlines().index("[[planners]") + 1
    assert e.issues[0].line == line and e.issues[0].column is not None
    assert f"bad.toml:{line}:" in e.summary
    assert any("^" in d for d in e.detail_lines())


def test_several_problems_are_all_reported():
    e = _err(BASE.replace("tf = 5.0", "tf = -1.0") + "[simulation]\nrtol = 2.0\nseed = -1\n")
    paths = {i.path for i in e.issues}
    assert {"motion.tf", "simulation.rtol", "simulation.seed"} <= paths
    assert "3 problems" in e.summary and len(e.detail_lines()) == 3


def test_vector_lengths_are_checked_against_the_arm():
    e = _err(BASE + "[[planners]]\nkind = 'optimal'\nK1 = [1.0, 2.0]\n")
    assert e.issues[0].path == "planners[1].K1" and "4 entries" in e.issues[0].expected  # n_e = 2 + 2
    e = _err(BASE.replace('preset = "table1"', 'preset = "table1"\nmodes = [2, 1]') +
             "[[scenarios]]\nname = 'x'\ndq0 = [0.0, 0.0, 0.0, 0.0]\n")
    assert e.issues[0].path == "scenarios[0].dq0" and "n_e = 3" in e.issues[0].expected


def test_sweep_planner_reference_is_checked():
    e = _err(BASE + "[sweep]\ntf = [2.0, 3.0]\nplanners = ['quintik']\n")
    assert e.issues[0].path == "sweep.planners[0]" and "did you mean 'quintic'" in e.summary


def test_tf_grids():
    g = parse_tf_grid("1:2:0.25")
    assert g.grid() == [1.0, 1.25, 1.5, 1.75, 2.0]
    assert parse_tf_grid("3,2,2").grid() == [2.0, 3.0]
    for bad in ("1:2", "a:b:c", "2:1:0.1", "1:2:-1", "0,1"):
        with pytest.raises(ValueError, match="--tf"):
            parse_tf_grid(bad)
    s = parse_study(BASE + "[sweep]\ntf = {start = 1.0, stop = 1.3, step = 0.1}\n").study
    assert s.sweep.tf.grid() == [1.0, 1.1, 1.2, 1.3]  # stop included despite rounding


def test_spec_hash_is_stable_and_sensitive():
    a = parse_study(BASE).study
    b = parse_study(BASE.replace("tf = 5.0", "tf = 5.0000001")).study
    assert spec_hash(a) == spec_hash(parse_study(BASE).study)
    assert spec_hash(a) != spec_hash(b)


def test_arm_from_links_builds_the_model_arm():
    text = BASE.replace('preset = "table1"', """modes = [1, 2]
damping = 0.01
[[arm.links]]
length = 1.0
rho = 2.0
EI = 40.0
m_tip = 1.0
[[arm.links]]
length = 0.5
rho = 0.7
EI = 2.0""")
    arm = parse_study(text).study.arm.build()
    assert arm.modes == (1, 2) and arm.links[0].EI == 40.0 and arm.links[1].damping_ratio == 0.01


# ----------------------------------------------------------------------------- controllers
TWO_TF = BASE.replace("tf = 5.0", "tf = [5.0, 3.0]") + """
[[planners]]
kind = "rigid"

[[scenarios]]
name = "nominal"

[[scenarios]]
name = "disturbed"
preset = "paper"
"""

CONTROLLERS = TWO_TF + """
[[controllers]]
name = "paper"

[[controllers]]
name = "kt"
kind = "scheduled"
sample_period = 1e-4
runs = [{ planner = "quintic", tf = 5.0, scenario = "nominal" }, { planner = "rigid", tf = [3.0] }]
"""


def test_single_controller_table_is_still_valid():
    s = parse_study(TWO_TF + "[controller]\nkind = 'scheduled'\nratio = 0.5\n").study
    (c,) = s.controller_specs
    assert s.controller_key == "controller" and c.label == "scheduled" and c.ratio == 0.5
    assert len(s.closed_loop_runs()) == 2 * 2 * 2  # every planner x t_f x scenario, once


def test_controllers_select_their_runs():
    s = parse_study(CONTROLLERS).study
    runs = {(p.label, tf, sc.name, c.label) for p, tf, sc, c in s.closed_loop_runs()}
    paper = {(p, tf, sc, "paper") for p in ("quintic", "rigid") for tf in (5.0, 3.0) for sc in ("nominal", "disturbed")}
    assert runs == paper | {("quintic", 5.0, "nominal", "kt"), ("rigid", 3.0, "nominal", "kt"),
                            ("rigid", 3.0, "disturbed", "kt")}
    # the per-controller period reaches the runs' simulation options, the others keep [simulation]'s
    ctrl, sim = phases_mod.controller_data(s, s.controller_named("kt"))
    assert sim["sample_period"] == 1e-4 and ctrl.data == {"kind": "scheduled", "ratio": 0.5, "margin": None}
    assert phases_mod.controller_data(s, s.controller_named("paper"))[1]["sample_period"] == 0.002


def _run_keys(study) -> dict:
    """Run-point keys of a study as the runner builds them (plans stubbed with the quintic's own data)."""
    setup = phases_mod.setup_of(study)
    plans = phases_mod.plan_jobs(study, setup)
    for j in plans:
        j.result = PlanRecord(status="success", trajectory={"x": [0.0, j.labels.tf], "c": [[[0.0, 0.0]]]})
    return {(j.labels.planner, j.labels.tf, j.labels.scenario, j.labels.controller): j.key
            for j in phases_mod.run_jobs(study, setup, plans)}


def test_run_keys_depend_on_the_gains_and_period_not_on_names():
    """Upgrading [controller] to [[controllers]] or renaming a controller reuses the cached runs."""
    old = _run_keys(parse_study(TWO_TF + "[controller]\nKp = [13.0, 10.0]\n").study)
    new = _run_keys(parse_study(TWO_TF + "[[controllers]]\nname = 'gains'\nKp = [13.0, 10.0]\n").study)
    assert list(old.values()) == list(new.values()) and len(set(old.values())) == len(old)
    faster = _run_keys(parse_study(TWO_TF + "[[controllers]]\nKp = [13.0, 10.0]\nsample_period = 0.001\n").study)
    assert not set(faster.values()) & set(old.values())


# ----------------------------------------------------------------------------- result storage
def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "x.json"
    atomic_write_text(target, "old")

    class Boom:
        def encode(self, *_):
            raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        results_mod.atomic_write_bytes(target, Boom().encode())
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_atomic_write_interrupted_mid_write_keeps_old_file(tmp_path, monkeypatch):
    target = tmp_path / "summary.csv"
    atomic_write_text(target, "a,b\n1,2\n")
    real_replace = os.replace

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        results_mod.atomic_write_csv(target, pd.DataFrame({"a": [3], "b": [4]}))
    monkeypatch.setattr(os, "replace", real_replace)
    assert target.read_text() == "a,b\n1,2\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.csv"]


def test_point_store_roundtrip_and_nan_free_json(tmp_path):
    store = ResultStore(tmp_path)
    store.save_point("sweep/points", "tf1.0", "abc123", {"e2": float("nan"), "x": np.arange(3), "ok": np.bool_(True)})
    p = store.load_point("sweep/points", "abc123")
    assert p == {"e2": None, "x": [0, 1, 2], "ok": True, "key": "abc123", "point": {"name": "tf1.0"}}
    assert store.load_point("sweep/points", "missing") is None
    f = next((tmp_path / "sweep/points").glob("*.json"))
    f.write_text("{truncated")
    assert store.load_point("sweep/points", "abc123") is None  # a corrupt point is recomputed


def test_load_results_errors(tmp_path):
    with pytest.raises(ResultsError, match="no such results directory"):
        load_results(tmp_path / "nope")
    with pytest.raises(ResultsError, match="metadata.json"):
        load_results(tmp_path)


# ----------------------------------------------------------------------------- backends
def _square(x):
    return x * x


@pytest.mark.parametrize("backend", [SerialBackend(), ProcessBackend(workers=2)], ids=["serial", "process"])
def test_backends_map_in_order_and_report_each_item(backend):
    seen = []
    with backend:
        out = backend.map(_square, list(range(7)), on_done=lambda i, r: seen.append((i, r)))
    assert out == [i * i for i in range(7)]
    assert sorted(seen) == [(i, i * i) for i in range(7)]


def test_process_backend_validates_options():
    with pytest.raises(ValueError, match="workers"):
        ProcessBackend(workers=0)
    with pytest.raises(ValueError, match="start_method"):
        ProcessBackend(start_method="teleport")
    assert isinstance(backend_mod.make_backend(1), SerialBackend)


def test_tasks_never_raise():
    assert execute_task({"task": "nope"}).status == "error"
    r = execute_task({"task": "plan", "arm": {"preset": "table1"}, "theta0": [0, 0], "thetaf": [1, 1], "tf": -1.0,
                      "planner": {"kind": "quintic"}, "rtol": 1e-8, "atol": 1e-10})
    assert r.status == "error" and "tf" in r.message and "Traceback" in r.traceback


# ----------------------------------------------------------------------------- cache key
def _edit(path: Path) -> None:
    path.write_text(path.read_text() + "\n# an edit\n")


@pytest.fixture
def flexopt_copy(tmp_path) -> Path:
    """A copy of the flexopt source tree (edited by the cache-key tests)."""
    import shutil

    import flexopt

    root = tmp_path / "flexopt"
    shutil.copytree(Path(flexopt.__file__).resolve().parent, root, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def test_code_hash_covers_the_task_code_and_not_the_presentation(flexopt_copy):
    """The cache key hashes what computes results (the task module and everything it imports: specs,
    records, planner kinds, physics), not the tables, the metadata, the orchestration, the schema or the
    reports."""
    root = flexopt_copy
    h = jobs_mod.code_hash.__wrapped__  # the uncached function: the copy changes under it
    base = h(root)
    assert base == jobs_mod.code_hash()  # same files, same hash, wherever the tree lives
    for presentation in ("studies/tables.py", "studies/runner.py", "studies/jobs.py", "studies/phases.py",
                         "studies/robustness.py", "studies/robustness_tables.py", "studies/schema.py",
                         "studies/results.py", "studies/export.py", "reports/figures.py", "cli.py"):
        _edit(root / presentation)
        assert h(root) == base, presentation
    for physics in ("studies/tasks.py", "studies/specs.py", "studies/records.py", "studies/planners/quintic.py",
                    "simulation/closed_loop.py", "planners/collocation.py", "control/recursion.py", "diagnostics.py"):
        before = h(root)
        _edit(root / physics)
        assert h(root) != before, physics


def test_code_hash_follows_the_imports_of_the_task_code(flexopt_copy):
    """The key is the import closure, not a list: once a module the tasks use imports ``results`` (even
    inside a function), editing ``results`` changes every key; edits elsewhere still do not."""
    root = flexopt_copy
    h = jobs_mod.code_hash.__wrapped__
    results = root / "studies" / "results.py"
    before = h(root)
    _edit(results)
    assert h(root) == before  # not imported by the task code
    records = root / "studies" / "records.py"
    records.write_text(records.read_text() + "\n\ndef _later():\n    from .results import read_table\n")
    with_import = h(root)
    assert with_import != before
    _edit(results)
    edited = h(root)
    assert edited != with_import  # now part of the key
    _edit(root / "studies" / "tables.py")
    assert h(root) == edited


def test_a_table_change_keeps_every_cached_point(results_copy, quick_study, monkeypatch):
    """Re-running with different table code (here: an extra summary column) recomputes nothing."""
    from flexopt.studies import tables

    real = tables.summary_table
    monkeypatch.setattr(tables, "summary_table", lambda runs: real(runs).assign(extra_column=1.0))
    run = runner_mod.run_study(quick_study, results_copy, backend=SerialBackend())
    assert all(c["computed"] == 0 and c["reused"] > 0 for c in run.counts.values()), run.counts
    assert (pd.read_csv(results_copy / "summary.csv")["extra_column"] == 1.0).all()


def test_a_registered_table_is_written_with_the_others(results_copy, quick_study):
    """A new result table is one function and one registration: the runner writes it (from the cached points)."""
    from flexopt.studies import tables

    @tables.register_table("residuals.csv", "runs")
    def residuals(t: tables.TableInputs):
        return pd.DataFrame({"run": [j.name for j in t.runs],
                             "residual_mm": [1e3 * j.result.metrics["residual_peak_m"] for j in t.runs]})

    try:
        run = runner_mod.run_study(quick_study, results_copy, backend=SerialBackend(), parts=("runs",))
    finally:
        del tables.RESULT_TABLES["residuals.csv"]
    assert "residuals.csv" in run.files and run.counts["run"]["computed"] == 0
    got = pd.read_csv(results_copy / "residuals.csv").set_index("run")["residual_mm"]
    summary = pd.read_csv(results_copy / "summary.csv").set_index("run")["residual_peak_m"]
    assert set(got.index) == set(summary.index) and np.allclose(got, 1e3 * summary[got.index])


def test_point_keys_change_with_the_code_hash(monkeypatch):
    study = parse_study(TWO_TF + "[controller]\nKp = [13.0, 10.0]\n").study
    before = _run_keys(study)
    monkeypatch.setattr(jobs_mod, "code_hash", lambda root=None: "another-physics")
    after = _run_keys(study)
    assert before.keys() == after.keys() and not set(before.values()) & set(after.values())


# ----------------------------------------------------------------------------- specs build the domain objects
def test_specs_build_the_domain_objects(model):
    from flexopt.control import ConstantGain, ScheduledGain
    from flexopt.simulation import Perturbation
    from flexopt.studies.controllers import controller_from_data

    s = parse_study(CONTROLLERS.replace('name = "disturbed"\npreset = "paper"',
                                        'name = "disturbed"\npreset = "paper"\nnoise = 0.0\ndq0_first_mode = 2e-3')
                    + "[simulation]\nu_limit = [5.0, 2.0]\nseed = 3\n").study
    nominal, disturbed = (sc.build(s.simulation.seed) for sc in s.scenarios)
    assert nominal == Perturbation(seed=3)
    assert disturbed == Perturbation(m_tip_scale=1.1, EI_scale=0.8, dtheta0=1e-2, dq0=2e-3, seed=3)  # preset, then keys
    opts = s.simulation.build()
    assert (opts.sample_period, opts.u_limit, opts.output_period) == (0.002, (5.0, 2.0), 0.01)
    assert s.simulation.build(1e-4).sample_period == 1e-4 and s.simulation.build("continuous").sample_period is None
    gain = s.controller_named("paper").build(model, None, 0.002)
    assert isinstance(gain, ConstantGain) and list(gain.Kp) == [13.0, 10.0]
    kt = controller_from_data(s.controller_named("kt").physics())
    from flexopt.control import backward_recursion
    from flexopt.trajectories import quintic

    sg = kt.build(model, backward_recursion(model, quintic([0, 0], [1.5707963, 1.5707963], 5.0)), 1e-4)
    assert isinstance(sg, ScheduledGain) and sg.ratio == 0.5 and sg.sample_period == 1e-4


def test_domain_rules_are_reported_at_their_keys():
    """The schema reports the domain constructors' own rules (SimulationOptions, Perturbation, the planners')."""
    e = _err(BASE + "[simulation]\nsample_period = 'continuous'\nencoder_counts = 2000\n")
    assert e.issues[0].path == "simulation.encoder_counts" and "needs a sampled controller" in e.issues[0].message
    e = _err(BASE + "[simulation]\nu_limit = [1.0, 2.0, 3.0]\n")
    assert e.issues[0].path == "simulation.u_limit" and e.issues[0].expected == "one value or 2 values"
    e = _err(BASE + "[[scenarios]]\nname = 'x'\ndtheta0 = [0.1, 0.2, 0.3]\n")
    assert e.issues[0].path == "scenarios[0].dtheta0" and "3 entries" in e.issues[0].message
    e = _err(BASE + "[[planners]]\nkind = 'optimal'\ntorque_weight = 1.0\n")
    assert e.issues[0].path == "planners[1].u_max" and "needs u_max" in e.issues[0].message
    e = _err(BASE + "[[planners]]\nkind = 'optimal'\noptimizer = 'nelder_mead'\n")
    from flexopt.planners import METHODS

    assert e.issues[0].expected == "one of: " + ", ".join(repr(m) for m in METHODS)


def test_every_planner_gets_the_study_tolerances(model):
    """The study's recursion tolerances reach every planner, collocation included (it used to drop atol)."""
    from flexopt.planners.collocation import recursion_atol
    from flexopt.studies.planners import CollocationPlanner, OptimalPlanner, PlanProblem

    prob = PlanProblem(model, np.zeros(2), np.full(2, 1.0), 3.0, 1e-7, 3e-12)
    for free in (False, True):
        c = CollocationPlanner(kind="collocation", m=1, nfe=4, free=free).problem(prob)
        assert (c.options.rtol, recursion_atol(c.options)) == (1e-7, 3e-12)
    o = OptimalPlanner(kind="optimal", m=1).problem(prob)
    assert (o.rtol, o.atol) == (1e-7, 3e-12)


def test_every_scenario_key_reaches_the_perturbation():
    """A scenario key is a Perturbation field (passed through by build) or one build handles itself."""
    from dataclasses import fields

    from flexopt.simulation import Perturbation
    from flexopt.studies.specs import ScenarioSpec

    perturbation = {f.name for f in fields(Perturbation)}
    assert set(ScenarioSpec.model_fields) - ScenarioSpec.special <= perturbation
    s = ScenarioSpec(name="x", plant_damping=0.05, EI_scale=0.9, dtheta0=[0.1, 0.2], noise=1e-4, seed=7)
    assert s.build(0) == Perturbation(EI_scale=0.9, plant_damping=0.05, dtheta0=(0.1, 0.2), noise_theta=1e-4,
                                      noise_dtheta=1e-4, seed=7)
