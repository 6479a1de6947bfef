"""One plant-parameter registry (issue 21): a new parameter is one entry, and the sensitivity curves, the
Monte Carlo draws and the robust ensembles follow; the identification names come from the same table."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from conftest import study_toml
from flexopt.diagnostics import OptionError
from flexopt.model.links import table1
from flexopt.planners.robust import Ensemble
from flexopt.simulation import Perturbation
from flexopt.simulation.identification import FRICTION_KINDS, IDENTIFIABLE
from flexopt.simulation.parameters import (PARAMETER_KINDS, ParameterKind, ensemble_parameters, identifiable,
                                           register_parameter)
from flexopt.simulation.robustness import Distribution, draw_plants, plant_parameter
from flexopt.studies import SerialBackend, parse_study, run_study

#: a new parameter: the tip loads (mass and inertia) scaled together
TIP_SCALE = ParameterKind(
    "tip_scale", "tip-load scale", "", None, False, 0.0, float("inf"), True, True, (0.8, 1.2), True,
    setter=lambda pert, v, link, arm: replace(pert, m_tip_scale=float(v), J_tip_scale=float(v)),
    getter=lambda pert, link, arm: float(pert.m_tip_scale), ensemble=True)


@pytest.fixture
def tip_scale():
    register_parameter(TIP_SCALE)
    yield TIP_SCALE
    del PARAMETER_KINDS["tip_scale"]


def test_the_registry_is_what_each_use_reads():
    assert set(ensemble_parameters()) == {"m_tip_scale", "EI_scale", "plant_damping"}
    # the plant parameters with an identify name, then the joint friction of the actuators (absolute values of
    # the arm's Actuator, not a Perturbation field: flexopt.simulation.identification.FRICTION_KINDS)
    assert tuple(identifiable()) == ("m_tip", "EI", "damping")
    assert IDENTIFIABLE == tuple(identifiable()) + FRICTION_KINDS == ("m_tip", "EI", "damping", "viscous", "coulomb")
    with pytest.raises(ValueError, match="already registered"):
        register_parameter(replace(PARAMETER_KINDS["EI_scale"], label="another"))


def test_a_new_parameter_is_one_entry(tip_scale):
    arm = table1(modes=1)
    p = plant_parameter("tip_scale", arm, sensitivity=True)
    assert p.apply(Perturbation(), 1.1, arm) == Perturbation(m_tip_scale=1.1, J_tip_scale=1.1)
    with pytest.raises(OptionError, match="outside its domain"):
        p.apply(Perturbation(), -1.0, arm)
    # Monte Carlo: drawn like any other parameter
    plants, draws = draw_plants({"tip_scale": Distribution("uniform", 0.9, 1.1)}, 5, 3, arm)
    assert [q.m_tip_scale for q in plants] == [q.J_tip_scale for q in plants] == list(draws["tip_scale"])
    assert all(0.9 <= v <= 1.1 for v in draws["tip_scale"])
    # a robust ensemble: its corners and centre
    ens = Ensemble.from_ranges({"tip_scale": [0.9, 1.1]})
    assert [(q.m_tip_scale, q.J_tip_scale) for q in ens.plants] == [(0.9, 0.9), (1.1, 1.1), (1.0, 1.0)]
    with pytest.raises(OptionError, match="outside the parameter's domain"):
        Ensemble.from_ranges({"tip_scale": [-0.1, 1.1]})


STUDY = study_toml(
    name="tip-scale", motion={"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0], "tf": 4.0},
    simulation={"t_after": 0.4},
    robustness={"chunk_size": 4, "sensitivity": {"parameters": ["tip_scale"], "range": [0.7, 1.3], "points": 3}})


def test_a_new_parameter_runs_through_a_study(tip_scale, tmp_path):
    """Its name, its domain and its setter reach the sensitivity curve of a study (a ``*_scale`` follows the
    study's range of the scale factors)."""
    run = run_study(parse_study(STUDY, "tip.toml"), tmp_path / "out", backend=SerialBackend(), parts=("robustness",))
    assert run.ok, run.failures
    sens = pd.read_csv(tmp_path / "out" / "sensitivity.csv")
    assert set(sens["parameter"]) == {"tip_scale"}
    assert np.isclose(sens["value"].min(), 0.7) and np.isclose(sens["value"].max(), 1.3)
    quintic = sens[sens["planner"] == "quintic"].sort_values("value")
    assert quintic["residual_peak_m"].notna().all() and quintic["residual_peak_m"].nunique() == len(quintic)
