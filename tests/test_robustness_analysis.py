"""Robustness of a plan: bands and widths, the analytic shaper widths through the same machinery, perturbations,
seeded draws, failures counted, the closed loop on perturbed plants, the [robustness] study part end to end."""

from __future__ import annotations

import json
import math
import numpy as np
import pandas as pd
import pytest

from flexopt.diagnostics import OptionError
from flexopt.model.links import table1
from flexopt.numerics.bands import sampled_band, tolerance_band
from flexopt.simulation import Perturbation
from flexopt.simulation.closed_loop import RunSummary, SimulationStats
from flexopt.simulation.metrics import compute_metrics
from flexopt.simulation.robustness import (Distribution, MonteCarloResult, PlantRuns, SensitivityCurve, draw_plants,
                                           plant_parameter, sensitivity_grid)
from flexopt.trajectories.shaping import design_shaper, insensitivity_band
from conftest import study_toml

pytestmark = pytest.mark.numerics


# ----------------------------------------------------------------------------- bands
def test_sampled_band_rules():
    x = np.linspace(0.6, 1.4, 41)
    y = 10 * np.abs(x - 1.0)  # linear: the band of y <= 1 is exactly [0.9, 1.1]
    b = sampled_band(x, y, 1.0, 1.0)
    assert (b.low, b.high) == pytest.approx((0.9, 1.1), abs=1e-9) and b.width == pytest.approx(0.2)  # 1e-9 slack
    assert not (b.low_clipped or b.high_clipped)
    assert sampled_band(x, y, 10.0, 1.0).as_tuple() == (0.6, 1.4)  # never leaves: clipped at the range
    assert sampled_band(x, y, 10.0, 1.0).low_clipped
    bad = y.copy()
    bad[np.argmin(np.abs(x - 1.06))] = np.inf  # a failed run ends the band at the last good sample
    assert sampled_band(x, bad, 1.0, 1.0).high == pytest.approx(1.04)
    off = sampled_band(x, y + 2.0, 1.0, 1.0)  # the nominal itself out of tolerance
    assert off.empty and off.width == 0.0
    # the continuous and the sampled forms are one definition: a linear curve gives the same edges
    cont = tolerance_band(lambda v: 10 * abs(v - 1.0), 1.0, 1.0, x[x < 1][::-1], x[x > 1])
    assert cont.as_tuple() == pytest.approx(b.as_tuple(), abs=1e-12)
    with pytest.raises(ValueError, match="outside"):
        sampled_band(x, y, 1.0, 2.0)


# ----------------------------------------------------------------------------- analytic widths, same machinery
def _linear_mode_run(shaper, ratio: np.ndarray, omega: float, periods_after: float = 2.0,
                     per_half_period: int = 400) -> list[RunSummary]:
    """Base-excited undamped mode e'' = -w^2 e, e = x - u, under the shaped unit step u = sum A_i H(t - t_i),
    time-stepped exactly on a grid holding every impulse; RunSummary of each ratio (residual: peak |e| after
    the last impulse, over ``periods_after`` design periods: what the arm's metrics measure)."""
    T = 2 * np.pi / omega
    dt = T / 2 / per_half_period
    steps = int(round((shaper.duration + periods_after * T) / dt))
    k_imp = np.rint(shaper.times / dt).astype(int)
    assert np.allclose(k_imp * dt, shaper.times, atol=1e-12)
    w = ratio * omega
    c, s = np.cos(w * dt), np.sin(w * dt)
    e, v, u = np.zeros(ratio.size), np.zeros(ratio.size), 0.0
    t = dt * np.arange(steps + 1)
    E, U = np.zeros((steps + 1, ratio.size)), np.zeros(steps + 1)
    for k in range(steps + 1):
        for a, ki in zip(shaper.amplitudes, k_imp):
            if ki == k:
                u += a
                e = e - a  # x is continuous, u jumps: the deflection jumps by -A_i
        E[k], U[k] = e, u
        e, v = e * c + v / w * s, -e * w * s + v * c
    out = []
    for j in range(ratio.size):
        m = compute_metrics(t, U[:, None], np.zeros((t.size, 1)), E[:, j:j + 1], np.zeros((t.size, 1)), [1.0],
                            [1e6], tf=shaper.duration, t_after=periods_after * T)
        out.append(RunSummary("success", "", None, float(t[-1]), m, SimulationStats(t.size, 0, 0, 0, 0.0)))
    return out


