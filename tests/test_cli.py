"""The flexopt CLI through typer's CliRunner: every command, bad input, an end-to-end run and its cache."""

from __future__ import annotations

import ast
import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from flexopt.cli import app
from conftest import study_toml

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "studies" / "quick.toml"
STUDIES = sorted((ROOT / "studies").glob("*.toml"))

runner = CliRunner()

GOOD = study_toml()  # the Table-1 arm, one mode, a quintic in 5 s (line numbers below count its 11 lines)


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def _text(result) -> str:
    out = result.output
    try:
        out += result.stderr
    except (ValueError, AttributeError):
        pass
    return out


# ----------------------------------------------------------------------------- help, validate
@pytest.mark.parametrize("cmd", ["run", "sweep", "robustness", "compare", "report", "validate", "doctor", "arm"])
def test_help_with_examples(cmd):
    r = invoke(cmd, "--help")
    assert r.exit_code == 0
    assert "Examples" in r.output and f"flexopt {cmd}" in r.output


def test_top_level_help():
    r = invoke("--help")
    assert r.exit_code == 0 and all(c in r.output for c in ("run", "sweep", "report", "doctor"))


def test_validate_every_shipped_study():
    r = invoke("validate", *STUDIES)
    assert r.exit_code == 0, _text(r)
    assert r.output.count("ok:") == len(STUDIES)


# ----------------------------------------------------------------------------- bad study files
CTRL = """
[[controllers]]
name = 'paper'

[[controllers]]
name = 'fast'
kind = 'scheduled'
sample_period = 1e-4
runs = [{ planner = 'quintic', tf = 5.0 }]
"""
NOISY = "[[scenarios]]\nname = 'nominal'\n[[scenarios]]\nname = 'noisy'\npreset = 'paper'\n"


def _replace(old, new):
    assert old in GOOD
    return GOOD.replace(old, new)


def _links(first: str, preset: bool = False) -> str:
    """GOOD with explicit [[arm.links]] (the first with extra lines ``first``), optionally also a preset."""
    links = ("[[arm.links]]\nlength = 1.0\nrho = 1.0\nEI = 3.0\n" + first +
             "[[arm.links]]\nlength = 1.0\nrho = 1.0\nEI = 3.0\n")
    head = "[arm]\n" + ('preset = "table1"\n' if preset else "") + "modes = 1\n" + links
    return head + GOOD.split("modes = 1\n", 1)[1]


