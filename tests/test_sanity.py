"""Sanity warnings of ``flexopt validate``: values with codes, exit code 0 for warnings, 2 for errors."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from flexopt.cli import app
from flexopt.diagnostics import (ANGLES_IN_DEGREES, EXPENSIVE_OPTIMIZER, RESIDUAL_WINDOW_SHORT, TF_BELOW_FIRST_PERIOD,
                                 WARNING_CODES)
from flexopt.model.links import table1
from flexopt.studies import load_study, parse_study
from flexopt.studies.sanity import EXPENSIVE_RECURSIONS, first_mode_period, study_warnings

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _study(thetaf="[1.5707963267948966, 1.5707963267948966]", tf=5.0, t_after=2.0, planner='kind = "quintic"'):
    return parse_study(f"""
[arm]
preset = "table1"
[motion]
theta0 = [0.0, 0.0]
thetaf = {thetaf}
tf = {tf}
[[planners]]
{planner}
[simulation]
t_after = {t_after}
""").study


def _codes(study) -> list[str]:
    return [w.code for w in study_warnings(study)]


def test_a_plain_study_has_no_warning_and_every_code_is_declared():
    assert _codes(_study()) == []
    assert {ANGLES_IN_DEGREES, EXPENSIVE_OPTIMIZER, TF_BELOW_FIRST_PERIOD, RESIDUAL_WINDOW_SHORT} <= set(WARNING_CODES)


def test_degrees_are_flagged_with_the_value_and_the_turn():
    (w,) = study_warnings(_study(thetaf="[60, 90]"))
    assert (w.code, w.key, w.warning.value, w.warning.threshold) == (ANGLES_IN_DEGREES, "motion.thetaf", 90.0,
                                                                     2 * math.pi)


@pytest.mark.parametrize("factor, warned", [(0.9, True), (1.1, False)])
def test_tf_and_window_against_the_first_mode_period(factor, warned):
    period = first_mode_period(table1())
    study = _study(tf=round(factor * period, 3), t_after=round(factor * period, 3))
    codes = _codes(study)
    assert (TF_BELOW_FIRST_PERIOD in codes) is warned and (RESIDUAL_WINDOW_SHORT in codes) is warned


def test_an_expensive_nelder_mead_plan_names_least_squares():
    (w,) = study_warnings(_study(planner='kind = "optimal"\nm = 5'))
    assert w.code == EXPENSIVE_OPTIMIZER and w.key == "planners[0].optimizer"
    assert w.warning.value > EXPENSIVE_RECURSIONS and "least-squares" in w.warning.text
    assert _codes(_study(planner='kind = "optimal"\nm = 5\noptimizer = "least-squares"')) == []


def test_the_paper_study_passes_without_warnings():
    assert _codes(load_study(ROOT / "studies" / "paper.toml").study) == []


def test_validate_exits_0_on_warnings_and_2_on_errors(tmp_path):
    ok = tmp_path / "deg.toml"
    ok.write_text('[arm]\npreset = "table1"\n[motion]\ntheta0 = [0.0, 0.0]\nthetaf = [60, 90]\ntf = 5.0\n'
                  '[[planners]]\nkind = "quintic"\n')
    res = runner.invoke(app, ["validate", str(ok)])
    assert res.exit_code == 0, res.output
    assert "[angles_in_degrees]" in res.output
    bad = tmp_path / "bad.toml"
    bad.write_text(ok.read_text().replace("tf = 5.0", "tf = -1.0"))
    assert runner.invoke(app, ["validate", str(bad)]).exit_code == 2
