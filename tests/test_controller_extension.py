"""A controller kind registered from this file alone (issue 21): one class, one registration, one gain form.

The toy ``ramp`` controller's gains grow linearly from ``start`` x to ``end`` x the paper's over the motion,
a gain class the rest of flexopt has never seen.  It must be validated by the schema (its own keys and their
errors), run by the study runner (the runs and the robustness part) and exported -- nothing else touched.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
import pandas as pd
import pytest
from pydantic import Field

from conftest import study_toml
from flexopt.control import ConstantGain, GainAt, GainSamples
from flexopt.studies import (ControllerSpec, SerialBackend, StudyError, controller_kinds, export_run, parse_study,
                             read_export, register_controller, register_gain_form, run_study)


@dataclass(frozen=True, eq=False)
class RampGain:
    """K(t) = s(t) K_paper, s going linearly from ``start`` at ``t0`` to ``end`` at ``t1`` (held outside)."""

    Kp: np.ndarray
    Kd: np.ndarray
    t0: float
    t1: float
    start: float
    end: float

    @property
    def n(self) -> int:
        return int(self.Kp.size)

    def scale(self, t):
        return np.interp(np.asarray(t, float), [self.t0, self.t1], [self.start, self.end])

    def at(self, t: float) -> GainAt:
        s = float(self.scale(t))
        return GainAt(s * self.Kp, s * self.Kd)

    def sample(self, t_grid) -> GainSamples:
        t = np.atleast_1d(np.asarray(t_grid, float)).ravel()
        s = self.scale(t)[:, None]
        return GainSamples(t, s * self.Kp[None, :], s * self.Kd[None, :])


register_gain_form("ramp", RampGain,
                   to_data=lambda g: {"Kp": g.Kp.tolist(), "Kd": g.Kd.tolist(), "t0": g.t0, "t1": g.t1,
                                      "start": g.start, "end": g.end},
                   from_data=lambda d: RampGain(np.asarray(d["Kp"], float), np.asarray(d["Kd"], float), d["t0"],
                                                d["t1"], d["start"], d["end"]))


@register_controller
class RampController(ControllerSpec):
    """Toy controller (tests): the paper's constant gains scaled from ``start`` to ``end`` over the motion."""

    kind: Literal["ramp"]
    start: Annotated[float, Field(gt=0, le=2)] = 0.5
    end: Annotated[float, Field(gt=0, le=2)] = 1.0

    def build(self, model, source, sample_period):
        paper = ConstantGain.paper()
        return RampGain(paper.Kp, paper.Kd, float(source.t0), float(source.tf), self.start, self.end)


STUDY = study_toml(
    name="ramp", motion={"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0], "tf": 4.0},
    planners=[{"kind": "quintic"}, {"kind": "rigid"}],
    controllers=[{"name": "paper"}, {"name": "ramp", "kind": "ramp", "start": 0.6, "end": 1.2}],
    simulation={"sample_period": 0.002, "t_after": 0.4},
    robustness={"controller": "ramp", "chunk_size": 2,
                "sensitivity": {"parameters": ["m_tip_scale"], "range": [0.8, 1.2], "points": 3}})


def test_the_toy_kind_is_registered_and_validated_by_its_own_spec():
    assert "ramp" in controller_kinds()
    c = parse_study(STUDY, "ramp.toml").study.controller_named("ramp")
    assert isinstance(c, RampController) and (c.start, c.end) == (0.6, 1.2) and c.physics()["kind"] == "ramp"
    with pytest.raises(StudyError) as e:
        parse_study(STUDY.replace("end = 1.2", "ned = 1.2"), "ramp.toml")
    assert e.value.issues[0].path == "controllers[1].ned" and "did you mean 'end'" in e.value.summary
    with pytest.raises(StudyError) as e:
        parse_study(STUDY.replace("end = 1.2", "end = 9.0"), "ramp.toml")
    assert e.value.issues[0].path == "controllers[1].end"
    with pytest.raises(StudyError) as e:
        parse_study(STUDY.replace('kind = "ramp"', 'kind = "rampp"'), "ramp.toml")
    assert e.value.issues[0].path == "controllers[1].kind" and "did you mean 'ramp'" in e.value.summary


def test_the_toy_controller_runs_through_a_study_its_robustness_and_the_export(tmp_path):
    out = tmp_path / "ramp"
    run = run_study(parse_study(STUDY, "ramp.toml"), out, backend=SerialBackend(), parts=("runs", "robustness"))
    assert run.ok, run.failures
    summary = pd.read_csv(out / "summary.csv")
    ramp = summary[summary["controller"] == "ramp"]
    assert len(ramp) == 2 and set(ramp["controller_kind"]) == {"ramp"} and set(ramp["status"]) == {"success"}
    paper = summary[summary["controller"] == "paper"].set_index("planner")
    # other gains, another closed loop: the residuals differ from the paper's constant gains
    for _, row in ramp.iterrows():
        assert row["residual_peak_m"] != pytest.approx(paper.at[row["planner"], "residual_peak_m"], rel=1e-6)
    ts = pd.read_parquet(out / "timeseries.parquet")
    kp = ts[(ts["controller"] == "ramp") & (ts["variable"] == "Kp") & (ts["index"] == 1)
            & (ts["planner"] == "quintic")].sort_values("t")
    paper_kp = ConstantGain.paper().Kp[0]
    assert kp["value"].iloc[0] == pytest.approx(0.6 * paper_kp)
    assert kp["value"].iloc[-1] == pytest.approx(1.2 * paper_kp)

    rb = pd.read_csv(out / "robustness.csv")
    assert set(rb["controller"]) == {"ramp"} and set(rb["planner"]) == {"quintic", "rigid"}
    sens = pd.read_csv(out / "sensitivity.csv")
    assert set(sens["planner"]) == {"quintic", "rigid"} and sens["value"].nunique() >= 3
    assert sens["residual_peak_m"].notna().all()

    res = export_run(out, "quintic-tf004.0000-nominal-ramp", rate=500.0, fmt="json")
    ref = read_export(res.path)
    gain = RampGain(ConstantGain.paper().Kp, ConstantGain.paper().Kd, 0.0, 4.0, 0.6, 1.2)
    np.testing.assert_allclose(ref.Kp, gain.sample(ref.t).Kp, rtol=1e-12)
    np.testing.assert_allclose(ref.Kd, gain.sample(ref.t).Kd, rtol=1e-12)