BAD = [
    ("toml-syntax", GOOD + "[[planners]\nkind = 'rigid'\n", "TOML syntax error"),
    ("toml-line", GOOD + "x = \n", ":12:5: TOML syntax error"),
    ("unknown-section", GOOD + "[simulaton]\nt_after = 1.0\n", "did you mean 'simulation'"),
    ("unknown-key", GOOD + "[[planners]]\nkind = 'optimal'\nmm = 3\n", "planners[1].mm"),
    ("unknown-kind", GOOD + "[[planners]]\nkind = 'optimall'\n", "planners[1].kind"),
    ("missing-kind", GOOD + "[[planners]]\nname = 'x'\n", "missing required key 'kind'"),
    ("tf-zero", _replace("tf = 5.0", "tf = 0.0"), "motion.tf"),
    ("tf-negative-in-list", _replace("tf = 5.0", "tf = [5.0, -3.0]"), "entry 1"),
    ("tf-string", _replace("tf = 5.0", 'tf = "5"'), "motion.tf"),
    ("theta0-length", _replace("theta0 = [0.0, 0.0]", "theta0 = [0.0, 0.0, 0.0]"), "has 3 entries but the arm has 2"),
    ("negative-EI", _links("EI = -3.0\n").replace("EI = 3.0\nEI = -3.0", "EI = -3.0"), "arm.links[0].EI"),
    ("negative-mass", _links("m_tip = -1.0\n"), "arm.links[0].m_tip"),
    ("zero-modes", _replace("modes = 1", "modes = 0"), "arm.modes"),
    ("modes-length", _replace("modes = 1", "modes = [1, 1, 1]"), "has 3 entries"),
    ("unknown-preset", _replace('"table1"', '"tabel1"'), "did you mean 'table1'"),
    ("preset-and-links", _links("", preset=True), "exactly one"),
    ("no-motion", GOOD.replace("[motion]", "[motion_]"), "motion"),
    ("empty-planners", GOOD.split("[[planners]]")[0] + "planners = []\n", "planners"),
    ("K1-length", GOOD + "[[planners]]\nkind = 'optimal'\nK1 = [1.0, 1.0, 1.0]\n", "planners[1].K1"),
    ("torque-without-umax", GOOD + "[[planners]]\nkind = 'optimal'\ntorque_weight = 1.0\n", "u_max"),
    ("optimizer", GOOD + "[[planners]]\nkind = 'optimal'\noptimizer = 'nelder_mead'\n", "did you mean 'nelder-mead'"),
    ("gain-length", GOOD + "[controller]\nKp = [1.0, 2.0, 3.0]\n", "controller.Kp"),
    ("sample-period", GOOD + "[simulation]\nsample_period = 'fast'\n", "simulation.sample_period"),
    ("continuous-noise", GOOD + "[simulation]\nsample_period = 'continuous'\n[[scenarios]]\nname = 'd'\n"
                                "preset = 'paper'\n", "scenarios[0].noise"),
    ("duplicate-planner", GOOD + "[[planners]]\nkind = 'quintic'\n", "duplicate planner name"),
    ("sweep-range", GOOD + "[sweep]\ntf = {start = 3.0, stop = 1.0, step = 0.1}\n", "sweep.tf"),
    ("sweep-planner", GOOD + "[sweep]\ntf = [2.0, 3.0]\nplanners = ['quintc']\n", "did you mean 'quintic'"),
    ("report-format", GOOD + "[report]\nformats = ['docx']\n", "report.formats[0]"),
    ("bool-seed", GOOD + "[simulation]\nseed = true\n", "simulation.seed"),
    ("filter-needs-difference", GOOD + "[simulation]\nvelocity_filter_hz = 50.0\n",
     "simulation.velocity_filter_hz: SimulationOptions.velocity_filter_hz filters the difference estimate"),
    # rules declared by the domain objects, reported at their keys
    ("continuous-difference", GOOD + "[simulation]\nsample_period = 'continuous'\nvelocity = 'difference'\n",
     "simulation.velocity: SimulationOptions.velocity='difference' needs a sampled controller"),
    ("controller-continuous-encoder", GOOD + "[simulation]\nencoder_counts = 2000\n[controller]\n"
                                      "sample_period = 'continuous'\n", "controller.sample_period"),
    ("dq0-twice", GOOD + "[[scenarios]]\nname = 'x'\ndq0 = [0.0, 0.0]\ndq0_first_mode = 1e-3\n",
     "scenarios[0].dq0_first_mode: give dq0 or dq0_first_mode, not both"),
    ("scenario-preset", GOOD + "[[scenarios]]\nname = 'x'\npreset = 'papr'\n", "did you mean 'paper'"),
    ("cross-check-name", GOOD + "[[planners]]\nkind = 'collocation'\nm = 2\ncross_check = 'quintc'\n",
     "planners[1].cross_check: no other planner of this name; did you mean 'quintic'"),
    ("cross-check-problem", GOOD + "[[planners]]\nkind = 'optimal'\nm = 3\n[[planners]]\nkind = 'collocation'\n"
                            "m = 2\ncross_check = 'optimal'\n", "does not plan the same Eq. (15) problem"),
    ("encoder-length", GOOD + "[simulation]\nencoder_counts = [14400, 2000, 100]\n", "simulation.encoder_counts"),
    # [[controllers]]
    ("controller-and-controllers", GOOD + "[controller]\nKp = [1.0, 1.0]\n" + CTRL, "not both"),
    ("controller-kind", GOOD + CTRL.replace("'scheduled'", "'schedulled'"), "controllers[1].kind"),
    ("controller-unknown-key", GOOD + CTRL + "margn = 0.1\n", "did you mean 'margin'"),
    ("controller-margin", GOOD + CTRL + "margin = 0.0\n", "controllers[1].margin"),
    ("controller-name", GOOD + CTRL.replace("'fast'", "'k(t)'"), "controllers[1].name"),
    ("controller-duplicate", GOOD + CTRL.replace("'fast'", "'paper'"), "duplicate controller name"),
    ("controller-gain-length", GOOD + CTRL.replace("name = 'paper'", "name = 'paper'\nKd = [0.2]"),
     "controllers[0].Kd"),
    ("controller-period", GOOD + CTRL.replace("1e-4", "0.0"), "controllers[1].sample_period"),
    ("controller-continuous-noise", GOOD + CTRL.replace("1e-4", "'continuous'") + NOISY,
     "measurement noise needs a sampled controller"),
    ("runs-planner", GOOD + CTRL.replace("planner = 'quintic'", "planner = 'quintik'"), "did you mean 'quintic'"),
    ("runs-tf", GOOD + CTRL.replace("tf = 5.0 }", "tf = 3.0 }"), "controllers[1].runs[0].tf"),
    ("runs-scenario", GOOD + CTRL.replace("tf = 5.0 }", "scenario = 'nominl' }"), "did you mean 'nominal'"),
    ("runs-unknown-key", GOOD + CTRL.replace("planner = 'quintic'", "planners = 'quintic'"), "did you mean 'planner'"),
    ("runs-not-a-table", GOOD + CTRL.replace("runs = [{ planner = 'quintic', tf = 5.0 }]", "runs = ['quintic']"),
     "controllers[1].runs[0]"),
    ("uncovered-run", GOOD + CTRL.split("[[controllers]]\nname = 'fast'")[0].replace(
        "name = 'paper'", "name = 'paper'\nruns = [{ scenario = 'nominal' }]") + NOISY, "no controller runs planner"),
    ("sweep-controller", GOOD + CTRL + "[sweep]\ntf = [2.0, 3.0]\nplanners = ['quintic']\ncontroller = 'fst'\n",
     "did you mean 'fast'"),
]


