"""flexopt export: the round trip (export -> read -> closed loop reproduces the stored residual), the formats,
the stored reference against a recomputation, the run selector, the checks (limits, continuity, status), and the
domain pieces (JointLimits, the continuity rule, ReferenceFit, ReplaySource/ReplayGain)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from flexopt.cli import app
from flexopt.control.limits import JointLimits, first_jump, first_limit_violation
from flexopt.diagnostics import OptionError
from flexopt.simulation import simulate
from flexopt.simulation.replay import ReplayGain, ReplaySource
from flexopt.studies import StudyError, load_study, parse_study
from flexopt.studies.export import ExportCheckError, ExportError, export_run, sample_run, select_run
from flexopt.studies.export_formats import EXPORT_FORMATS, read_export

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def _text(result) -> str:
    out = result.output
    try:
        out += result.stderr
    except (ValueError, AttributeError):
        pass
    return out


def _row(root: Path, run: str) -> pd.Series:
    s = pd.read_csv(root / "summary.csv")
    return s[s["run"] == run].iloc[0]


def _append_to_study(root: Path, text: str) -> None:
    p = root / "study.toml"
    p.write_text(p.read_text("utf-8") + "\n" + text, "utf-8")


# ----------------------------------------------------------------------------- round trip
def _replay_residual(root: Path, run: str, ref, gain=None, effort_scale: float = 1.0):
    """Residual of the closed loop on the exported samples (the study's plant, scenario and options)."""
    study = load_study(root / "study.toml").study
    row = _row(root, run)
    model = study.arm.model()
    Ts = float(row["sample_period_s"])
    assert math.isclose(ref.rate * Ts, 1.0), "like for like: the export's rate is the run's controller rate"
    sc = next(s for s in study.scenarios if s.name == row["scenario"])
    if gain is None:
        gain = study.controller_named(row["controller"]).build(model, None, Ts)
    src = ReplaySource(ref.t0, ref.tf, ref.rate, ref.positions, ref.velocities, effort_scale * ref.effort, model.ne)
    res = simulate(model, src, gain, study.simulation.build(Ts), sc.build(study.simulation.seed))
    assert res.ok, res.message
    return res.metrics, float(row["residual_peak_m"])


def test_round_trip_ros2_reproduces_the_stored_residual(quick_results, tmp_path):
    """The disturbed plant (parameter errors, initial errors, noise) under the paper's gains at 1 kHz, from the
    ROS 2 file alone (its gains from the study): the stored residual within 1 %; without u_ff it is far off."""
    run = "optimal-tf005.0000-disturbed-paper"
    res = export_run(quick_results, run, rate=1000.0, fmt="ros2", out=tmp_path / "plan.yaml")
    ref = read_export(res.path)
    assert ref.n_samples == 5001 and ref.metadata["run"] == run
    m, stored = _replay_residual(quick_results, run, ref)
    assert abs(m.residual_peak - stored) <= 0.01 * stored
    for i in (1, 2):
        assert abs(m.residual_peak_tip[i - 1] - _row(quick_results, run)[f"residual_peak_tip{i}_m"]) <= 0.01 * stored
    m0, _ = _replay_residual(quick_results, run, ref, effort_scale=0.0)
    assert abs(m0.residual_peak - stored) > 0.1 * stored  # the comparison can fail: the feedforward matters


@pytest.mark.slow
def test_round_trip_json_with_the_scheduled_gain(quick_results, tmp_path):
    """The scheduled k(t) run at 0.1 ms, exported at 10 kHz with its gains, replayed with the file's gains."""
    run = "method-tf005.0000-nominal-scheduled"
    res = export_run(quick_results, run, rate=1e4, fmt="json", out=tmp_path / "plan.json")
    ref = read_export(res.path)
    assert ref.metadata["controller_kind"] == "scheduled"
    assert np.ptp(ref.Kp[:, 0]) > 0 and np.allclose(ref.Kd, 0.5 * ref.Kp)  # k(t) [I, 0.5 I], not constant
    m, stored = _replay_residual(quick_results, run, ref, gain=ref.replay_gain())
    assert abs(m.residual_peak - stored) <= 0.01 * stored


# ----------------------------------------------------------------------------- formats
def test_formats_carry_the_metadata_and_read_back_exactly(results_copy, tmp_path):
    _append_to_study(results_copy, '[export]\njoint_names = ["shoulder", "elbow"]\nframe_id = "base_link"\n')
    meta = json.loads((results_copy / "metadata.json").read_text())
    run = "method-tf005.0000-nominal-paper"
    refs = {}
    for fmt, form in EXPORT_FORMATS.items():
        res = export_run(results_copy, run, rate=300.0, fmt=fmt)
        assert res.path.parent == results_copy / "exports" and res.path.name.startswith(f"{run}-300hz")
        if form.read is None:  # a controller configuration: no samples to read back
            continue
        refs[fmt] = (res.reference, read_export(res.path))
        back = refs[fmt][1].metadata
        assert back["study_sha256"] == meta["study"]["sha256"]
        assert back["flexopt_version"] and back["planner"] == "method" and back["tf_s"] == 5.0
        assert back["rate_hz"] == 300.0 and back["file_format"] == fmt
        assert refs[fmt][1].joint_names == ("shoulder", "elbow")
    written, _ = refs["csv"]
    assert written.n_samples == 1501 and written.t[-1] == pytest.approx(5.0)
    for fmt, (_, back) in refs.items():
        assert back.sha256 == back.metadata["reference_sha256"] == written.metadata["reference_sha256"], fmt
        if fmt not in ("csv", "json"):  # the ROS files: integer nanoseconds
            np.testing.assert_allclose(back.t, written.t, rtol=0, atol=1e-9)
        else:
            np.testing.assert_array_equal(back.t, written.t)
        for f in ("positions", "velocities", "accelerations", "effort"):
            np.testing.assert_array_equal(getattr(back, f), getattr(written, f), err_msg=f"{fmt} {f}")
        if fmt in ("csv", "json"):  # the ROS messages have no field for them
            for f in ("tip_deflection", "Kp", "Kd"):
                np.testing.assert_array_equal(getattr(back, f), getattr(written, f), err_msg=f"{fmt} {f}")
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    msg = yaml.load((results_copy / "exports" / f"{run}-300hz.yaml").read_text(), Loader=loader)
    assert msg["header"]["frame_id"] == "base_link" and msg["joint_names"] == ["shoulder", "elbow"]
    assert set(msg["points"][0]) == {"positions", "velocities", "accelerations", "effort", "time_from_start"}
    ns = [p["time_from_start"]["sec"] * 10**9 + p["time_from_start"]["nanosec"] for p in msg["points"]]
    assert all(isinstance(p["time_from_start"]["nanosec"], int) and 0 <= p["time_from_start"]["nanosec"] < 10**9
               for p in msg["points"])
    assert np.all(np.diff(ns) > 0) and ns[-1] == 5 * 10**9


def test_a_rate_off_the_motion_grid_ends_at_rest(quick_results, tmp_path):
    ref, _ = sample_run(quick_results, "method-tf005.0000-nominal-paper", 301.7)
    assert ref.t[-2] < 5.0 < ref.t[-1]
    np.testing.assert_allclose(ref.positions[-1], [np.pi / 2, np.pi / 2], atol=1e-12)
    assert np.all(ref.velocities[-1] == 0) and np.all(ref.tip_deflection[-1] == 0)
    np.testing.assert_allclose(ref.effort[-1], 0.0, atol=1e-9)  # no gravity: h_r = 0 at rest


def test_the_stored_reference_matches_a_recomputation(quick_results):
    run = "method-tf005.0000-disturbed-paper"
    stored, _ = sample_run(quick_results, run, 1000.0)
    fresh, _ = sample_run(quick_results, run, 1000.0, recompute=True)
    assert stored.metadata["source"] == "stored" and fresh.metadata["source"] == "recomputed"
    np.testing.assert_array_equal(stored.positions, fresh.positions)
    for f in ("effort", "tip_deflection"):
        a, b = getattr(stored, f), getattr(fresh, f)
        assert np.max(np.abs(a - b) / np.max(np.abs(b), axis=0)) < 2e-6, f  # the fit's 1e-6 at its midpoints
    np.testing.assert_array_equal(stored.Kp, fresh.Kp)
    assert stored.metadata["reference_max_rel_error"] <= 1e-6


# ----------------------------------------------------------------------------- selector
def test_the_run_selector(quick_results):
    s = pd.read_csv(quick_results / "summary.csv")
    assert select_run(s, "optimal-tf005.0000-nominal-paper")["run"] == "optimal-tf005.0000-nominal-paper"
    row = select_run(s, "planner=optimal, tf=5.0, scenario=disturbed")
    assert row["run"] == "optimal-tf005.0000-disturbed-paper"
    assert select_run(s, "planner=method,scenario=nominal,controller=scheduled")["controller"] == "scheduled"
    with pytest.raises(ExportError) as e:
        select_run(s, "planner=method")
    assert "3 runs match" in e.value.summary and sum("method-" in d for d in e.value.details) == 3
    with pytest.raises(ExportError) as e:
        select_run(s, "planner=optimal,tf=3")
    assert "no run matches" in e.value.summary and len(e.value.details) == 1 + len(s)
    with pytest.raises(ExportError, match="did you mean 'planner'"):
        select_run(s, "plannr=optimal")
    with pytest.raises(ExportError, match="did you mean 'optimal-tf005.0000-nominal-paper'"):
        select_run(s, "optimal-tf005.0000-nominal-papr")


def test_cli_selector_errors_exit_2_and_write_nothing(results_copy):
    r = invoke("export", results_copy, "--run", "planner=method")
    assert r.exit_code == 2 and "3 runs match" in _text(r) and "method-tf005.0000-nominal-scheduled" in _text(r)
    r = invoke("export", results_copy, "--run", "optimal-tf005.0000-nominal-paper", "--format", "yaml")
    assert r.exit_code == 2 and "csv, json, ros2" in _text(r)
    r = invoke("export", results_copy, "--run", "optimal-tf005.0000-nominal-paper", "--rate", "0")
    assert r.exit_code == 2 and "positive rate" in _text(r)
    assert not (results_copy / "exports").exists()
    r = invoke("export", "--help")
    assert r.exit_code == 0 and "Examples" in r.output and "flexopt export" in r.output


# ----------------------------------------------------------------------------- checks
def test_a_limit_violation_names_the_first_sample_and_writes_nothing(results_copy):
    run = "method-tf005.0000-nominal-paper"
    free, _ = sample_run(results_copy, run, 1000.0)
    k = int(np.flatnonzero(np.abs(free.effort[:, 1]) > 0.3)[0])
    _append_to_study(results_copy, '[limits]\ntorque = [20.0, 0.3]\nvelocity = 3.0\n'
                     '[export]\njoint_names = ["shoulder", "elbow"]\n')
    r = invoke("export", results_copy, "--run", run, "--format", "ros2")
    out = _text(r)
    assert r.exit_code == 3, out
    assert f"t = {free.t[k]:.6g} s (sample {k} of 5001), joint 2 'elbow'" in out
    assert f"torque u_ff = {free.effort[k, 1]:.6g} N m, beyond the limit +-0.3 N m" in out
    assert "limits.torque = [20, 0.3] N m" in out
    assert not (results_copy / "exports").exists()


def test_a_jump_fails_the_continuity_check(results_copy):
    """A trajectory with a 0.01 rad step of joint 2 at t = 2.5 s (a planner bug) is refused."""
    run = "optimal-tf005.0000-nominal-paper"
    f = next((results_copy / "points" / "run").glob(f"{run}-*.json"))
    d = json.loads(f.read_text())
    tr = d["export"]["trajectory"]
    x, c = np.array(tr["x"]), np.array(tr["c"])
    from scipy.interpolate import PPoly

    pp = PPoly(c, x)
    k = c.shape[0]
    second = np.array([pp.derivative(k - 1 - m)(2.5) / math.factorial(k - 1 - m) for m in range(k)])
    second[-1, 1] += 0.01
    tr["x"], tr["c"] = [0.0, 2.5, 5.0], np.stack([c[:, 0], second], axis=1).tolist()
    f.write_text(json.dumps(d))
    with pytest.raises(ExportCheckError) as e:
        export_run(results_copy, run, rate=1000.0)
    j = e.value.violation
    assert e.value.check == "continuity" and j.channel == "position" and j.joint == 1
    assert j.t1 == pytest.approx(2.5) and j.change == pytest.approx(0.01, rel=0.1)
    assert "between t = 2.499 s and 2.5 s" in e.value.details[0]
    assert not (results_copy / "exports").exists()


def test_an_unstable_run_is_not_exported(results_copy):
    run = "rigid-tf005.0000-nominal-paper"
    f = next((results_copy / "points" / "run").glob(f"{run}-*.json"))
    d = json.loads(f.read_text())
    d.update(status="unstable", message="blow-up at t = 3.2 s (max|x| > 1e+04)")
    f.write_text(json.dumps(d))
    r = invoke("export", results_copy, "--run", run)
    assert r.exit_code == 3 and "'unstable'" in _text(r) and "blow-up at t = 3.2 s" in _text(r)


# ----------------------------------------------------------------------------- domain pieces
def test_joint_limits_rules_and_the_first_violation():
    with pytest.raises(OptionError) as e:
        JointLimits(jerk=[1.0, -2.0])
    assert e.value.option == "jerk"
    lim = JointLimits(torque=[1.0, 2.0], velocity=0.5)
    assert lim.kinds == ("torque", "velocity") and np.all(lim.vector("jerk", 2) == np.inf)
    with pytest.raises(OptionError):
        lim.vector("torque", 3)
    t = np.arange(5) * 0.1
    u = np.zeros((5, 2))
    v = np.zeros((5, 2))
    u[3, 1] = 2.5
    v[2, 0] = -0.6
    first = first_limit_violation(t, {"torque": u, "velocity": v}, lim)
    assert (first.kind, first.index, first.joint, first.value, first.limit) == ("velocity", 2, 0, -0.6, 0.5)
    assert first.n_samples == 2 and first_limit_violation(t, {"torque": u, "velocity": 0 * v}, lim).index == 3
    v[2, 0] = np.nan
    assert first_limit_violation(t, {"torque": 0 * u, "velocity": v}, lim).index == 2  # NaN is not within limits


def test_continuity_rule_on_a_sine():
    t = np.arange(0, 1.0, 1e-3)
    x, dx = np.sin(7 * t)[:, None], 7 * np.cos(7 * t)[:, None]
    assert first_jump(t, {"x": (x, dx, "x'", "u", "u/s")}) is None
    y = x.copy()
    y[400:] += 0.02  # a step of 0.02 where 7 Ts = 0.007 is allowed
    j = first_jump(t, {"x": (y, dx, "x'", "u", "u/s")})
    assert j.index == 399 and j.change == pytest.approx(0.02 + x[400, 0] - x[399, 0])
    assert j.allowed == pytest.approx(1.05 * 7e-3 + 1e-6 * np.max(np.abs(y)), rel=1e-6)
    coarse = t[::100]  # 10 samples per second of a 7 rad/s sine: still explained by the derivative
    assert first_jump(coarse, {"x": (x[::100], dx[::100], "x'", "u", "u/s")}) is None


def test_reference_fit_accuracy_and_data_round_trip(quick_study):
    from flexopt.control.reference import ReferenceFit, fit_reference
    from flexopt.simulation import rigid_desired
    from flexopt.trajectories import quintic

    model = quick_study.study.arm.model()
    src = rigid_desired(model, quintic([0.0, 0.0], [1.0, 1.5], 2.0))
    errs = []
    t = np.linspace(-0.5, 2.5, 6001)
    u = src.desired(t).u_ff
    for tol in (1e-4, 1e-6, 1e-8):
        fit = ReferenceFit.from_data(json.loads(json.dumps(fit_reference(src, model.tip_deflection, tol).to_data())))
        err = np.max(np.abs(fit.evaluate(t)[0] - u) / np.max(np.abs(u), axis=0))
        assert err <= 2 * tol and fit.max_rel_error <= tol  # midpoints measured, dense check within 2x
        errs.append((fit.n_nodes, err))
    assert errs[0][0] < errs[1][0] < errs[2][0] and errs[0][1] > errs[2][1]
    du = fit.derivative(t[1:-1])[0]
    np.testing.assert_allclose(du[1000:-1000], np.gradient(u, t, axis=0)[1001:-1001], rtol=0, atol=1e-4)


def test_a_torque_jump_at_a_breakpoint_stays_a_jump_and_fails_continuity(quick_study):
    """Bang-bang acceleration (+a then -a): u_ff jumps at t = 1 s; the fit keeps the jump, the check finds it."""
    from flexopt.control.reference import fit_reference
    from flexopt.simulation import rigid_desired
    from flexopt.trajectories import JointTrajectory

    model = quick_study.study.arm.model()
    a = 0.5
    c = np.zeros((3, 2, 2))
    c[:, 0, :] = np.array([0.5 * a, 0.0, 0.0])[:, None]
    c[:, 1, :] = np.array([-0.5 * a, a, 0.5 * a])[:, None]
    src = rigid_desired(model, JointTrajectory.from_coefficients(np.array([0.0, 1.0, 2.0]), c))
    fit = fit_reference(src, model.tip_deflection)
    assert fit.max_rel_error <= 1e-6 and len(fit.pieces) == 2
    left, right = src.desired(np.array([1 - 1e-7, 1 + 1e-7])).u_ff
    fl, fr = fit.evaluate(np.array([1.0, 1 + 1e-12]))[0]
    np.testing.assert_allclose([fl, fr], [left, right], atol=1e-5)
    assert np.max(np.abs(right - left)) > 0.1
    t = np.arange(2001) * 1e-3
    u, du = fit.evaluate(t)[0], fit.derivative(t)[0]
    j = first_jump(t, {"effort": (u, du, "du_ff/dt", "N m", "N m/s")})
    assert j is not None and j.t0 == pytest.approx(1.0)


def test_replay_holds_each_sample():
    th = np.arange(8.0).reshape(4, 2)
    src = ReplaySource(1.0, 1.3, 10.0, th, 2 * th, 3 * th, ne=3)
    d = src.desired(np.array([0.5, 1.0, 1.0999, 1.1, 1.25, 9.0]))
    np.testing.assert_array_equal(d.theta[:, 0], [0, 0, 0, 2, 4, 6])
    assert d.Q.shape == (6, 3) and not d.Q.any()
    g = ReplayGain(1.0, 10.0, th + 1, th + 2)
    assert g.at(1.21).Kp.tolist() == [5.0, 6.0] and g.sample([1.0, 2.0]).Kd.tolist() == [[2.0, 3.0], [8.0, 9.0]]


def test_limits_and_export_sections_report_key_paths():
    base = (ROOT / "studies" / "quick.toml").read_text()
    cases = {"[limits]\ntorque = [1.0, 2.0, 3.0]\n": ("limits.torque", "3 entries"),
             "[limits]\njerk = 0\n": ("limits.jerk", "> 0"),
             "[limits]\nvelocty = 1\n": ("limits.velocty", "did you mean 'velocity'"),
             '[export]\njoint_names = ["a"]\n': ("export.joint_names", "has 1 entries"),
             '[export]\njoint_names = ["a", "a"]\n': ("export.joint_names", "unique"),
             "[export]\nrate = -5\n": ("export.rate", "> 0")}
    for extra, (path, words) in cases.items():
        with pytest.raises(StudyError) as e:
            parse_study(base + extra, "q.toml")
        assert e.value.issues[0].path == path and words in str(e.value), extra
    ok = parse_study(base + "[limits]\ntorque = [20, 2]\nvelocity = 3\n", "q.toml").study.limits.build()
    assert ok.torque == (20.0, 2.0) and ok.velocity == 3.0 and ok.jerk is None