def test_shaper_widths_through_the_sensitivity_machinery():
    """On a single linear undamped mode, the simulated percentage residual vibration (shaped step / unshaped
    step on the same mode) gives the 5 % insensitivity widths 0.064 (ZV), 0.287 (ZVD), 0.40 (EI) through
    RunSummary -> PlantRuns -> SensitivityCurve -> sampled_band, as the closed-form shaper sensitivity does."""
    from flexopt.trajectories.shaping import Shaper

    omega = 2 * np.pi
    ratio = sensitivity_grid((0.6, 1.4), 321, 1.0)
    unshaped = Shaper([1.0], [0.0], name="step", omega=omega)
    reference = PlantRuns.from_summaries(_linear_mode_run(unshaped, ratio, omega))
    assert np.allclose(reference.residual(), 1.0, atol=1e-4)  # a unit step leaves a unit oscillation
    quoted = {"zv": (0.064, 3), "zvd": (0.287, 3), "ei": (0.40, 2)}
    for kind, (value, digits) in quoted.items():
        sh = design_shaper(kind, omega)
        runs = PlantRuns.from_summaries(_linear_mode_run(sh, ratio, omega))
        curve = SensitivityCurve(runs, reference, tolerance_pct=5.0, parameter="frequency ratio", values=ratio,
                                 nominal=1.0)
        np.testing.assert_allclose(curve.percent() / 100, sh.residual_vibration(ratio), atol=2e-4)
        band = curve.band()
        assert round(band.width, digits) == value, (kind, band)
        lo, hi = insensitivity_band(sh, 0.05)
        assert band.as_tuple() == pytest.approx((lo, hi), abs=1e-3), kind
        assert curve.summary()["width_pct"] == pytest.approx(band.width)


# ----------------------------------------------------------------------------- perturbations
def test_perturbation_extensions_keep_the_paper_preset():
    arm = table1(1)
    paper = Perturbation.paper()
    assert [l.m_tip for l in paper.apply(arm).links] == [l.m_tip for l in arm.perturbed(1.10, 0.80).links]
    assert [l.EI for l in paper.apply(arm).links] == [l.EI for l in arm.perturbed(1.10, 0.80).links]
    p = Perturbation(m_tip_scale=(1.0, 1.2), J_tip_scale=2.0, payload_scale=0.5, payload_mass=0.1,
                     payload_inertia=1e-5, EI_scale=(0.9, 1.0))
    a = p.apply(arm)
    (l1, l2), (o1, o2) = a.links, arm.links
    assert (l1.m_tip, l1.J_tip, l1.EI) == (o1.m_tip, 2 * o1.J_tip, 0.9 * o1.EI)
    assert l2.m_tip == pytest.approx(o2.m_tip * 1.2 * 0.5 + 0.1) and l2.J_tip == pytest.approx(o2.J_tip + 1e-5)
    assert Perturbation.from_dict(json.loads(json.dumps(p.as_dict()))) == p
    assert not Perturbation().changes_parameters and Perturbation(payload_mass=0.01).changes_parameters
    assert not Perturbation(m_tip_scale=(1.0, 1.0)).changes_parameters
    for bad in ({"m_tip_scale": (1.0, -1.0)}, {"payload_mass": -0.1}, {"J_tip_scale": 0.0}):
        with pytest.raises(OptionError):
            Perturbation(**bad)
    with pytest.raises(OptionError, match="3 entries, the arm has 2 links"):
        Perturbation(EI_scale=(1.0, 1.0, 1.0)).apply(arm)
    with pytest.raises(OptionError, match="no field"):
        Perturbation.from_dict({"EI_scal": 1.0})