@pytest.mark.parametrize("name,text,fragment", BAD, ids=[b[0] for b in BAD])
def test_bad_study_exit_2_message_and_nothing_written(tmp_path, name, text, fragment):
    study = tmp_path / f"{name}.toml"
    study.write_text(text)
    out = tmp_path / "out"
    r = invoke("run", study, "--out-dir", out)
    text_out = _text(r)
    assert r.exit_code == 2, text_out
    assert fragment in text_out
    assert f"{name}.toml" in text_out.splitlines()[0]  # the one-line message names the file
    assert "Traceback" not in text_out
    assert not out.exists()
    r = invoke("validate", study)
    assert r.exit_code == 2 and fragment in _text(r)


def test_bad_inputs_of_commands_exit_2(tmp_path):
    out = tmp_path / "out"
    cases = [("run", tmp_path / "missing.toml", "--out-dir", out),
             ("sweep", QUICK, "--tf", "1:2", "--out-dir", out),
             ("sweep", QUICK, "--tf", "2:1:0.5", "--out-dir", out),
             ("run", QUICK, "--format", "docx", "--out-dir", out),
             ("run", QUICK, "--backend", "dsak", "--out-dir", out),
             ("compare", QUICK, "--scenario", "nominl", "--out-dir", out),
             ("report", tmp_path / "nothing-here"),
             ("arm", "tabel1"),
             ("arm", "table1", "--theta", "0,1,2"),
             ("arm", "table1", "--modes", "0")]
    for args in cases:
        r = invoke(*args)
        assert r.exit_code == 2, (args, _text(r))
        assert "Traceback" not in _text(r)
    assert not out.exists()
    bad_utf8 = tmp_path / "latin1.toml"
    bad_utf8.write_bytes(GOOD.encode() + "# caf\xe9\n".encode("latin-1"))
    r = invoke("validate", bad_utf8)
    assert r.exit_code == 2 and "UTF-8" in _text(r)


def test_run_failure_exit_1_results_written(tmp_path):
    """A strongly damped planning model makes the backward recursion diverge (Remark 2): exit 1, files written."""
    study = tmp_path / "damped.toml"
    study.write_text(GOOD.replace("modes = 1", "modes = 1\ndamping = 0.6") + "[simulation]\nt_after = 0.2\n")
    out = tmp_path / "out"
    r = invoke("run", study, "--out-dir", out, "--no-report", "-j", "1")
    assert r.exit_code == 1, _text(r)
    assert "failed" in _text(r)
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["status"]) == {"skipped"} and (summary["plan_status"] == "diverged").all()
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["failures"] and "diverged" in meta["failures"][0]


# ----------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def quick(tmp_path_factory, quick_results):
    """The session's quick-study results run again through the CLI: every point comes from the cache, the CLI
    writes the tables, the metadata and the report."""
    import shutil

    out = tmp_path_factory.mktemp("quick") / "results"
    shutil.copytree(quick_results, out)
    r = invoke("run", QUICK, "--out-dir", out, "--quiet")
    assert r.exit_code == 0, _text(r)
    counts = json.loads((out / "metadata.json").read_text())["counts"]
    assert all(c["computed"] == 0 and c["reused"] > 0 for c in counts.values()), counts
    return out


