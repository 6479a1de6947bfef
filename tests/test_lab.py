"""Issue 23: from the lab and back.

The ros2_control export (``--no-effort``, the FollowJointTrajectory goal, the controller configuration, the
refusal of a run flagged not valid or outside ``[limits]``, the CSV that pandas reads as it is), the record
reader's errors (each named, nothing written), and the whole round trip on a simulated lab: export a bag, run
it on the disturbed plant with joint friction through the ideal loop, record the sensors as a rosbag2 (noise,
jitter, one dropped message), ``flexopt identify`` it, re-plan with ``[arm] from = "identified.toml"``, export,
run again: the residual falls to what ``[adapt]`` reaches on the same plant in simulation.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from flexopt.cli import app
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import Actuator
from flexopt.simulation import Perturbation
from flexopt.studies import load_study
from flexopt.studies.export import TOLERANCE_FACTOR, export_run
from flexopt.studies.exports import read_export
from flexopt.studies.lab import LabNoise, run_reference, write_recorded_bag
from flexopt.studies.recorded import RecordError, read_record
from flexopt.studies.specs import RecordSpec

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
RUN = "optimal-tf005.0000-nominal-paper"
VISCOUS = 0.05  # N m s/rad, the lab plant's joint friction (the nominal model has none)


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def _text(result) -> str:
    out = result.output
    try:
        out += result.stderr
    except (ValueError, AttributeError):
        pass
    return out


def _comments(path: Path) -> dict:
    meta = {}
    for line in path.read_text().splitlines():
        if line.startswith("# ") and ": " in line:
            k, _, v = line[2:].partition(": ")
            try:
                meta[k] = json.loads(v)
            except ValueError:
                pass
    return meta


# ----------------------------------------------------------------------------- export for ros2_control
def test_no_effort_goal_tolerances_and_the_controller_configuration(results_copy):
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    study = load_study(results_copy / "study.toml").study
    res = export_run(results_copy, RUN, rate=1000.0, fmt="follow_joint_trajectory", effort=False)
    goal = yaml.load(res.path.read_text(), Loader=loader)
    pts = goal["trajectory"]["points"]
    assert all(p["effort"] == [] for p in pts) and len(pts) == 5001
    assert read_export(res.path).effort is None and res.reference.metadata["effort"] is False
    # the tolerances: TOLERANCE_FACTOR x the stored closed loop's own errors (the stored series, the final error)
    point = json.loads((results_copy / res.reference.metadata["point"]).read_text())
    s = point["series"]
    t, err = np.asarray(s["t"]), np.abs(np.asarray(s["theta"]) - np.asarray(s["theta_d"]))
    peak = err[t <= 5.0 + 1e-9].max(axis=0)
    path_tol = [d["position"] for d in goal["path_tolerance"]]
    assert [d["name"] for d in goal["path_tolerance"]] == ["joint1", "joint2"]
    np.testing.assert_allclose(path_tol, np.maximum(TOLERANCE_FACTOR * peak, 1e-3), rtol=1e-12)
    final = [point["metrics"][f"final_error_joint{i}_rad"] for i in (1, 2)]
    np.testing.assert_allclose([d["position"] for d in goal["goal_tolerance"]],
                               np.maximum(TOLERANCE_FACTOR * np.asarray(final), 1e-3), rtol=1e-12)
    gt = goal["goal_time_tolerance"]
    assert gt["sec"] + 1e-9 * gt["nanosec"] == pytest.approx(study.simulation.t_after)
    # the joint_trajectory_controller parameters: the run's gains, the export's rate, the effort interface
    cfg_res = export_run(results_copy, RUN, rate=1000.0, fmt="jtc_config")
    cfg = yaml.safe_load(cfg_res.path.read_text())
    assert "ros2_controllers 4.x" in cfg_res.path.read_text().splitlines()[0]
    assert cfg["controller_manager"]["ros__parameters"]["update_rate"] == 1000
    p = cfg["joint_trajectory_controller"]["ros__parameters"]
    assert p["joints"] == ["joint1", "joint2"] and p["command_interfaces"] == ["effort"]
    gain = study.controller_named("paper").build(study.arm.model(), None, 1e-3).sample(np.array([0.0]))
    assert [p["gains"][j]["p"] for j in p["joints"]] == list(np.ravel(gain.Kp))
    assert [p["gains"][j]["d"] for j in p["joints"]] == list(np.ravel(gain.Kd))
    assert p["constraints"]["joint1"]["trajectory"] == path_tol[0]


def test_a_scheduled_gain_has_no_controller_configuration(results_copy):
    r = invoke("export", results_copy, "--run", "method-tf005.0000-nominal-scheduled", "--file-format", "jtc_config")
    assert r.exit_code == 2 and "scheduled" in _text(r)
    assert not (results_copy / "exports").exists() or not list((results_copy / "exports").iterdir())


def test_invalid_or_outside_limits_is_refused_unless_allowed(results_copy):
    summary = pd.read_csv(results_copy / "summary.csv")
    summary.loc[summary["run"] == RUN, "valid"] = False  # what a run beyond the 10 % deflection rule stores
    summary.to_csv(results_copy / "summary.csv", index=False)
    out = results_copy / "plan.yaml"
    r = invoke("export", results_copy, "--run", RUN, "--file-format", "ros2", "-o", out)
    assert r.exit_code == 3 and "not valid" in _text(r) and not out.exists()
    r = invoke("export", results_copy, "--run", RUN, "--file-format", "ros2", "-o", out, "--allow-invalid")
    assert r.exit_code == 0, _text(r)
    checks = _comments(out)["checks"]
    assert checks["valid"] is False and checks["allowed_invalid"] is True and checks["within_limits"] is True
    # outside [limits]: the Eq. (10) torque above 0.1 N m
    p = results_copy / "study.toml"
    p.write_text(p.read_text() + "\n[limits]\ntorque = 0.1\n")
    out2 = results_copy / "plan2.yaml"
    r = invoke("export", results_copy, "--run", "method-tf005.0000-nominal-paper", "-f", "ros2", "-o", out2)
    assert r.exit_code == 3 and "limits.torque" in _text(r) and not out2.exists()
    r = invoke("export", results_copy, "--run", "method-tf005.0000-nominal-paper", "--file-format", "ros2",
               "-o", out2, "--allow-invalid", "--no-effort")
    assert r.exit_code == 0, _text(r)
    checks = _comments(out2)["checks"]
    assert checks["within_limits"] is False and "limits.torque" in checks["invalid_codes"]


def test_csv_reads_with_pandas_as_it_is(results_copy):
    res = export_run(results_copy, RUN, rate=200.0, fmt="csv")
    df = pd.read_csv(res.path)
    assert list(df.columns[:3]) == ["t_s", "theta_1_rad", "theta_2_rad"]
    assert {"u_ff_1_Nm", "w_tip_2_m", "Kp_1_Nm_rad", "Kd_2_Nms_rad", "ddtheta_1_rad_s2"} <= set(df.columns)
    np.testing.assert_array_equal(df["theta_2_rad"].to_numpy(), res.reference.positions[:, 1])
    np.testing.assert_array_equal(df["u_ff_1_Nm"].to_numpy(), res.reference.effort[:, 0])
    side = json.loads(Path(f"{res.path}.meta.json").read_text())
    assert side["reference_sha256"] == read_export(res.path).sha256 and side["joint_names"] == ["joint1", "joint2"]
    assert {c["column"]: c["unit"] for c in side["columns"]}["dtheta_1_rad_s"] == "rad_s"


# ----------------------------------------------------------------------------- the record reader
@pytest.fixture(scope="module")
def lab_run(quick_results, tmp_path_factory):
    """The quick study's optimal plan exported as a bag at its 1 kHz, run on the paper's disturbed plant with
    joint friction: (study, reference, the lab's SimulationResult, the plant)."""
    d = tmp_path_factory.mktemp("lab")
    res = export_run(quick_results, RUN, rate=1000.0, fmt="rosbag2", out=d / "plan.bag")
    ref = read_export(res.path)
    study = load_study(quick_results / "study.toml").study
    model = study.arm.model()
    plant = ArmModel(model.arm.with_actuators(Actuator(viscous=VISCOUS)))
    gain = study.controller_named("paper").build(model, None, 1e-3)
    run = run_reference(ref, plant, gain, study.simulation.build(1e-3), Perturbation.paper())
    return study, ref, run, d


def _csv_record(run, n: int = 2) -> pd.DataFrame:
    cols = {"t_s": run.t}
    for name, a in (("theta_{}_rad", run.theta_meas), ("u_{}_Nm", run.u), ("w_tip_{}_m", run.tip)):
        for j in range(n):
            cols[name.format(j + 1)] = a[:, j]
    return pd.DataFrame(cols)


def test_a_bag_record_with_jitter_and_a_dropped_message_reads_onto_the_grid(lab_run, tmp_path):
    study, ref, run, d = lab_run
    bag = write_recorded_bag(tmp_path / "rec.bag", run, ref, LabNoise(jitter=0.1, drop=(777,), seed=2),
                             storage="mcap")
    rec = read_record(bag, RecordSpec(), d / "plan.bag", study.simulation.t_after)
    assert rec.dropped["position"] == [777] and rec.dropped["strain"] == []
    noise = LabNoise(jitter=0.1)
    assert 0 < rec.max_jitter <= max(noise.jitter, noise.latency / 1e-3) + 1e-6  # header jitter, strain latency
    assert rec.record.n_samples == run.t.size and rec.record.sample_period == pytest.approx(1e-3)
    keep = np.arange(run.t.size) != 777
    np.testing.assert_array_equal(rec.record.theta[keep], run.theta_meas[keep])
    np.testing.assert_array_equal(rec.record.u[keep], run.u[keep])
    np.testing.assert_array_equal(rec.record.u[777], 0.5 * (run.u[776] + run.u[778]))  # interpolated
    assert np.max(np.abs(rec.record.tip - run.tip)) <= 1e-4  # the strain gauges' noise half-width


@pytest.mark.parametrize("case, words", [
    ("topic", "no topic '/nope'"),
    ("sha", "not the given export"),
    ("dropped", "samples missing"),
])
def test_bag_record_errors(lab_run, tmp_path, case, words):
    study, ref, run, d = lab_run
    drop = tuple(range(100, 200)) if case == "dropped" else ()
    bag = write_recorded_bag(tmp_path / "rec.bag", run, ref, LabNoise(drop=drop))
    spec = RecordSpec(strain="/nope") if case == "topic" else RecordSpec()
    other = read_export(d / "plan.bag")
    reference = other if case != "sha" else replace(other, positions=other.positions * 1.0001)
    with pytest.raises(RecordError, match=words.replace("(", r"\(")):
        read_record(bag, spec, reference, study.simulation.t_after)


@pytest.mark.parametrize("case, words", [
    ("back", "not increasing"),
    ("jump", "off the controller grid"),
    ("dropped", "samples missing"),
    ("nan", "NaN"),
    ("degrees", "degrees where radians"),
    ("short", "residual window"),
    ("column", "no column 'u_2_Nm'"),
])
def test_csv_record_errors_name_the_problem_and_cli_writes_nothing(lab_run, tmp_path, case, words):
    study, ref, run, d = lab_run
    df = _csv_record(run)
    if case == "back":
        df.loc[[50, 51], "t_s"] = df.loc[[51, 50], "t_s"].to_numpy()
    elif case == "jump":
        df.loc[300:, "t_s"] += 0.45e-3
    elif case == "dropped":
        df = df.drop(index=range(1000, 1100))
    elif case == "nan":
        df.loc[42, "theta_2_rad"] = np.nan
    elif case == "degrees":
        df[["theta_1_rad", "theta_2_rad"]] *= 180.0 / math.pi
    elif case == "short":
        df = df[df["t_s"] <= 5.5]
    elif case == "column":
        df = df.drop(columns=["u_2_Nm"])
    path = tmp_path / "rec.csv"
    df.to_csv(path, index=False)
    spec = RecordSpec(reference_sha256=ref.sha256)
    with pytest.raises(RecordError, match=words):
        read_record(path, spec, d / "plan.bag", study.simulation.t_after)
    shutil.copy(ROOT / "studies" / "quick.toml", tmp_path / "quick.toml")
    r = invoke("identify", tmp_path / "quick.toml", path, "--reference", d / "plan.bag", "--reference-sha256",
               ref.sha256, "-o", tmp_path / "identified.toml")
    assert r.exit_code == 2 and words.split("'")[0] in _text(r)
    assert not (tmp_path / "identified.toml").exists()


def test_arm_from_errors_name_the_key(tmp_path):
    from flexopt.studies import StudyError

    text = (ROOT / "studies" / "quick.toml").read_text().replace('preset = "table1"', 'from = "identified.toml"')
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(StudyError) as exc:
        load_study(tmp_path / "s.toml")
    (issue,) = exc.value.issues
    assert issue.path == "arm.from" and "cannot read" in issue.message
    (tmp_path / "identified.toml").write_text('[arm]\npreset = "table1"\nmodes = 1\n')
    with pytest.raises(StudyError) as exc:
        load_study(tmp_path / "s.toml")  # quick.toml's [arm] also gives modes
    (issue,) = exc.value.issues
    assert issue.path == "arm.modes" and "both" in issue.message


# ----------------------------------------------------------------------------- the round trip
@pytest.mark.slow
def test_round_trip_on_a_simulated_lab(tmp_path):
    """Plan -> bag -> lab (disturbed plant with friction) -> recorded bag -> identify -> re-plan -> lab: the
    residual after one round trip within 1.2x of [adapt]'s on the same plant in simulation (issue 23's target),
    the scales within 2 % and the friction within 10 %."""
    from flexopt.planners.adaptive import adapt, optimal_replanner
    from flexopt.studies import SerialBackend, run_study

    text = (ROOT / "studies" / "lab.toml").read_text().replace("modes = 2", "modes = 1").replace(
        "tf = [5.0, 3.0]", "tf = 5.0")
    (tmp_path / "lab.toml").write_text(text)
    loaded = load_study(tmp_path / "lab.toml")
    study = loaded.study
    assert run_study(loaded, tmp_path / "r0", backend=SerialBackend(), parts=("runs",)).ok
    sel = "planner=optimal,tf=5"
    assert invoke("export", tmp_path / "r0", "--run", sel, "-f", "rosbag2", "-o", tmp_path / "plan0.bag",
                  "-q").exit_code == 0
    ref0 = read_export(tmp_path / "plan0.bag")
    model = study.arm.model()
    plant = ArmModel(model.arm.with_actuators(Actuator(viscous=VISCOUS)))
    Ts = 1.0 / ref0.rate
    gain = study.controller_named("paper").build(model, None, Ts)
    opts = study.simulation.build(Ts)
    pert = Perturbation.paper()
    lab0 = run_reference(ref0, plant, gain, opts, pert)
    write_recorded_bag(tmp_path / "rec0.bag", lab0, ref0, LabNoise(jitter=0.1, drop=(1234,), seed=5),
                       study.record)
    r = invoke("identify", tmp_path / "lab.toml", tmp_path / "rec0.bag", "--reference", tmp_path / "plan0.bag")
    assert r.exit_code == 0, _text(r)
    frag = (tmp_path / "identified.toml").read_text()
    ident = __import__("tomllib").loads(frag)
    est = ident["identified"]["parameters"]
    assert abs(est["m_tip_scale"]["value"] - 1.1) <= 0.02 * 1.1 and abs(est["EI_scale"]["value"] - 0.8) <= 0.02 * 0.8
    assert abs(est["viscous"]["value"] - VISCOUS) <= 0.1 * VISCOUS
    assert ident["identified"]["dropped"]["position"] == 1
    # the declared noise explains the residuals (a dropped message interpolated, the stamps' jitter removed), and
    # each scale's 95 % interval holds the truth
    assert 0.8 < ident["identified"]["reduced_chi2"] < 1.2
    for name, truth in (("m_tip_scale", 1.1), ("EI_scale", 0.8), ("viscous", VISCOUS)):
        assert abs(est[name]["value"] - truth) <= est[name]["ci95"], (name, est[name], truth)
    assert 'id="estimates"' in (tmp_path / "identified.html").read_text()
    # re-plan: the study with [arm] from = "identified.toml"
    (tmp_path / "lab2.toml").write_text(text.replace('[arm]\npreset = "table1"\nmodes = 1\n',
                                                     '[arm]\nfrom = "identified.toml"\n'))
    loaded2 = load_study(tmp_path / "lab2.toml")
    assert loaded2.study.arm.build().links[1].EI == pytest.approx(model.arm.links[1].EI * est["EI_scale"]["value"])
    assert run_study(loaded2, tmp_path / "r1", backend=SerialBackend(), parts=("runs",)).ok
    r = invoke("export", tmp_path / "r1", "--run", sel, "-f", "rosbag2_mcap", "-o", tmp_path / "plan1.bag",
               "--allow-invalid")
    assert r.exit_code == 0, _text(r)
    ref1 = read_export(tmp_path / "plan1.bag")
    assert ref1.sha256 != ref0.sha256
    after = run_reference(ref1, plant, gain, opts, pert).metrics.residual_peak * 1e3
    before = lab0.metrics.residual_peak * 1e3
    replan = optimal_replanner(study.motion.theta0, study.motion.thetaf, 5.0, m=5, method="least-squares",
                               target_ratio=1e-6, rtol=study.simulation.rtol, atol=study.simulation.atol)
    ad = adapt(plant, pert, lambda m, src: study.controller_named("paper").build(m, src, Ts), opts, replan,
               iterations=1, nominal_check=False)
    # the same plant and plan: the first run of [adapt] is the lab's first (up to the export's 1e-4 reference fit)
    assert ad.iterations[0].residual_mm == pytest.approx(before, rel=1e-2)
    assert after <= 1.2 * ad.final.residual_mm, (before, after, ad.final.residual_mm)
    assert after < 0.5 * before


def test_batch_cdr_decoding_equals_rosbags_and_falls_back_on_mixed_layouts():
    from flexopt.studies import cdr
    from flexopt.studies.exports.rosbag2 import typestore

    ts = typestore()
    T = ts.types
    rng = np.random.default_rng(0)

    def js(names, k):
        head = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1000 + k, nanosec=7 * k),
                                        frame_id="base")
        return ts.serialize_cdr(T["sensor_msgs/msg/JointState"](
            header=head, name=names, position=rng.normal(size=len(names)), velocity=rng.normal(size=len(names)),
            effort=np.zeros(0)), "sensor_msgs/msg/JointState")

    raws = [bytes(js(["a", "bb", "ccc"], k)) for k in range(50)]
    batch = cdr.joint_states(raws)
    for k, raw in enumerate(raws):
        m = ts.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
        assert batch.stamp_ns[k] == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        np.testing.assert_array_equal(batch.position[k], m.position)
        np.testing.assert_array_equal(batch.velocity[k], m.velocity)
    assert batch.names == ("a", "bb", "ccc") and np.all(np.isnan(batch.effort))  # no effort: NaN
    assert cdr.joint_states(raws[:10] + [bytes(js(["a", "bx", "ccc"], 3))]) is None  # another name: not uniform
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    arr = [bytes(ts.serialize_cdr(T["std_msgs/msg/Float64MultiArray"](layout=layout, data=rng.normal(size=2)),
                                  "std_msgs/msg/Float64MultiArray")) for _ in range(20)]
    got = cdr.float64_arrays(arr)
    for k, raw in enumerate(arr):
        np.testing.assert_array_equal(got[k], ts.deserialize_cdr(raw, "std_msgs/msg/Float64MultiArray").data)


def test_a_csv_of_the_earlier_export_still_reads(results_copy, tmp_path):
    """A csv written before the sidecar (``#`` metadata lines, columns without units) reads back the same."""
    res = export_run(results_copy, RUN, rate=100.0, fmt="json")
    ref = read_export(res.path)
    lines = [f"# {k}: {json.dumps(v)}" for k, v in ref.metadata.items()]
    names = ["t"] + [f"{c}_{j}" for c in ("position", "velocity", "acceleration", "effort") for j in ref.joint_names]
    rows = np.column_stack([ref.t, ref.positions, ref.velocities, ref.accelerations, ref.effort])
    path = tmp_path / "old.csv"
    path.write_text("\n".join(lines + [",".join(names)] + [",".join(map(repr, r)) for r in rows.tolist()]) + "\n")
    back = read_export(path)
    assert back.sha256 == ref.sha256 and back.metadata["run"] == RUN
