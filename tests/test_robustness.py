"""Issue 15: never a wrong success, never a runaway -- failures, signals, resource bounds, hostile input.

* solver failures with the real Ipopt (max_iter = 1, tol = 0, an unknown option, no Ipopt at all):
  a status of their own, exit 1, never cached as a success, no Ipopt version claimed without Ipopt;
* SIGINT (also inside numba's compiler) and SIGTERM: exit 130 / 143 promptly, workers stopped,
  finished points kept, no partial files; kill -9 leaves a reportable directory;
* resource bounds estimated before anything runs (exit 2 naming the key and the estimate);
* output-directory faults, bounded point names, parser edge cases, degenerate studies;
* interrupted runs are reportable (metadata first), concurrent runs wait for the lock;
* a mutation table of the shipped studies, validated in-process.

The issue's defects and their tests:
 1 solver failure     test_an_ipopt_failure_is_solver_failed_not_a_plan, test_a_free_trajectory_ipopt_failure_...,
                      test_max_iter_from_the_study_fails_the_run_and_is_recomputed, test_without_ipopt_...,
                      BAD ipopt-* (solver_options validated)
 2 Ctrl-C ignored     test_sigint_inside_a_ctypes_callback_still_ends_the_run, test_sigint_during_numba_compilation_...
 3 SIGTERM orphans    test_sigterm_stops_the_workers_..., test_an_interrupted_dask_run_stops_its_local_cluster_at_once
 4 no bounds          test_runaway_studies_are_refused_before_anything_runs, test_kernel_compilation_..., estimates
 5 output dir faults  test_out_whose_parent_is_a_file_..., test_an_unwritable_directory_..., read-only / full tmpfs
 6 huge t_f names     test_point_files_are_named_by_a_bounded_key_with_tf_in_the_content
 7 parser edge cases  BAD deep-nesting, test_a_fifo_is_refused_not_waited_on, test_a_utf8_bom_is_accepted
 8 degenerate studies BAD sweep-*/tf-*/no-motion-sweep/dtheta0-huge/dq0-huge, test_empty_or_meaningless_sweep_...
 9 interrupted runs   test_an_interrupted_run_leaves_reportable_results_..., test_kill_9_leaves_a_reportable_...
10 concurrent runs    test_a_second_run_on_a_locked_directory_waits_for_the_first
"""

from __future__ import annotations

import copy
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from flexopt.cli import app
from flexopt.studies import ResultStore, StudyError, load_results, parse_study, run_study
from conftest import study_toml


ROOT = Path(__file__).resolve().parents[1]
STUDIES = sorted((ROOT / "studies").glob("*.toml"))
VENV_BIN = str(Path(sys.executable).parent)
runner = CliRunner()

TINY = study_toml(name="tiny", planners=[{"kind": "quintic"}, {"kind": "rigid"}, {"kind": "shaped", "shaper": "zv"}],
                  simulation={"t_after": 0.2},
                  scenarios=[{"name": "nominal"}, {"name": "disturbed", "preset": "paper"}])