def test_run_writes_tables_metadata_and_report(quick):
    for name in ("summary.csv", "timeseries.parquet", "sweep.csv", "plans.csv", "metadata.json", "study.toml",
                 "index.html", "report.pdf"):
        assert (quick / name).stat().st_size > 0, name
    assert not list(quick.rglob("*.tmp"))
    summary = pd.read_csv(quick / "summary.csv")
    assert len(summary) == 4 * 2 + 1  # planners x t_f x scenarios with the paper's gains, the method with k(t)
    assert set(summary["status"]) == {"success"}
    assert summary.groupby("controller").size().to_dict() == {"paper": 8, "scheduled": 1}
    sched = summary[summary["controller"] == "scheduled"].iloc[0]
    assert (sched["planner"], sched["scenario"], sched["controller_kind"]) == ("method", "nominal", "scheduled")
    assert sched["sample_period_s"] == 1e-4 and set(summary.loc[summary["controller"] == "paper",
                                                                "sample_period_s"]) == {0.001}
    meta = json.loads((quick / "metadata.json").read_text())
    import hashlib
    assert meta["study"]["sha256"] == hashlib.sha256(QUICK.read_bytes()).hexdigest()
    assert {"numpy", "scipy", "numba", "pyomo", "flexopt"} <= set(meta["versions"])
    assert "ipopt_version" in meta and meta["seeds"]["scenarios"] == {"nominal": 1, "disturbed": 1}
    assert meta["timings"]["total_s"] > 0 and meta["failures"] == []
    ts = pd.read_parquet(quick / "timeseries.parquet")
    assert {"theta", "theta_d", "tip", "tip_d", "u", "Kp", "Kd"} <= set(ts["variable"])
    assert set(ts["controller"]) == {"paper", "scheduled"}
    assert [c["name"] for c in meta["controllers"]] == ["paper", "scheduled"]
    plans = pd.read_csv(quick / "plans.csv")
    assert "optimal" in set(plans["kind"])


def test_run_results_show_the_papers_claims(quick):
    """Through the whole pipeline: slow motion with the method vibrates far less than the rigid baseline,
    and |e|^2 rises steeply as t_f shrinks (Fig. 3)."""
    s = pd.read_csv(quick / "summary.csv").set_index(["planner", "scenario", "controller"])
    method, rigid = s.loc[("method", "nominal", "paper")], s.loc[("rigid", "nominal", "paper")]
    assert method["residual_peak_m"] * 3 < rigid["residual_peak_m"]
    assert method["final_error_rad"] < rigid["final_error_rad"]
    assert s.loc[("optimal", "nominal", "paper"), "J"] < method["J"]  # the optimiser improves on the quintic
    # the time-scheduled gain (Sec. 4.2) also drives the method's slow motion to rest, sampled loop stable
    sched = s.loc[("method", "nominal", "scheduled")]
    assert sched["valid"] and sched["sampled_spectral_radius"] < 1.0
    assert sched["residual_peak_m"] * 3 < rigid["residual_peak_m"]
    sw = pd.read_csv(quick / "sweep.csv")
    # the optimal planner across the sweep: planned afresh at every t_f, never worse than the quintic there
    opt = sw[sw["series"] == "optimal"].set_index("tf_s")
    quin = sw[sw["series"] == "method"].set_index("tf_s")
    assert sorted(opt.index) == sorted(quin.index) == [2.0, 3.0, 4.0, 5.0]
    assert (opt["J"] <= quin["J"] * (1 + 1e-12)).all() and (opt["J"] < quin["J"]).any()
    assert (opt["status"] == "success").all()
    e2 = sw[sw["series"] == "e2"].set_index("tf_s")["e2"]
    assert e2[2.0] > 100 * e2[5.0]
    # the runs and the sweep computed the same recursion independently
    assert math.isclose(e2[5.0], method["e2"], rel_tol=1e-9)
    meta = json.loads((quick / "metadata.json").read_text())
    crit = meta["sweep"]["critical_tf"]
    assert crit is not None and 2.0 <= crit < 5.0