def test_payload_lowers_the_plant_frequencies(model):
    """A heavier payload (or a softer link) lowers every locked frequency of the perturbed plant (invariants)."""
    th = [0.0, 0.5]
    w0 = model.locked_frequencies(th)
    for p in (Perturbation(payload_mass=0.2), Perturbation(payload_scale=1.3), Perturbation(EI_scale=(1.0, 0.8))):
        assert np.all(p.plant(model).locked_frequencies(th) < w0), p
    assert np.all(Perturbation(payload_scale=0.5).plant(model).locked_frequencies(th)[:1] > w0[:1])


# ----------------------------------------------------------------------------- parameters, draws
def test_plant_parameters():
    arm = table1(2)
    p = plant_parameter("m_tip_scale[2]", arm, sensitivity=True)
    q = p.apply(Perturbation(), 1.3, arm)
    assert q.m_tip_scale == (1.0, 1.3) and p.nominal(q, arm) == 1.3 and p.name == "m_tip_scale[2]"
    d = plant_parameter("dq0_first_mode", arm).apply(Perturbation(), [1e-3, 2e-3], arm)
    assert d.dq0 == (1e-3, 0.0, 2e-3, 0.0)  # the first mode of each link (2 modes per link)
    assert plant_parameter("plant_damping", arm).nominal(Perturbation(), arm.with_damping(0.01)) == 0.01
    with pytest.raises(OptionError, match="did you mean 'EI_scale'"):
        plant_parameter("EI_scal")
    with pytest.raises(OptionError, match="the arm has 2 links"):
        plant_parameter("EI_scale[3]", arm)
    with pytest.raises(OptionError, match="not a sensitivity parameter"):
        plant_parameter("dtheta0", arm, sensitivity=True)
    with pytest.raises(OptionError, match="outside its domain"):
        plant_parameter("EI_scale").apply(Perturbation(), -0.1, arm)
    g = sensitivity_grid((0.0, 0.05), 4, 0.02)
    assert 0.02 in g and g.size == 5 and np.all(np.diff(g) > 0)


def test_draws_are_seeded_stable_and_independent():
    arm = table1(1)
    dists = {"EI_scale": Distribution("uniform", 0.8, 1.2), "m_tip_scale[2]": Distribution("normal", mean=1.0, std=2.0),
             "dtheta0": Distribution("uniform", -0.01, 0.01), "noise": 1.6e-5}
    plants, draws = draw_plants(dists, 50, 7, arm)
    again, _ = draw_plants(dists, 50, 7, arm)
    assert plants == again
    first, _ = draw_plants(dists, 20, 7, arm)
    assert first == plants[:20]  # a larger N keeps the first plants
    alone, _ = draw_plants({"EI_scale": dists["EI_scale"]}, 50, 7, arm)
    assert [p.EI_scale for p in alone] == [p.EI_scale for p in plants]  # one stream per parameter
    assert draws["m_tip_scale[2]"].min() > 0  # the normal is truncated to the domain (> 0)
    assert draws["EI_scale"].between(0.8, 1.2).all() and {"dtheta0[1]", "dtheta0[2]", "seed"} <= set(draws)
    assert draws["seed"].nunique() == 50 and all(p.noise_theta == 1.6e-5 for p in plants)
    assert draw_plants(dists, 50, 8, arm)[0] != plants
    with pytest.raises(OptionError, match="leaves the domain"):
        draw_plants({"plant_damping": Distribution("uniform", -0.1, 0.1)}, 3, 0, arm)


def _rows(values, failed=()):
    return [{"status": "blow_up" if i in failed else "success", "residual_peak_m": v, "residual_rms_m": v / 2}
            for i, v in enumerate(values)]


def test_failed_plants_are_counted_not_dropped():
    v = np.arange(1.0, 11.0) * 1e-3
    res = MonteCarloResult(PlantRuns.from_rows(_rows(v, failed={3, 7})), PlantRuns.from_rows(_rows(10 * v)),
                           tolerance_m=5e-3, draws=pd.DataFrame({"plant": range(10)}))
    s = res.summary()
    assert (s["n_plants"], s["n_failed"]) == (10, 2) and res.outcomes == {"success": 8, "blow_up": 2}
    assert s["median_mm"] == pytest.approx(6.0)  # 8 finite values + 2 at +inf: the 5th of 10 sorted
    assert math.isinf(s["p90_mm"]) and math.isinf(s["max_mm"])
    assert s["fraction_above_abs"] == pytest.approx(0.6)  # 6, 7, 9, 10 mm and the two failed plants
    assert s["median_pct"] == pytest.approx(10.0) and math.isinf(s["max_pct"])
    frame = res.to_frame()
    assert len(frame) == 10 and (frame["status"] == "blow_up").sum() == 2


