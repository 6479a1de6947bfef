"""Your own arm: the generated study-file reference, ``flexopt init``, per-key preset overrides, ``flexopt arm STUDY``
and a custom-arm study written from the reference alone, run end to end."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from flexopt.cli import app
from flexopt.model.links import LINK_KEYS, table1
from flexopt.studies import StudyError, load_study, parse_study
from flexopt.studies.reference import study_keys, study_reference
from flexopt.studies.schema import Study

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()

MOTION = """
[motion]
theta0 = [0.0, 0.0]
thetaf = [1.0, 1.0]
tf = 5.0
[[planners]]
kind = "quintic"
"""


def test_the_reference_lists_every_section_and_every_link_key_with_its_unit():
    keys = study_keys()
    sections = {k.section for k in keys}
    for name in Study.model_fields:
        if name not in ("name", "description", "controller", "planners", "controllers"):
            assert any(f"[{name}" in s for s in sections), name
    from flexopt.studies.controllers import controller_kinds
    from flexopt.studies.planners import planner_kinds

    for kind in planner_kinds():
        assert f'[[planners]] kind = "{kind}"' in sections, kind
    for kind in controller_kinds():
        assert f'[[controllers]] kind = "{kind}"' in sections, kind
    links = {k.key: k for k in keys if k.section == "[[arm.links]]"}
    assert set(links) == set(LINK_KEYS)
    assert all(k.unit and k.description for k in links.values())
    motion = {k.key: k for k in keys if k.section == "[motion]"}
    assert motion["theta0"].unit == "rad" and motion["tf"].unit == "s"
    text = runner.invoke(app, ["schema"]).output
    assert text == study_reference()
    assert "| `t_after` | number | s | 2 | >= 0 |" in text


def test_a_preset_link_key_is_overridden_and_nothing_else():
    arm = parse_study('[arm]\npreset = "table1"\nlinks.2.m_tip = 0.8\n' + MOTION).study.arm.build()
    ref = table1()
    assert arm.links[1].m_tip == 0.8
    assert arm.links[0] == ref.links[0]
    assert [getattr(arm.links[1], k) for k in LINK_KEYS if k != "m_tip"] == [
        getattr(ref.links[1], k) for k in LINK_KEYS if k != "m_tip"]
    same = parse_study('[arm]\npreset = "table1"\n[arm.links.2]\nm_tip = 0.8\n' + MOTION).study.arm.build()
    assert same == arm


@pytest.mark.parametrize("arm, expected", [
    ('preset = "table1"\nlinks.2.m_tipp = 0.8', "did you mean 'm_tip'"),
    ('preset = "table1"\nlinks.3.m_tip = 0.8', "has links 1 to 2"),
    ('preset = "table1"\nlinks.2.EI = -1.0', "EI"),
    ("links.2.m_tip = 0.8", "give arm.preset too"),
])
def test_bad_overrides_name_the_key(arm, expected):
    with pytest.raises(StudyError) as info:
        parse_study(f"[arm]\n{arm}\n" + MOTION, "x.toml")
    assert expected in str(info.value) + " ".join(info.value.detail_lines())


def test_init_writes_a_commented_study_that_loads(tmp_path):
    out = tmp_path / "my_study.toml"
    res = runner.invoke(app, ["init", "--arm", "table1", "--out", str(out)])
    assert res.exit_code == 0, res.output
    text = out.read_text()
    assert "# kg: Tip-load mass" in text
    study = load_study(out).study
    assert study.arm.build().links == tuple(
        type(link)(**{k: getattr(link, k) for k in LINK_KEYS}) for link in table1().links)
    again = runner.invoke(app, ["init", "--arm", "table1", "--out", str(out)])
    assert again.exit_code == 2 and "exists already" in again.output
    bad = runner.invoke(app, ["init", "--arm", "tabel1", "--out", str(tmp_path / "x.toml")])
    assert bad.exit_code == 2 and not (tmp_path / "x.toml").exists()


def test_arm_prints_a_study_arm_and_still_a_preset():
    res = runner.invoke(app, ["arm", str(ROOT / "studies" / "custom_arm.toml"), "--json"])
    assert res.exit_code == 0, res.output
    import json

    data = json.loads(res.output)
    with open(ROOT / "studies" / "custom_arm.toml", "rb") as fh:
        links = tomllib.load(fh)["arm"]["links"]
    assert [l["EI"] for l in data["links"]] == [l["EI"] for l in links]
    assert data["modes"] == [1, 1]
    assert runner.invoke(app, ["arm", "table1"]).exit_code == 0
    assert runner.invoke(app, ["arm", "tabel1"]).exit_code == 2


def test_a_custom_arm_study_written_from_the_reference_runs(tmp_path):
    """Only what the generated reference says: the [[arm.links]] keys, their units (SI) and which are required."""
    from flexopt.studies import run_study
    from flexopt.studies.backend import SerialBackend

    keys = [k for k in study_keys() if k.section == "[[arm.links]]"]
    # a lighter Table-1 arm, its numbers given in the units the reference names
    base = table1().links
    entries = []
    for i, link in enumerate(base):
        lines = ["[[arm.links]]"]
        for k in keys:
            value = getattr(link, k.key) * (0.8 if k.key in ("rho", "m_tip") else 1.0)
            lines.append(f"{k.key} = {value!r}   # {k.unit}")
        entries.append("\n".join(lines))
    text = "\n".join([
        'name = "from_reference"', "[arm]", "modes = 1", *entries,
        "[motion]", "theta0 = [0.0, 0.0]", "thetaf = [1.2, 0.8]", "tf = 5.0",
        '[[planners]]\nname = "method"\nkind = "quintic"', '[[planners]]\nkind = "rigid"',
        "[simulation]", "sample_period = 0.001", "t_after = 1.0",
    ]) + "\n"
    path = tmp_path / "from_reference.toml"
    path.write_text(text)
    study = load_study(path)
    assert study.study.arm.build().links[1].m_tip == pytest.approx(0.8 * base[1].m_tip)
    run_study(study, tmp_path / "out", backend=SerialBackend(), parts=("runs",))
    summary = pd.read_csv(tmp_path / "out" / "summary.csv").set_index("planner")
    assert set(summary["status"]) == {"success"}
    # the method leaves less residual vibration than the rigid computed torque on its own model
    assert summary.loc["method", "residual_peak_m"] < summary.loc["rigid", "residual_peak_m"]


def test_the_shipped_studies_are_in_the_wheel_and_run_by_name(tmp_path):
    import subprocess
    import sys
    import zipfile

    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                          str(tmp_path), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    (wheel,) = tmp_path.glob("flexopt-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {p.name for p in (ROOT / "studies").glob("*.toml")}
    assert {f"flexopt/examples/{n}" for n in shipped} <= names
    listed = runner.invoke(app, ["run", "--example", "list"])
    assert listed.exit_code == 0 and set(listed.output.split()) == {Path(n).stem for n in shipped}
    assert runner.invoke(app, ["run", "--example", "no_such_study"]).exit_code == 2