def test_rerun_recomputes_only_the_missing_sweep_point(quick):
    points = sorted((quick / "sweep" / "points").glob("*.json"))
    victim = next(p for p in points if p.name.startswith("tf003.0000-e2"))
    before = json.loads(victim.read_text())
    victim.unlink()
    r = invoke("run", QUICK, "--out-dir", quick, "--quiet", "--no-report")
    assert r.exit_code == 0, _text(r)
    counts = json.loads((quick / "metadata.json").read_text())["counts"]
    assert counts["sweep"]["computed"] == 1 and counts["sweep"]["reused"] == len(points) - 1
    assert counts["plan"]["computed"] == 0 and counts["run"]["computed"] == 0
    after = json.loads(victim.read_text())
    assert after["e2"] == before["e2"]  # deterministic


def test_sweep_override_reuses_grid_points(quick):
    r = invoke("sweep", QUICK, "--tf", "2,5", "--out-dir", quick, "--no-report", "-q")
    assert r.exit_code == 0, _text(r)
    counts = json.loads((quick / "metadata.json").read_text())["parts"]["sweep"]["counts"]["sweep"]
    assert counts["computed"] == 0 and counts["reused"] == 2 + 3 * 2  # e2 + three planners at two t_f
    sw = pd.read_csv(quick / "sweep.csv")
    assert sorted(set(sw["tf_s"])) == [2.0, 5.0]
    assert (quick / "summary.csv").exists()  # the runs' tables are kept


def test_compare_prints_planners_side_by_side(quick):
    r = invoke("compare", QUICK, "--out-dir", quick, "--scenario", "nominal")
    assert r.exit_code == 0, _text(r)
    for name in ("method", "optimal", "rigid", "shaped", "residual tip"):
        assert name in r.output


def test_report_command_renders_from_saved_results(quick):
    r = invoke("report", quick, "--format", "html")
    assert r.exit_code == 0, _text(r)
    assert "index.html" in r.output


# ----------------------------------------------------------------------------- doctor, arm
def test_doctor_json():
    r = invoke("doctor", "--json")
    assert r.exit_code == 0, _text(r)
    data = json.loads(r.output.strip().splitlines()[-1])
    assert data["ipopt_executable"] and data["working_solvers"]


def test_arm_json_and_text():
    from flexopt.model.dynamics import ArmModel
    from flexopt.model.links import table1

    r = invoke("arm", "table1", "--theta", "0,1.5707963", "--modes", "2", "--json")
    assert r.exit_code == 0, _text(r)
    data = json.loads(r.output)
    w = np.array(data["locked_frequencies_rad_s"])
    assert w.size == 4 and np.all(w > 0) and np.all(np.diff(w) > 0)
    np.testing.assert_allclose(w, ArmModel(table1(2)).locked_frequencies([0.0, 1.5707963]), rtol=1e-12)
    np.testing.assert_allclose(data["locked_frequencies_hz"], w / (2 * np.pi))
    assert [len(l["lambda"]) for l in data["links"]] == [2, 2]
    r0 = json.loads(invoke("arm", "table1", "--json").output)
    assert r0["locked_frequencies_rad_s"][0] != pytest.approx(w[0], rel=1e-6)  # depends on the configuration
    r = invoke("arm", "table1", "--modes", "2,1")
    assert r.exit_code == 0 and "locked natural frequencies" in r.output and "clamped modes" in r.output