# ----------------------------------------------------------------------------- the closed loop on perturbed plants
@pytest.fixture(scope="module")
def loops():
    from flexopt.control import ConstantGain, backward_recursion
    from flexopt.model.dynamics import ArmModel
    from flexopt.simulation import ClosedLoop, SimulationOptions, rigid_desired
    from flexopt.trajectories import quintic

    m = ArmModel(table1(1))
    tr = quintic([0.0, 0.0], [1.0, 1.0], 2.0)
    opts = SimulationOptions(sample_period=0.002, t_after=0.5)
    return m, ClosedLoop(backward_recursion(m, tr), ConstantGain.paper(), opts), \
        ClosedLoop(rigid_desired(m, tr), ConstantGain.paper(), opts)


def test_sensitivity_curve_on_the_closed_loop(loops):
    from flexopt.simulation import sensitivity_curve

    m, method, rigid = loops
    direct = method.summary(m, Perturbation())
    tol = 1.5 * direct.metrics.residual_peak
    curve = sensitivity_curve(method, m, "plant_damping", reference=rigid, points=3, tolerance_m=tol,
                              labels={"planner": "method"})
    ref_curve = sensitivity_curve(rigid, m, "plant_damping", reference=rigid, points=3)
    np.testing.assert_allclose(ref_curve.percent(), 100.0)  # the reference is 100 % of itself
    assert curve.at_nominal()[0] == pytest.approx(direct.metrics.residual_peak, rel=1e-12)
    np.testing.assert_allclose(curve.percent(), 100 * curve.residual() / ref_curve.residual())
    for c in (curve, ref_curve):  # damping takes the vibration out: the residual falls as zeta grows
        assert np.all(np.diff(c.residual()) < 0), c.residual()
    frame = curve.to_frame()
    assert list(frame["planner"].unique()) == ["method"] and frame["value"].tolist() == [0.0, 0.025, 0.05]
    s = curve.summary()  # within tolerance at zeta = 0 and falling: the band is the whole range, clipped
    assert (s["band_abs_low"], s["band_abs_high"], s["width_abs"], s["clipped_abs"]) == (0.0, 0.05, 0.05, True)