COLLOC = study_toml(name="colloc", motion={"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0], "tf": 3.0},
                    planners=[{"kind": "collocation", "m": 1, "nfe": 5}])


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def _text(result) -> str:
    out = result.output
    try:
        out += result.stderr
    except (ValueError, AttributeError):
        pass
    return out


def _study(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _no_partial_files(root: Path) -> None:
    """No temporary file anywhere, and every JSON file parses (nothing half-written)."""
    assert not [p for p in root.rglob("*") if p.name.endswith(".tmp")], list(root.rglob("*.tmp"))
    for p in root.rglob("*.json"):
        json.loads(p.read_text())


def _one_line_error(result, code: int) -> str:
    """The exit code, no traceback, and the error on a line of its own (after any progress bars)."""
    text = _text(result)
    assert result.exit_code == code, text
    assert "Traceback" not in text and any(line.startswith("error: ") for line in text.splitlines()), text
    return text[text.index("error: "):]


# ============================================================================= 1. solver failures (real Ipopt)
@pytest.fixture(scope="module")
def model1():
    from flexopt.model.dynamics import ArmModel
    from flexopt.model.links import table1

    return ArmModel(table1(1))


@pytest.mark.parametrize("options", [{"max_iter": 1}, {"tol": 0.0}, {"no_such_option": 1}],
                         ids=["max_iter=1", "tol=0", "unknown-option"])
def test_an_ipopt_failure_is_solver_failed_not_a_plan(model1, options):
    """Ipopt stopped by max_iter, or refusing tol = 0 or an unknown option: status solver_failed (not usable),
    with Ipopt's exit; never the initial guess dressed as a success."""
    from flexopt.planners import CollocationPlanProblem, FAILED_STATUSES

    c = CollocationPlanProblem(model1, [0.0, 0.0], [1.0, 1.0], 3.0, 1, nfe=5, retry=False,
                               ipopt_options=options).solve()
    assert c.status == "solver_failed" and not c.success and not c.usable and c.status in FAILED_STATUSES
    assert c.solver_exit in ("max_iterations", "error") and c.termination_condition
    assert c.warnings and c.warnings[0].code == "not_converged"


def test_a_free_trajectory_ipopt_failure_is_solver_failed(model1):
    from flexopt.planners import FreeTrajectoryProblem

    r = FreeTrajectoryProblem(model1, [0.0, 0.0], [1.0, 1.0], 3.0, nfe=5, max_iter=1, retry=False).solve()
    assert r.status == "solver_failed" and not r.usable and r.termination_condition == "maxIterations"


def _plan_point(out: Path) -> dict:
    (f,) = list((out / "points" / "plan").glob("*.json"))
    return json.loads(f.read_text())


def test_max_iter_from_the_study_fails_the_run_and_is_recomputed(tmp_path):
    """[planners.solver_options] max_iter = 1: exit 1, solver_failed with Ipopt's termination condition in the
    point, metadata.failures names it, and the next run computes the point again."""
    study = _study(tmp_path, COLLOC + "[planners.solver_options]\nmax_iter = 1\n")
    out = tmp_path / "out"
    for attempt in range(2):
        r = invoke("run", study, "--out", out, "-j", "1", "--no-report", "-q")
        assert r.exit_code == 1, _text(r)
        point = _plan_point(out)
        assert point["status"] == "solver_failed" and point["termination_condition"] == "maxIterations"
        assert point["solver_exit"] == "max_iterations" and point["converged"] is False
        meta = json.loads((out / "metadata.json").read_text())
        assert meta["failures"] and "solver_failed" in meta["failures"][0]
        assert meta["counts"]["plan"] == {"computed": 1, "reused": 0, "total": 1}  # never reused
        summary = pd.read_csv(out / "summary.csv")
        assert (summary["plan_status"] == "solver_failed").all() and (summary["status"] != "success").all()


def test_without_ipopt_the_plan_fails_and_a_working_ipopt_recomputes_it(tmp_path, monkeypatch):
    """No Ipopt at all (no executable on PATH, FLEXOPT_IPOPT=none for the bundled one and cyipopt): solver_failed,
    exit 1, metadata claims no Ipopt version; with Ipopt back the point is computed, not reused."""
    study = _study(tmp_path, COLLOC)
    out = tmp_path / "out"
    path = os.pathsep.join(p for p in os.environ.get("PATH", "").split(os.pathsep) if p and p != VENV_BIN)
    with monkeypatch.context() as m:
        m.setenv("FLEXOPT_IPOPT", "none")
        m.setenv("PATH", path)
        r = invoke("run", study, "--out", out, "-j", "1", "--no-report", "-q")
        assert r.exit_code == 1, _text(r)
        point = _plan_point(out)
        assert point["status"] == "solver_failed" and point["solver_exit"] == "error"
        meta = json.loads((out / "metadata.json").read_text())
        assert meta["ipopt_version"] is None and meta["ipopt"]["working"] is False and meta["failures"]
    r = invoke("run", study, "--out", out, "-j", "1", "--no-report", "-q")
    assert r.exit_code == 0, _text(r)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["counts"]["plan"]["computed"] == 1 and meta["counts"]["plan"]["reused"] == 0
    assert _plan_point(out)["status"] == "success" and meta["ipopt_version"] and meta["ipopt"]["working"]


# ============================================================================= bad input: exit 2, nothing written
def _replace(old: str, new: str, text: str = TINY) -> str:
    assert old in text
    return text.replace(old, new)


NO_MOTION = _replace("thetaf = [1.0, 1.0]", "thetaf = [0.0, 0.0]")
BAD = [
    # solver options (item 1)
    ("ipopt-unknown-option", COLLOC + "[planners.solver_options]\nmax_itr = 3\n",
     "planners[0].solver_options.max_itr: unknown Ipopt option 'max_itr'; did you mean 'max_iter'"),
    ("ipopt-int", COLLOC + "[planners.solver_options]\nmax_iter = 1.5\n", "must be an integer"),
    ("ipopt-tol-zero", COLLOC + "[planners.solver_options]\ntol = 0.0\n", "solver_options.tol"),
    ("ipopt-enum", COLLOC + "[planners.solver_options]\nmu_strategy = 'adaptve'\n", "did you mean 'adaptive'"),
    ("ipopt-interface", COLLOC + "solver = 'ipopt3'\n", "planners[0].solver"),
    # parser edge cases (item 7)
    ("deep-nesting", TINY + "x = " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
    # degenerate studies (item 8)
    ("sweep-empty", TINY + "[sweep]\ntf = []\n", "sweep.tf: needs at least one t_f value"),
    ("tf-duplicate", _replace("tf = 5.0", "tf = [5.0, 5.0]"), "repeats entry 0"),
    ("tf-duplicate-planner", TINY + "[[planners]]\nkind = 'rigid'\nname = 'r2'\ntf = [3.0, 3.0000000001]\n",
     "planners[3].tf"),
    ("tf-tiny", _replace("tf = 5.0", "tf = 4e-10"), "motion.tf: tf must be >= 0.001 s"),
    ("sweep-tf-tiny", TINY + "[sweep]\ntf = [1e-12, 3.0]\n", "sweep.tf[0]"),
    ("sweep-step-tiny", TINY + "[sweep]\ntf = {start = 1.0, stop = 2.0, step = 1e-12}\n", "sweep.tf.step"),
    ("no-motion-sweep", NO_MOTION + "[sweep]\ntf = [2.0, 3.0]\n", "motion.thetaf: equals motion.theta0"),
    ("dtheta0-huge", TINY + "[[scenarios]]\nname = 'x'\ndtheta0 = 1e300\n", "scenarios[2].dtheta0"),
    ("dq0-huge", TINY + "[[scenarios]]\nname = 'x'\ndq0 = [1e300, 0.0]\n", "scenarios[2].dq0"),
]


@pytest.mark.parametrize("name,text,fragment", BAD, ids=[b[0] for b in BAD])
def test_bad_study_exit_2_with_the_key_and_nothing_written(tmp_path, name, text, fragment):
    study = _study(tmp_path, text, f"{name}.toml")
    out = tmp_path / "out"
    r = invoke("run", study, "--out", out)
    msg = _one_line_error(r, 2)
    assert fragment in msg and f"{name}.toml" in msg.splitlines()[0]
    assert not out.exists()
    assert invoke("validate", study).exit_code == 2


def test_empty_or_meaningless_sweep_options_exit_2(tmp_path):
    for args in (("sweep", _study(tmp_path, TINY), "--tf", ""), ("sweep", _study(tmp_path, TINY), "--tf", ","),
                 ("sweep", _study(tmp_path, NO_MOTION, "still.toml"), "--tf", "2,3")):
        r = invoke(*args, "--out", tmp_path / "out")
        _one_line_error(r, 2)
    assert not (tmp_path / "out").exists()


def test_a_utf8_bom_is_accepted(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + TINY.encode())
    r = invoke("validate", p)
    assert r.exit_code == 0, _text(r)


def test_a_fifo_is_refused_not_waited_on(tmp_path):
    """validate and run refuse a FIFO at once (before: they blocked forever opening it)."""
    from flexopt.studies import load_study

    fifo = tmp_path / "study.toml"
    os.mkfifo(fifo)
    outcome: list = []

    def load():
        try:
            load_study(fifo)
            outcome.append("loaded")
        except StudyError as exc:
            outcome.append(exc)

    t = threading.Thread(target=load, daemon=True)  # in a thread: blocking here must not hang the suite
    t.start()
    t.join(timeout=60)
    if t.is_alive():
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))  # release the reader blocked in open()
        t.join(timeout=10)
        pytest.fail("load_study blocked on a FIFO")
    assert isinstance(outcome[0], StudyError) and "FIFO" in str(outcome[0]), outcome
    r = invoke("validate", fifo)
    assert "FIFO" in _one_line_error(r, 2)
    r = invoke("run", fifo, "--out", tmp_path / "out")
    assert "FIFO" in _one_line_error(r, 2) and not (tmp_path / "out").exists()


# ============================================================================= 4. resource bounds
def _sim(*lines: str) -> str:
    return _replace("[simulation]\nt_after = 0.2\n", "[simulation]\n" + "\n".join(lines) + "\n")


HUGE = [
    ("sample-period", _sim("t_after = 0.2", "sample_period = 1e-9"), "simulation.sample_period"),
    ("t-after", _sim("t_after = 1e6"), "simulation.t_after"),
    ("tf", _replace("tf = 5.0", "tf = 1e6"), "motion.tf"),
    ("output-period", _sim("t_after = 0.2", "sample_period = 'continuous'", "output_period = 1e-7").split(
        "[[scenarios]]")[0], "simulation.output_period"),
    ("stiff-plant", TINY + "[[scenarios]]\nname = 'stiff'\nEI_scale = 1e12\n", "scenarios[2].EI_scale"),
    ("sweep", TINY + "[sweep]\ntf = {start = 1.0, stop = 1000.0, step = 0.5}\nplanners = ['quintic', 'rigid']\n",
     "sweep.tf"),
    ("monte-carlo", TINY + "[robustness]\n[robustness.monte_carlo]\nn = 100000\n"
     "[robustness.monte_carlo.distributions]\n"
     "EI_scale = { dist = 'uniform', low = 0.8, high = 1.2 }\n", "robustness.monte_carlo.n"),
]


@pytest.mark.parametrize("name,text,key", HUGE, ids=[h[0] for h in HUGE])
def test_runaway_studies_are_refused_before_anything_runs(tmp_path, monkeypatch, name, text, key):
    """Extreme but valid values: the estimate exceeds a declared limit, exit 2 names the key and the estimate,
    nothing is written, no backend is started (not even a Dask cluster); the limit is raised with an explicit
    option."""
    from flexopt.studies.backend_dask import DaskBackend

    study = _study(tmp_path, text, f"{name}.toml")
    r = invoke("validate", study)
    msg = _one_line_error(r, 2)
    assert "exceeds the resource limits" in msg and key in msg and "~" in msg, msg
    assert "raise --max-" in msg
    out = tmp_path / "out"
    r = invoke("run", study, "--out", out)
    _one_line_error(r, 2)
    assert not out.exists()

    def no_cluster(self):
        raise AssertionError("a backend was started for a study beyond the limits")

    monkeypatch.setattr(DaskBackend, "start", no_cluster)
    r = invoke("run", study, "--out", out, "--backend", "dask")
    assert "exceeds the resource limits" in _one_line_error(r, 2) and not out.exists()
    r = invoke("validate", study, "--max-samples", "1e15", "--max-memory", "1000TiB", "--max-generation", "1000h")
    assert r.exit_code == 0, _text(r)


def test_kernel_compilation_is_estimated_within_the_limit_for_every_valid_arm(tmp_path, monkeypatch):
    """An empty cache: every structure up to 6 links x 6 modes is ready within the default --max-generation
    (the recursive model bounds it); a tighter limit refuses an uncached structure, naming arm.modes; with
    its kernels cached the estimate is 0."""
    from flexopt.model.links import Arm, Link
    from flexopt.studies.bounds import Limits, generation_seconds

    def chain(n, modes):
        return Arm(tuple(Link(length=1.0 - 0.08 * i, rho=1.5, EI=20.0, m_tip=0.5, J_tip=1e-3, J_hub=1e-3,
                              n_modes=modes) for i in range(n)), name=f"chain{n}x{modes}")

    monkeypatch.setenv("FLEXOPT_CACHE", str(tmp_path / "empty-cache"))
    seconds = {(n, m): generation_seconds(chain(n, m)) for n in (1, 3, 6) for m in (1, 2, 6)}
    assert all(0 < t < Limits().max_generation for t in seconds.values()), seconds
    assert seconds[(3, 2)] > seconds[(1, 1)]  # straight-line kernels grow with the structure
    assert generation_seconds(chain(3, 2), cached=True) == 0.0
    study = _study(tmp_path, _replace("modes = 1", "modes = 2"))
    msg = _one_line_error(invoke("validate", study, "--max-generation", "1s"), 2)
    assert "arm.modes" in msg and "compiling the kernels" in msg and "raise --max-generation" in msg, msg
    assert invoke("validate", study).exit_code == 0


def test_limit_options_are_validated():
    r = invoke("validate", ROOT / "studies" / "quick.toml", "--max-memory", "lots")
    _one_line_error(r, 2)


def test_the_shipped_studies_fit_the_default_limits_with_room():
    from flexopt.studies.bounds import Limits, estimate

    lim = Limits()
    for path in STUDIES:
        study = parse_study(path.read_text(), path.name).study
        est = estimate(study, ("runs", "sweep"), workers=2)
        assert est.total_samples * 5 < lim.max_samples and est.peak_memory * 2 < lim.max_memory, path.name
        assert est.tasks and all(t.samples > 0 and t.memory >= 0 for t in est.tasks)


def test_estimates_grow_with_the_work():
    """Halving the sample period doubles a run's controller samples; a longer residual window adds samples."""
    from flexopt.studies.bounds import estimate

    def total(text):
        return estimate(parse_study(text, "x.toml").study, ("runs",)).total_samples

    base = total(TINY)
    finer = total(TINY.replace("t_after = 0.2", "t_after = 0.2\nsample_period = 0.001"))
    longer = total(TINY.replace("t_after = 0.2", "t_after = 2.0"))
    assert 1.8 < finer / base < 2.1 and longer > base


# ============================================================================= 5. output-directory faults
def _immutable(path: Path):
    """Make ``path`` unwritable for this process (chmod for a user, chattr +i for root); undo function."""
    if os.geteuid() != 0:
        os.chmod(path, 0o555)
        return lambda: os.chmod(path, 0o755)
    if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
        pytest.skip("cannot make a directory immutable here")
    return lambda: subprocess.run(["chattr", "-i", str(path)], capture_output=True)


@pytest.fixture(scope="module")
def tiny_results(tmp_path_factory) -> Path:
    """The tiny study's complete results (serial), once per module."""
    out = tmp_path_factory.mktemp("tiny") / "results"
    r = invoke("run", _study(out.parent, TINY), "--out", out, "-j", "1", "--no-report", "-q")
    assert r.exit_code == 0, _text(r)
    return out


def test_out_whose_parent_is_a_file_is_a_one_line_error(tmp_path):
    (tmp_path / "file").write_text("x")
    r = invoke("run", _study(tmp_path, TINY), "--out", tmp_path / "file" / "out", "--no-report")
    msg = _one_line_error(r, 2)
    assert "cannot write the results" in msg


def test_an_unwritable_directory_holding_complete_results_is_a_one_line_error(tmp_path, tiny_results):
    import shutil

    out = tmp_path / "done"
    shutil.copytree(tiny_results, out)
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    undo = _immutable(out)
    try:
        r = invoke("run", _study(tmp_path, TINY), "--out", out, "-j", "1")
        msg = _one_line_error(r, 2)
        assert "not writable" in msg
        assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before
        r = invoke("report", out, "--format", "html")
        _one_line_error(r, 2)
    finally:
        undo()


@pytest.fixture
def tmpfs(tmp_path):
    """A small tmpfs mounted at tmp_path/mnt (root only): (mount point, remount(options))."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mnt)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield mnt, lambda opts: subprocess.run(["mount", "-o", f"remount,{opts}", str(mnt)], check=True)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_read_only_filesystem_is_a_one_line_error(tmp_path, tmpfs):
    mnt, remount = tmpfs
    remount("ro")
    r = invoke("run", _study(tmp_path, TINY), "--out", mnt / "out", "-j", "1", "--no-report")
    msg = _one_line_error(r, 2)
    assert "Read-only file system" in msg


def test_a_full_filesystem_after_partial_work_exits_1_in_one_line(tmp_path, tmpfs):
    """The plans fit, the first closed-loop run's time series does not: exit 1 (points were computed)."""
    mnt, _ = tmpfs
    r = invoke("run", _study(tmp_path, TINY), "--out", mnt / "out", "-j", "1", "--no-report")
    msg = _one_line_error(r, 1)
    assert "No space left on device" in msg and "kept" in msg
    assert list((mnt / "out" / "points" / "plan").glob("*.json"))


# ============================================================================= 6. bounded point names
def test_point_files_are_named_by_a_bounded_key_with_tf_in_the_content(tmp_path):
    from flexopt.studies import phases

    study = parse_study(_replace("tf = 5.0", "tf = 1e220"), "big.toml").study
    jobs = phases.plan_jobs(study, phases.setup_of(study))
    store = ResultStore(tmp_path)
    for j in jobs:
        store.save_point(j.group, j.name, j.key, {"status": "success"}, {"tf": j.labels.tf})
        f = store.point_file(j.group, j.name, j.key)
        assert len(f.name) <= 128 and f.exists()
        assert store.load_point(j.group, j.key)["point"]["tf"] == 1e220
    long = "x" * 1000
    store.save_point("points/run", long, "k1", {"status": "success"})
    assert store.load_point("points/run", "k1")["point"]["name"] == long


# ============================================================================= 9. interrupted runs are reportable
class _StopAfter:
    """A serial backend interrupted (KeyboardInterrupt) after ``n`` finished tasks: what Ctrl-C does."""

    def __init__(self, n: int):
        self.n, self.done, self.closed = n, 0, []

    def map(self, fn, items, on_done=None):
        out = []
        for i, x in enumerate(items):
            if self.done >= self.n:
                raise KeyboardInterrupt
            out.append(fn(x))
            self.done += 1
            if on_done is not None:
                on_done(i, out[-1])
        return out

    def close(self, cancel: bool = False) -> None:
        self.closed.append(cancel)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close(exc[0] is not None)


def test_an_interrupted_run_leaves_reportable_results_listing_the_missing_points(tmp_path):
    ld = parse_study(TINY, "tiny.toml")
    out = tmp_path / "out"
    backend = _StopAfter(4)  # the three plans and one closed-loop run
    with pytest.raises(KeyboardInterrupt):
        run_study(ld, out, backend=backend, parts=("runs",))
    assert backend.closed == [True]  # the workers are stopped before the finished points' tables are written
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["complete"] is False and meta["state"] == "interrupted"
    assert len(meta["missing"]) == 5 and all(m.startswith("points/run ") for m in meta["missing"])
    res = load_results(out)
    assert not res.complete and sorted(res.missing) == sorted(meta["missing"])
    assert len(res.summary) == 1 and len(res.plans) > 0
    _no_partial_files(out)
    r = invoke("report", out, "--format", "html")
    assert r.exit_code == 0, _text(r)
    assert "5 point(s) missing" in _text(r)
    html = (out / "index.html").read_text()
    assert "Incomplete results" in html and meta["missing"][0].split()[1] in html
    r = invoke("run", _study(tmp_path, TINY, "tiny.toml"), "--out", out, "-j", "1", "--no-report", "-q")
    assert r.exit_code == 0, _text(r)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["complete"] and meta["counts"]["run"]["reused"] == 1 and meta["counts"]["plan"]["computed"] == 0
    assert load_results(out).complete and not load_results(out).missing


# ============================================================================= processes: signals, kill -9, locks
def _cli(*args, env=None, cwd=None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "flexopt.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=cwd)


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(stat[1]) == pid:
                out.append(int(d))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


def _wait_for(cond, proc, timeout: float = 300.0, what: str = "") -> None:
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            pytest.fail(f"the run ended before {what}: rc={proc.returncode} {proc.stderr.read()[-2000:]}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.05)


pytestmark_linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc")


def test_sigint_inside_a_ctypes_callback_still_ends_the_run():
    """The mechanism of the lost Ctrl-C: a KeyboardInterrupt raised inside a ctypes callback (numba's compiler
    runs such callbacks) is printed and swallowed.  Under the guard it is raised again and the work ends."""
    script = r"""
import ctypes, importlib.util, os, signal, sys, time
spec = importlib.util.spec_from_file_location("interrupts", %r)  # the module alone: no package import
interrupts = importlib.util.module_from_spec(spec)
spec.loader.exec_module(interrupts)
Interrupted, guard = interrupts.Interrupted, interrupts.guard
libc = ctypes.CDLL(None)
CMP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int))
fired = []
def cmp(a, b):
    if not fired:
        fired.append(1)
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10000):
            pass  # the handler runs here, inside the callback
    return a[0] - b[0]
arr = (ctypes.c_int * 64)(*range(64, 0, -1))
try:
    with guard():
        libc.qsort(arr, 64, ctypes.sizeof(ctypes.c_int), CMP(cmp))
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30:
            sum(range(1000))
    print("finished")
except Interrupted as e:
    print("interrupted", e.signum)
"""
    env = {**os.environ, "FLEXOPT_DEBUG_INTERRUPTS": "1"}
    script = script % str(ROOT / "flexopt" / "studies" / "interrupts.py")
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=env)
    assert p.stdout.strip() == f"interrupted {int(signal.SIGINT)}", (p.stdout, p.stderr[-2000:])
    assert "[interrupts] repeat 1" in p.stderr  # the first KeyboardInterrupt was swallowed, the repeat ended it


@pytestmark_linux
def test_sigint_during_numba_compilation_exits_130_without_partial_files(tmp_path):
    """Empty caches (flexopt's kernels, numba's default) force the compile; SIGINT once numba has cached two
    functions, while it compiles the rest."""
    n_cached = 2
    study = _study(tmp_path, TINY)
    out = tmp_path / "out"
    cache = tmp_path / "cache"
    env = {**os.environ, "FLEXOPT_CACHE": str(cache), "NUMBA_CACHE_DIR": str(cache / "numba-default")}
    proc = _cli("run", study, "--out", out, "-j", "1", "--no-report", "-q", env=env)
    _wait_for(lambda: cache.exists() and sum(1 for p in cache.rglob("*.nbi")) >= n_cached, proc,
              what="numba compiling")
    t_signal = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("SIGINT did not end the run")
    seconds = time.monotonic() - t_signal
    assert proc.returncode == 130, (proc.returncode, seconds, err[-3000:])
    assert "interrupted (SIGINT)" in err and "Traceback" not in err, err[-3000:]
    if out.exists():
        _no_partial_files(out)
        meta = json.loads((out / "metadata.json").read_text())
        assert meta["complete"] is False and meta["state"] == "interrupted"


@pytestmark_linux
def test_sigterm_stops_the_workers_keeps_the_finished_points_and_exits_143(tmp_path):
    study = _study(tmp_path, TINY.replace("t_after = 0.2", "t_after = 3.0"))  # closed loops that take a while
    out = tmp_path / "out"
    proc = _cli("run", study, "--out", out, "-j", "2", "--no-report", "-q")
    _wait_for(lambda: len(_children(proc.pid)) >= 2 and any(out.glob("points/*/*.json")), proc,
              what="the worker processes and a finished point")
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("SIGTERM did not end the run")
    assert proc.returncode in (143, 130), (proc.returncode, err[-3000:])
    t0 = time.monotonic()
    while any(_alive(w) for w in workers) and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "orphaned workers"
    _no_partial_files(out)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["complete"] is False and meta["state"] == "interrupted" and meta["missing"]
    kept = {p.stem.rpartition("-")[2] for p in out.glob("points/*/*.json")}
    assert kept
    r = invoke("report", out, "--format", "html")
    assert r.exit_code == 0 and "missing" in _text(r), _text(r)
    r = invoke("run", study, "--out", out, "-j", "1", "--no-report", "-q")
    assert r.exit_code == 0, _text(r)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["complete"] and sum(c["reused"] for c in meta["counts"].values()) >= len(kept)


@pytestmark_linux
def test_kill_9_leaves_a_reportable_directory_and_the_rerun_completes_it(tmp_path, tiny_results):
    study = _study(tmp_path, TINY)
    out = tmp_path / "out"
    proc = _cli("run", study, "--out", out, "-j", "1", "--no-report", "-q")
    _wait_for(lambda: len(list(out.glob("points/plan/*.json"))) >= 2, proc, what="two plans")
    proc.kill()
    proc.communicate(timeout=60)
    meta = json.loads((out / "metadata.json").read_text())  # written first
    assert meta["complete"] is False and meta["state"] == "running"
    for p in out.rglob("*.json"):
        json.loads(p.read_text())  # whatever is there is whole (a .tmp may be left by the kill)
    res = load_results(out)
    assert not res.complete and res.missing and len(res.missing) < 9
    r = invoke("report", out, "--format", "html")
    assert r.exit_code == 0, _text(r)
    r = invoke("run", study, "--out", out, "-j", "1", "--no-report", "-q")
    assert r.exit_code == 0, _text(r)
    _no_partial_files(out)  # the rerun removed the killed run's temporary files
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["complete"] and meta["counts"]["plan"]["reused"] >= 2
    clean, resumed = (pd.read_csv(d / "summary.csv") for d in (tiny_results, out))
    timing = [c for c in clean.columns if "seconds" in c]
    pd.testing.assert_frame_equal(resumed.drop(columns=timing), clean.drop(columns=timing))  # as a clean run


def _sleep_in_worker(args) -> int:
    """A task that tells where it runs, then takes far longer than the test (stands for a long point)."""
    path, seconds = args
    Path(path).write_text(str(os.getpid()))
    time.sleep(seconds)
    return os.getpid()


@pytestmark_linux
def test_an_interrupted_dask_run_stops_its_local_cluster_at_once(tmp_path):
    """Ctrl-C while a Dask task runs: map raises the interrupt, close(cancel=True) does not wait for the task,
    the LocalCluster's worker process is gone; close is idempotent.  The workers ignore SIGINT (the
    terminal sends it to the whole process group; the parent stops them)."""
    pytest.importorskip("distributed")
    import _thread

    from flexopt.studies import DaskBackend

    marker = tmp_path / "pid"
    backend = DaskBackend(1, warm=False).start()
    try:
        def interrupt_when_running():
            t0 = time.monotonic()
            while not marker.exists() and time.monotonic() - t0 < 120:
                time.sleep(0.05)
            _thread.interrupt_main()

        timer = threading.Thread(target=interrupt_when_running, daemon=True)
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            backend.map(_sleep_in_worker, [(str(marker), 600.0)])
        timer.join()
        worker = int(marker.read_text())
        assert _alive(worker)
        ignored = int(next(x for x in Path(f"/proc/{worker}/status").read_text().splitlines()
                           if x.startswith("SigIgn:")).split()[1], 16)
        assert ignored & (1 << (signal.SIGINT - 1)), "a Ctrl-C to the process group would hit the worker"
    finally:
        backend.close(cancel=True)
    t0 = time.monotonic()
    while _alive(worker) and time.monotonic() - t0 < 10:  # a killed process takes a moment to be reaped
        time.sleep(0.1)
    assert not _alive(worker), "the worker still runs the interrupted task"
    backend.close(cancel=True)  # idempotent


@pytestmark_linux
def test_a_second_run_on_a_locked_directory_waits_for_the_first(tmp_path):
    """While another run holds the directory's lock, a run waits (with a message) and writes nothing; when the
    lock is released it runs."""
    study = _study(tmp_path, TINY)
    out = tmp_path / "out"
    out.mkdir()
    store = ResultStore(out)
    lines: list[str] = []
    with store.lock():
        proc = _cli("sweep", study, "--tf", "5", "--out", out, "--no-report", "-q")
        reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
        reader.start()
        _wait_for(lambda: any("waiting" in x for x in lines), proc, timeout=120, what="the waiting message")
        time.sleep(0.5)
        assert proc.poll() is None and not (out / "metadata.json").exists()
        assert any("in use by another run" in x and f"pid {os.getpid()}" in x for x in lines), lines
    assert proc.wait(timeout=300) == 0, lines
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["complete"] and meta["counts"]["sweep"]["computed"] == 1


# ============================================================================= mutation table (in-process)
def _leaves(node, path=()):
    """(path, value) of every scalar or list leaf of parsed TOML data."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(node, list) and node and all(isinstance(x, dict) for x in node):
        for i, v in enumerate(node):
            yield from _leaves(v, (*path, i))
    else:
        yield path, node


def _set(data, path, value=None, delete=False):
    d = data
    for p in path[:-1]:
        d = d[p]
    if delete:
        del d[path[-1]]
    else:
        d[path[-1]] = value


def _key(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else ("." if out else "") + str(p)
    return out


def _mutations():
    """(id, study file, data, mutated key path, kind) generated from every shipped study."""
    for file in STUDIES:
        base = tomllib.loads(file.read_text())
        for path, value in _leaves(base):
            key = _key(path)
            muts = []
            if isinstance(value, bool):
                muts += [("wrong-type", "yes")]
            elif isinstance(value, (int, float)):
                muts += [("wrong-type", "x"), ("nan", math.nan), ("inf", math.inf), ("negative", -abs(value) - 1.0),
                         ("zero", 0), ("huge", 1e300)]
            elif isinstance(value, str):
                muts += [("wrong-type", 1.5), ("empty", "")]
            elif isinstance(value, list):
                muts += [("empty-list", []), ("wrong-item", ["x"]), ("wrong-type", "x")]
            muts.append(("delete", None))
            muts.append(("unknown-key", value))
            for kind, v in muts:
                data = copy.deepcopy(base)
                if kind == "delete":
                    _set(data, path, delete=True)
                elif kind == "unknown-key":
                    _set(data, (*path[:-1], f"{path[-1]}x"), v)
                else:
                    _set(data, path, v)
                yield f"{file.stem}:{key}:{kind}", file, data, key, kind


MUST_REJECT = {"wrong-type", "nan", "inf", "unknown-key", "wrong-item"}


def test_mutation_table_of_the_shipped_studies():
    """Every mutation is either rejected with the file and a key path (the mutated key, or the key it breaks),
    or valid and estimated; never another exception.  Type errors, NaN/inf and unknown keys are always rejected."""
    from flexopt.studies.bounds import Limits, estimate
    from flexopt.studies.schema import study_from_data

    counts = {"rejected": 0, "accepted": 0, "beyond limits": 0}
    cases = list(_mutations())
    assert len(cases) >= 200
    for case_id, file, data, key, kind in cases:
        try:
            ld = study_from_data(data, file.name)
        except StudyError as exc:
            counts["rejected"] += 1
            assert exc.file == file.name and exc.issues, case_id
            paths = [i.path for i in exc.issues]
            head = key.split(".")[0].split("[")[0]
            if kind == "unknown-key":
                assert any(p == f"{key}x" for p in paths) and "did you mean" in str(exc), (case_id, str(exc))
            elif kind in MUST_REJECT:
                assert any(p.startswith(head) or p == "<top level>" for p in paths), (case_id, paths)
            continue
        assert kind not in MUST_REJECT, f"{case_id}: accepted"
        est = estimate(ld.study, ("runs", "sweep") if ld.study.sweep else ("runs",), workers=2)
        counts["beyond limits" if est.issues(Limits()) else "accepted"] += 1
    print(f"\nmutation table: {len(cases)} cases: {counts}")
    assert counts["rejected"] >= 150 and counts["accepted"] > 0 and counts["beyond limits"] > 0