# ----------------------------------------------------------------------------- a fast CLI (issue 25, item 6)
def _fresh_python(code: str) -> str:
    """Run ``code`` in a fresh interpreter on this tree; its stdout."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


HEAVY = ("pyomo", "numba", "pandas", "scipy", "numpy", "matplotlib")  # (typer itself may load pydantic)


def test_importing_the_cli_loads_no_heavy_module():
    """``import flexopt.cli`` (what --help, --version and completion pay) loads typer and rich only."""
    out = _fresh_python("import sys, json, flexopt.cli\n"
                        f"print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))")
    assert json.loads(out) == []


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["run", "--help"], ["export", "--help"]])
def test_help_and_version_load_no_heavy_module(args):
    out = _fresh_python("import sys, json\nfrom flexopt.cli import app\n"
                        f"try:\n    app({args!r}, prog_name='flexopt')\nexcept SystemExit as e:\n    code = e.code\n"
                        f"print(json.dumps([code, [m for m in {HEAVY!r} if m in sys.modules]]))")
    assert json.loads(out.strip().splitlines()[-1]) == [0, []]


@pytest.mark.parametrize("study", [p.name for p in STUDIES])
def test_validate_loads_no_numba_no_pyomo_and_caches_nothing(study, tmp_path):
    """validate checks the schema, the sanity warnings and the estimates only (issue 25: at most 1 s): its import
    closure has neither numba (so no kernel is even defined, let alone compiled) nor Pyomo nor scipy's optimize
    and special packages (the mode shapes' roots by numerics.roots), and nothing is cached. A deterministic
    check of what the time depends on (``bench/cli_bench.py`` times it)."""
    cache = tmp_path / "cache"
    code = ("import os, sys, json\n"
            f"os.environ['FLEXOPT_CACHE'] = {str(cache)!r}\n"
            "from flexopt.cli import app\n"
            f"try:\n    app(['validate', 'studies/{study}'])\nexcept SystemExit as e:\n    code = e.code\n"
            "print(json.dumps([code, [m for m in ('numba', 'pyomo', 'flexopt.numerics.jitcache', "
            "'flexopt.model.dynamics', 'scipy.optimize', 'scipy.special') if m in sys.modules]]))")
    code, loaded = json.loads(_fresh_python(code).strip().splitlines()[-1])
    assert code == 0 and loaded == []
    assert not cache.exists() or not [p for p in cache.rglob("*") if p.is_file()]


def test_validate_import_check_sees_numba():
    """The check above finds what it looks for: the same probe after a kernel module's import reports numba."""
    out = _fresh_python("import sys, json\nimport flexopt.model.dynamics\n"
                        "print(json.dumps([m for m in ('numba', 'flexopt.numerics.jitcache') if m in sys.modules]))")
    assert json.loads(out) == ["numba", "flexopt.numerics.jitcache"]


def test_lazy_package_exports_resolve_every_public_name():
    """The PEP 562 packages: every name of ``__all__`` resolves (and is listed by dir()); importing one
    submodule does not import the others; an unknown name is an AttributeError."""
    import flexopt.control
    import flexopt.model
    import flexopt.numerics
    import flexopt.planners
    import flexopt.simulation
    import flexopt.studies
    import flexopt.trajectories

    for pkg in (flexopt.planners, flexopt.studies, flexopt.model, flexopt.numerics, flexopt.trajectories,
                flexopt.control, flexopt.simulation):
        tree = ast.parse(Path(pkg.__file__).read_text())
        typing_only = {a.asname or a.name for node in ast.walk(tree) if isinstance(node, ast.If)
                       and getattr(node.test, "id", "") == "TYPE_CHECKING" for imp in node.body
                       for a in getattr(imp, "names", [])}
        eager = {a.asname or a.name for imp in tree.body if isinstance(imp, ast.ImportFrom) for a in imp.names}
        assert set(pkg.__all__) <= eager | typing_only  # every public name is visible to static tools
        for name in set(pkg.__all__) | typing_only:  # the names the type checker sees exist at run time
            assert getattr(pkg, name) is not None, (pkg.__name__, name)
            assert name in dir(pkg)
        with pytest.raises(AttributeError):
            getattr(pkg, "no_such_name")
    from flexopt.planners import MinTimeProblem, PlannerResult  # noqa: F401
    from flexopt.studies import BACKENDS, load_study  # noqa: F401

    assert "dask" in BACKENDS  # a backend name registers the Dask backend first
    out = _fresh_python("import sys, json\nimport flexopt.planners.result, flexopt.studies.schema\n"
                        "from flexopt.studies import BACKENDS\n"
                        "print(json.dumps(['pyomo' in sys.modules, 'flexopt.studies.runner' in sys.modules, "
                        "'dask' in BACKENDS]))")
    assert json.loads(out) == [False, False, True]
    # a public name that is also its submodule's name stays the public object, whichever is imported first
    out = _fresh_python("import sys, json, types\nimport flexopt.control.feedforward\nimport flexopt.control as c\n"
                        "print(json.dumps([isinstance(c.feedforward, types.FunctionType), "
                        "c.feedforward is sys.modules['flexopt.control.feedforward'].feedforward]))")
    assert json.loads(out) == [True, True]


def _typing_only(tree) -> set[str]:
    return {(a.asname or a.name).split(".")[0] for node in tree.body if isinstance(node, ast.If)
            and getattr(node.test, "id", "") == "TYPE_CHECKING" for imp in node.body for a in getattr(imp, "names", [])}


def _runtime_uses(tree, names: set[str]) -> list[tuple[int, str]]:
    """Loads of ``names`` that run (not annotations) outside every function that imports the name itself."""
    found = []

    def visit(node, bound):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            local = bound | {(a.asname or a.name).split(".")[0] for sub in ast.walk(node)
                             if isinstance(sub, (ast.Import, ast.ImportFrom)) for a in sub.names}
            for d in node.decorator_list + node.args.defaults + [k for k in node.args.kw_defaults if k]:
                visit(d, bound)
            for b in node.body:
                visit(b, local)
        elif isinstance(node, ast.AnnAssign):
            if node.value is not None:
                visit(node.value, bound)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load) and node.id in names - bound:
            found.append((node.lineno, node.id))
        else:
            for child in ast.iter_child_nodes(node):
                visit(child, bound)

    for node in tree.body:
        if not (isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING"):
            visit(node, set())
    return found


def test_type_checking_imports_are_not_used_at_run_time(tmp_path):
    """Pyomo and pandas moved under ``if TYPE_CHECKING:`` (for annotations): every run-time use sits in a function
    that imports the module itself (ruff cannot see this: the name is defined for it)."""
    bad = []
    for path in sorted((ROOT / "flexopt").rglob("*.py")):
        tree = ast.parse(path.read_text())
        names = _typing_only(tree)
        bad += [f"{path.relative_to(ROOT)}:{line}: {name}" for line, name in _runtime_uses(tree, names)]
    assert bad == []
    toy = tmp_path / "toy.py"  # the check finds what it looks for
    toy.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import pandas as pd\n\n"
                   "def ok() -> pd.DataFrame:\n    import pandas as pd\n    return pd.DataFrame()\n\n"
                   "def bad() -> pd.DataFrame:\n    return pd.DataFrame()\n\nX = pd.Series\n")
    tree = ast.parse(toy.read_text())
    assert _runtime_uses(tree, _typing_only(tree)) == [(10, "pd"), (12, "pd")]


