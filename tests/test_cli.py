"""The flexopt CLI through typer's CliRunner: every command, bad input, an end-to-end run and its cache."""

from __future__ import annotations

import json
import math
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
    r = invoke("run", study, "--out", out)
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
    cases = [("run", tmp_path / "missing.toml", "--out", out),
             ("sweep", QUICK, "--tf", "1:2", "--out", out),
             ("sweep", QUICK, "--tf", "2:1:0.5", "--out", out),
             ("run", QUICK, "--format", "docx", "--out", out),
             ("run", QUICK, "--backend", "dsak", "--out", out),
             ("compare", QUICK, "--scenario", "nominl", "--out", out),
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
    r = invoke("run", study, "--out", out, "--no-report", "-j", "1")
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
    r = invoke("run", QUICK, "--out", out, "--quiet")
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
    r = invoke("run", QUICK, "--out", quick, "--quiet", "--no-report")
    assert r.exit_code == 0, _text(r)
    counts = json.loads((quick / "metadata.json").read_text())["counts"]
    assert counts["sweep"]["computed"] == 1 and counts["sweep"]["reused"] == len(points) - 1
    assert counts["plan"]["computed"] == 0 and counts["run"]["computed"] == 0
    after = json.loads(victim.read_text())
    assert after["e2"] == before["e2"]  # deterministic


def test_sweep_override_reuses_grid_points(quick):
    r = invoke("sweep", QUICK, "--tf", "2,5", "--out", quick, "--no-report", "-q")
    assert r.exit_code == 0, _text(r)
    counts = json.loads((quick / "metadata.json").read_text())["parts"]["sweep"]["counts"]["sweep"]
    assert counts["computed"] == 0 and counts["reused"] == 2 + 3 * 2  # e2 + three planners at two t_f
    sw = pd.read_csv(quick / "sweep.csv")
    assert sorted(set(sw["tf_s"])) == [2.0, 5.0]
    assert (quick / "summary.csv").exists()  # the runs' tables are kept


def test_compare_prints_planners_side_by_side(quick):
    r = invoke("compare", QUICK, "--out", quick, "--scenario", "nominal")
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
