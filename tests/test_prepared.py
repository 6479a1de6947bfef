"""One plan on many plants (flexopt.simulation.prepared) and the cheap perturbed plants behind it.

Checked: the workspace RHS of the sample loop is the model's plant RHS bit
for bit; a prepared ClosedLoop gives exactly simulate()'s results and its
compact summaries carry the same metrics; it pickles and runs in chunks
through any ``map``; outcomes are values; perturbed plants are memoised and
an EI-only plant equals a freshly built one.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from flexopt.control import ConstantGain, backward_recursion
from flexopt.model import ArmModel, table1
from flexopt.simulation import (
    SIMULATION_STATUSES,
    ClosedLoop,
    Perturbation,
    SimulationOptions,
    perturbed_model,
    prepared_loop,
    rigid_desired,
    run_plants,
    simulate,
    summary_table,
)
from flexopt.trajectories import quintic

pytestmark = pytest.mark.numerics

TH0 = np.array([0.3, -0.2])
THF = np.array([0.9, 0.4])
OPTS = SimulationOptions(t_after=0.4)


@pytest.fixture(scope="module")
def model():
    return ArmModel(table1())


@pytest.fixture(scope="module")
def plan(model):
    return backward_recursion(model, quintic(TH0, THF, 1.0))


@pytest.fixture(scope="module")
def loop(plan):
    return ClosedLoop(plan, ConstantGain.paper(), OPTS)


def test_workspace_rhs_is_the_plant_rhs_bit_for_bit(model):
    """The sample loop's workspace right-hand side (model.kernels.held_rhs) equals plant_rhs exactly."""
    plant = Perturbation(m_tip_scale=1.2, EI_scale=0.7, plant_damping=0.02).plant(model)
    N = plant.N
    rhs = plant.kernels.held_rhs
    rng = np.random.default_rng(0)
    ws = plant.kernels.held_workspace(N)
    for _ in range(5):
        y = np.r_[rng.uniform(-3, 3, plant.n), rng.normal(0, 0.02, plant.ne), rng.normal(0, 1, N)]
        u = rng.normal(0, 2, plant.n)
        a, b = np.empty(2 * N), np.empty(2 * N)
        plant.kernels.plant_rhs(0.0, y, (u, plant.params, plant.K, plant.D), a)
        rhs(0.0, y, (u, plant.params, plant.K, plant.D) + ws, b)
        np.testing.assert_array_equal(a, b)


def test_prepared_loop_is_simulate(model, plan, loop):
    pert = Perturbation.paper(seed=4)
    a = loop.simulate(model, pert)
    b = simulate(model, plan, ConstantGain.paper(), OPTS, pert)
    assert a.ok and b.ok and a.status == "success"
    for name in ("t", "theta", "Q", "u", "tip", "tip_d", "work", "theta_meas", "dtheta_meas"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.metrics.sampled_spectral_radius == b.metrics.sampled_spectral_radius < 1.0
    g = ConstantGain.paper()
    assert prepared_loop(plan, g, OPTS) is prepared_loop(plan, g, OPTS)  # sampled once per (plan, gain, options)
    assert prepared_loop(plan, g, OPTS) is not prepared_loop(plan, g, SimulationOptions())


def test_summary_carries_the_simulated_metrics(model, loop):
    pert = Perturbation(m_tip_scale=1.1, EI_scale=0.8, dtheta0=(0.01, -0.005), seed=2, noise_theta=1e-5)
    full = loop.simulate(model, pert).metrics.as_row()
    short = loop.summary(model, pert)
    assert short.ok and short.t_stop == pytest.approx(1.4)
    row = short.as_row()
    for key, value in full.items():
        if key == "seconds":
            continue
        assert row[key] == value or (isinstance(value, float) and np.isclose(row[key], value, rtol=1e-12)), key
    assert row["pert_m_tip_scale"] == 1.1 and row["pert_dtheta0"] == "(0.01, -0.005)"
    assert loop.summary(model, pert, stability=False).metrics.sampled_spectral_radius is None


def test_many_plants_in_chunks_through_any_map(model, loop):
    perts = [Perturbation(EI_scale=s, seed=i) for i, s in enumerate((0.7, 1.0, 1.3))]
    serial = loop.summaries(model, perts)
    again = pickle.loads(pickle.dumps(loop))  # plain data: ships to worker processes
    chunked = run_plants(again, model.arm, perts, mapper=map, chunk_size=2)
    table = summary_table(chunked, labels=[{"plant": i} for i in range(3)])
    assert list(table["plant"]) == [0, 1, 2] and set(table["status"]) <= set(SIMULATION_STATUSES)
    for s, c in zip(serial, chunked):
        np.testing.assert_array_equal(s.metrics.residual_peak_tip, c.metrics.residual_peak_tip)
    peaks = table["residual_peak_m"].to_numpy()
    assert len(set(peaks)) == 3  # three different plants
    assert peaks[1] == loop.summary(model).metrics.residual_peak  # EI x 1.0, no noise: the nominal run


def test_outcomes_are_values(model):
    at_rest = rigid_desired(model, quintic(TH0, TH0, 1.0))
    unstable = ConstantGain(Kp=[0.0, 0.0], Kd=[0.0, 0.5])  # ~2.8x the 5 ms bound on joint 2
    opts = SimulationOptions(sample_period=0.005, t_after=3.0, max_norm=10.0)
    s = ClosedLoop(at_rest, unstable, opts).summary(model, Perturbation(dq0=1e-3))
    assert s.status == "blow_up" and not s.ok and s.t_stop < 4.0 and s.blowup_time == s.t_stop
    assert s.metrics.sampled_spectral_radius > 1.0
    damped = ArmModel(table1().with_damping(0.9))
    failed = backward_recursion(damped, quintic(TH0, THF, 8.0))
    skipped = ClosedLoop(failed, ConstantGain.paper(), OPTS)
    assert not skipped.ok and skipped.summary(damped).status == "skipped"
    assert simulate(damped, failed, ConstantGain.paper(), OPTS).status == "skipped"


def test_perturbed_plants_are_memoised_and_exact(model):
    pert = Perturbation.paper()
    a, b = pert.plant(model), Perturbation.paper(seed=9).plant(model)
    assert a is b  # the same perturbed arm: built once
    fresh = ArmModel(pert.apply(model.arm))
    np.testing.assert_allclose(a.K, fresh.K, rtol=0, atol=1e-12 * np.abs(fresh.K).max())
    np.testing.assert_array_equal(a.params, fresh.params)
    ei_only = perturbed_model(model, model.arm.perturbed(EI_scale=1.3))
    assert ei_only.mode_shapes[1].tip is model.mode_shapes[1].tip  # shapes reused, not recomputed
    np.testing.assert_allclose(ei_only.mode_shapes[1].omega, model.mode_shapes[1].omega * np.sqrt(1.3))
    with pytest.raises(ValueError, match="sampled controller"):
        ClosedLoop(None, ConstantGain.paper(), SimulationOptions(sample_period=None))