def test_version():
    import flexopt

    r = invoke("--version")
    assert r.exit_code == 0 and r.output.strip() == f"flexopt {flexopt.__version__}"
    from importlib.metadata import version

    assert version("flexopt") == flexopt.__version__  # pyproject.toml and the package agree


def test_shell_completion(monkeypatch):
    # with shellingham installed typer detects the shell from the process tree (a test worker may have none)
    shellingham = pytest.importorskip("shellingham")
    monkeypatch.setattr(shellingham, "detect_shell", lambda *a, **k: ("bash", "/bin/bash"))
    r = runner.invoke(app, ["--show-completion", "bash"], prog_name="flexopt")
    assert r.exit_code == 0 and "_FLEXOPT_COMPLETE" in r.output and "complete " in r.output, (r.output, r.exception)
    env = {"_FLEXOPT_COMPLETE": "complete_bash", "COMP_WORDS": "flexopt val", "COMP_CWORD": "1"}
    r = runner.invoke(app, [], prog_name="flexopt", env=env)
    assert r.exit_code == 0 and r.output.split() == ["validate"]
    env = {"_FLEXOPT_COMPLETE": "complete_bash", "COMP_WORDS": "flexopt run studies/quick.toml --out",
           "COMP_CWORD": "3"}
    r = runner.invoke(app, [], prog_name="flexopt", env=env)
    assert r.output.split() == ["--out-dir"]  # the deprecated spelling is hidden


def _wide_help(args, monkeypatch) -> str:
    import typer.rich_utils

    monkeypatch.setattr(typer.rich_utils, "MAX_WIDTH", 400)  # no folding: a section name stays on one line
    r = invoke(*args, "--help")
    assert r.exit_code == 0, _text(r)
    return r.output


def _command_texts(command) -> list[str]:
    """The help texts of a click command as declared: its help, epilog and every parameter's help."""
    return [command.help or "", command.epilog or ""] + [getattr(p, "help", None) or "" for p in command.params]


SECTION = re.compile(r"\\?\[([a-z_][a-z_.]*)\]")