# ----------------------------------------------------------------------------- the study part
_ROBUST_BASE = dict(name="robust", motion={"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0], "tf": 2.0},
                    planners=[{"kind": "quintic"}, {"kind": "shaped", "shaper": "ei", "v_tol": 0.1, "tf": 3.0}],
                    simulation={"sample_period": 0.002, "t_after": 0.5})


def _robust_study(n: int) -> str:
    """The robustness study: its plans, a sensitivity curve, a map and a Monte Carlo of ``n`` plants."""
    return study_toml(**_ROBUST_BASE, robustness={
        "planners": ["quintic"], "chunk_size": 4,
        "sensitivity": {"parameters": ["EI_scale", "payload_scale"], "points": 3, "tolerance_mm": 5.0},
        "map": {"points": 3},
        "monte_carlo": {"n": n, "seed": 3, "tolerance_mm": 5.0, "distributions": {
            "EI_scale": {"dist": "uniform", "low": 0.8, "high": 1.2},
            "m_tip_scale[2]": {"dist": "normal", "mean": 1.0, "std": 0.1},
            "dtheta0": {"dist": "uniform", "low": -0.01, "high": 0.01}}}})


@pytest.fixture(scope="module")
def robust_run(tmp_path_factory):
    """`flexopt run` of a study with [robustness]: the runs, then the robustness part, then the report."""
    from typer.testing import CliRunner

    from flexopt.cli import app

    d = tmp_path_factory.mktemp("robust")
    study = d / "robust.toml"
    study.write_text(_robust_study(6))
    out = d / "results"
    r = CliRunner().invoke(app, ["run", str(study), "--out", str(out), "-j", "1", "--format", "html", "--quiet"])
    assert r.exit_code == 0, r.output
    return study, out


def test_robustness_part_writes_its_tables_and_report(robust_run):
    from flexopt.studies import load_results

    study, out = robust_run
    res = load_results(out)
    assert not res.summary.empty and (out / "timeseries.parquet").exists()
    assert set(res.robustness["planner"]) == {"quintic", "reference"}  # the implicit rigid reference
    assert set(res.sensitivity["parameter"]) == {"EI_scale", "payload_scale"}
    assert len(res.sensitivity) == 2 * 2 * 3 and len(res.sensitivity_map) == 2 * 9 and len(res.monte_carlo) == 2 * 6
    mc = res.monte_carlo
    draws = [g[["EI_scale", "m_tip_scale[2]", "dtheta0[1]", "seed"]].to_numpy() for _, g in mc.groupby("planner")]
    np.testing.assert_array_equal(draws[0], draws[1])  # the same plants for every planner
    q = mc[mc["planner"] == "quintic"]
    np.testing.assert_allclose(q["pct_peak"], 100 * q["residual_peak_m"] / q["reference_peak_m"])
    nominal = res.summary.query("planner == 'quintic'")["residual_peak_m"].item()
    curve = res.sensitivity.query("planner == 'quintic' and parameter == 'EI_scale' and value == 1.0")
    assert curve["residual_peak_m"].item() == pytest.approx(nominal, rel=1e-9)  # the runs part's nominal run
    row = res.robustness.query("planner == 'quintic' and analysis == 'monte_carlo'").iloc[0]
    assert row["n_plants"] == 6 and row["median_mm"] <= row["p90_mm"] <= row["max_mm"]
    html = (out / "index.html").read_text()
    for key in ("Insensitivity widths", "Monte Carlo over uncertain plants", 'id="sensitivity-EI_scale"',
                'id="map-tf2"', 'id="monte-carlo-tf2"'):
        assert key in html, key
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["counts"]["robustness"]["computed"] == 2 * (2 + 3 + 2) and meta["failures"] == []


def test_robustness_resumes_grows_and_runs_on_processes(robust_run, tmp_path):
    """A re-run reuses every point; a larger N computes only the new chunks; a process backend gives the same
    tables as the serial run."""
    import shutil

    from flexopt.studies import ProcessBackend, SerialBackend, load_study, run_study

    study, out = robust_run
    d = tmp_path / "r"
    shutil.copytree(out, d)
    again = run_study(load_study(study), d, backend=SerialBackend(), parts=("robustness",))
    assert again.counts["robustness"] == {"computed": 0, "reused": 14, "total": 14}
    bigger = tmp_path / "bigger.toml"
    bigger.write_text(_robust_study(10))
    grown = run_study(load_study(bigger), d, backend=SerialBackend(), parts=("robustness",))
    # MC chunks of 4: [0:4] reused, [4:6] -> [4:8] and [8:10] new, for both plans
    assert grown.counts["robustness"]["computed"] == 2 * 2 and grown.counts["robustness"]["reused"] == 12
    par = tmp_path / "par"
    with ProcessBackend(2) as pb:
        run_study(load_study(study), par, backend=pb, parts=("robustness",))
    for name in ("sensitivity.csv", "sensitivity_map.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(par / name), pd.read_csv(out / name))
    pd.testing.assert_frame_equal(pd.read_parquet(par / "monte_carlo.parquet"),
                                  pd.read_parquet(out / "monte_carlo.parquet"))


# ----------------------------------------------------------------------------- the schema
_BASE = study_toml(**_ROBUST_BASE)


@pytest.mark.parametrize("section, path, message", [
    ("[robustness.sensitivity]\nparameters = ['EI_scal']", "robustness.sensitivity.parameters[0]",
     "did you mean 'EI_scale'"),
    ("[robustness.sensitivity]\nparameters = ['m_tip_scale[3]']", "robustness.sensitivity.parameters[0]",
     "the arm has 2 links"),
    ("[robustness.sensitivity]\nparameters = ['payload_mass']", "robustness.sensitivity.ranges.payload_mass",
     "no default range"),
    ("[robustness.sensitivity]\nrange = [1.1, 1.4]", "robustness.sensitivity.range", "contain the nominal"),
    ("[robustness.sensitivity]\nranges = { payload_mass = [0.0, 0.1] }", "robustness.sensitivity.ranges.payload_mass",
     "no parameter of this name"),
    ("planners = ['quintc']\n[robustness.map]", "robustness.planners[0]", "did you mean 'quintic'"),
    ("tf = 4.0\n[robustness.map]", "robustness.tf", "no selected planner runs at this t_f"),
    ("[robustness.map]\ny = 'EI_scale'", "robustness.map.y", "two different parameters"),
    ("[robustness.monte_carlo]\n[robustness.monte_carlo.distributions]\nEI_scale = { dist = 'uniform', low = 0.8, "
     "hgh = 1.2 }", "robustness.monte_carlo.distributions.EI_scale.hgh", "did you mean 'high'"),
    ("[robustness.monte_carlo]\n[robustness.monte_carlo.distributions]\nEI_scale = { dist = 'normal', mean = 1.0 }",
     "robustness.monte_carlo.distributions.EI_scale.std", "needs 'std'"),
    ("[robustness.monte_carlo]\n[robustness.monte_carlo.distributions]\nplant_damping = { dist = 'uniform', "
     "low = -0.1, high = 0.1 }", "robustness.monte_carlo.distributions.plant_damping.low", "leaves the domain"),
    ("[robustness.monte_carlo]\n[robustness.monte_carlo.distributions]\nEI_scael = 1.0",
     "robustness.monte_carlo.distributions.EI_scael", "did you mean 'EI_scale'"),
    ("chunk_size = 4", "robustness", "needs at least one of"),
    ("controllers = { quintc = 'paper' }\n[robustness.map]", "robustness.controllers.quintc", "did you mean 'quintic'"),
    ("controllers = { quintic = 'papr' }\n[robustness.map]", "robustness.controllers.quintic", "no controller"),
    ("[robustness.sensitivty]", "robustness.sensitivty", "did you mean 'sensitivity'"),
])
def test_robustness_schema_errors(section, path, message):
    from flexopt.studies import StudyError, parse_study

    with pytest.raises(StudyError) as e:
        parse_study(_BASE + "[robustness]\n" + section + "\n", "bad.toml")
    issues = e.value.issues
    assert any(i.path == path and message in i.message for i in issues), [(i.path, i.message) for i in issues]


def test_shaped_planner_takes_the_ei_shaper_and_its_v_tol(model):
    from flexopt.studies import StudyError, parse_study
    from flexopt.studies.planners import PlanProblem, ShapedPlanner

    prob = PlanProblem(model, np.zeros(2), np.ones(2), 3.0, 1e-8, 1e-10)
    a = ShapedPlanner(kind="shaped", shaper="ei").plan(prob)
    b = ShapedPlanner(kind="shaped", shaper="ei", v_tol=0.2).plan(prob)
    assert a.shaper == b.shaper == "EI" and a.shaper_duration == pytest.approx(b.shaper_duration)
    assert np.max(np.abs(a.trajectory(np.linspace(0, 3, 50)) - b.trajectory(np.linspace(0, 3, 50)))) > 1e-4
    with pytest.raises(StudyError, match="v_tol is the EI shaper's option"):
        parse_study(_BASE.replace('shaper = "ei"', 'shaper = "zvd"'), "bad.toml")


def test_legacy_timeseries_csv_still_loads(results_copy):
    from flexopt.studies import load_results

    new = load_results(results_copy).timeseries
    new.to_csv(results_copy / "timeseries.csv", index=False)
    (results_copy / "timeseries.parquet").unlink()
    old = load_results(results_copy).timeseries
    pd.testing.assert_frame_equal(old, new, check_dtype=False)


def test_robustness_command_needs_the_section(tmp_path, write_study):
    from typer.testing import CliRunner

    from flexopt.cli import app

    study = write_study(tmp_path, "plain.toml", **_ROBUST_BASE)
    r = CliRunner().invoke(app, ["robustness", str(study), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and not (tmp_path / "o").exists()