def test_help_shows_every_bracketed_section_name(monkeypatch):
    """Rich markup swallowed "[robustness]" ("Run the study's  analysis only"): every bracketed name written in
    a command's help, epilog or options appears in the rendered --help."""
    import typer.main

    group = typer.main.get_command(app)
    seen = set()
    for name, command in [("", group)] + sorted(group.commands.items()):
        out = _wide_help([name] if name else [], monkeypatch)
        texts = _command_texts(command) + ([c.help or "" for c in group.commands.values()] if not name else [])
        for text in texts:
            for m in SECTION.finditer(text):
                assert f"[{m.group(1)}]" in out, (name or "flexopt", m.group(0))
                seen.add(m.group(1))
    assert {"robustness", "report", "sweep", "export", "limits"} <= seen  # the six places the issue found
    assert "Run the study's [robustness] analysis only" in _wide_help(["robustness"], monkeypatch)
    assert "Run the study's [robustness] analysis only" in _wide_help([], monkeypatch)


def test_the_bracket_check_finds_swallowed_words(monkeypatch):
    """The check above can fail: the same text through typer without escaping loses the section name."""
    import typer
    import typer.rich_utils

    monkeypatch.setattr(typer.rich_utils, "MAX_WIDTH", 400)
    toy = typer.Typer()

    @toy.command()
    def robustness():
        """Run the study's [robustness] analysis only."""

    @toy.command()
    def other():
        """Another command."""

    out = CliRunner().invoke(toy, ["robustness", "--help"]).output
    assert "[robustness]" not in out and "Run the study's  analysis only" in out


def _stderr(result) -> str:
    try:
        return result.stderr
    except (ValueError, AttributeError):
        return result.output


BAD_OPTION = {"run": ["--format", "docx"], "sweep": ["--format", "docx"], "robustness": ["--format", "docx"],
              "compare": ["--scenario", "nominl"]}


@pytest.mark.parametrize("cmd", sorted(BAD_OPTION))
def test_out_is_the_deprecated_spelling_of_out_dir(cmd, tmp_path):
    """--out still works, with a warning on stderr and the same exit code; both at once is bad input."""
    new = invoke(cmd, QUICK, "--out-dir", tmp_path / "new", *BAD_OPTION[cmd])
    old = invoke(cmd, QUICK, "--out", tmp_path / "old", *BAD_OPTION[cmd])
    assert new.exit_code == old.exit_code == 2, (_text(new), _text(old))
    assert "warning: --out is deprecated (renamed --out-dir)" in _stderr(old)
    assert "deprecated" not in old.stdout and "deprecated" not in _text(new)
    assert _text(new).splitlines()[-1] == _text(old).splitlines()[-1]  # the same error after the warning
    both = invoke(cmd, QUICK, "--out", tmp_path / "x", "--out-dir", tmp_path / "y")
    assert both.exit_code == 2 and "--out-dir only" in _text(both)
    assert not [p for p in tmp_path.iterdir()]  # nothing written


def test_out_still_runs(quick):
    r = invoke("compare", QUICK, "--out", quick, "--scenario", "nominal")
    assert r.exit_code == 0, _text(r)
    assert "residual tip" in r.stdout and "deprecated" in _stderr(r) and "deprecated" not in r.stdout


def test_export_new_and_old_option_spellings(results_copy, tmp_path):
    run = "optimal-tf005.0000-nominal-paper"
    new = invoke("export", results_copy, "--run", run, "--file-format", "json", "--output", tmp_path / "new.json")
    assert new.exit_code == 0, _text(new)
    assert "deprecated" not in _text(new)
    for i, old_args in enumerate([["--format", "json", "--out"], ["-f", "json", "-o"], ["--file-format", "json",
                                                                                       "--out"]]):
        out = tmp_path / f"old{i}.json"
        old = invoke("export", results_copy, "--run", run, *old_args, out)
        assert old.exit_code == 0, _text(old)
        assert ("deprecated" in _stderr(old)) == (old_args[-1] == "--out" or old_args[0] != "--file-format")
        assert "deprecated" not in old.stdout
        assert json.loads(out.read_text())["positions"] == json.loads((tmp_path / "new.json").read_text())["positions"]
    both = invoke("export", results_copy, "--run", run, "--format", "csv", "--file-format", "json",
                  "--output", tmp_path / "both.json")
    assert both.exit_code == 2 and "--file-format only" in _text(both) and not (tmp_path / "both.json").exists()
    bad_new = invoke("export", results_copy, "--run", run, "--file-format", "yaml", "--output", tmp_path / "b1")
    bad_old = invoke("export", results_copy, "--run", run, "--format", "yaml", "--out", tmp_path / "b2")
    assert bad_new.exit_code == bad_old.exit_code == 2  # the exit code does not depend on the spelling
    assert not (tmp_path / "b1").exists() and not (tmp_path / "b2").exists()
