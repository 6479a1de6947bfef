"""Many plants per compiled call (issue 26): ``ClosedLoop.summaries`` integrates blocks of plants through
:func:`flexopt.simulation.compiled.zoh_batch`, groups of plants in parallel, each group advanced in lockstep by
:func:`~flexopt.simulation.compiled.zoh_block` (of which the one-plant loop
:func:`~flexopt.simulation.compiled.zoh_loop` is the case of one plant): the same samples, bit for bit, statuses
and work counters as one call per plant, for every measurement option, with runs that blow up mixed into a block.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexopt.control import ConstantGain, backward_recursion
from flexopt.model import ArmModel, table1
from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions
from flexopt.simulation import prepared
from flexopt.trajectories import quintic

pytestmark = pytest.mark.numerics

TH0 = np.array([0.3, -0.2])
THF = np.array([0.9, 0.4])


@pytest.fixture(scope="module")
def model():
    return ArmModel(table1())


@pytest.fixture(scope="module")
def plan(model):
    return backward_recursion(model, quintic(TH0, THF, 1.0))


def _plants(count: int) -> list[Perturbation]:
    rng = np.random.default_rng(5)
    return [Perturbation(EI_scale=float(rng.uniform(0.8, 1.2)), m_tip_scale=float(rng.uniform(0.9, 1.1)),
                         dtheta0=float(rng.uniform(-0.01, 0.01)), dq0=1e-3, noise_theta=1e-4, noise_dtheta=1e-3,
                         seed=i) for i in range(count)]


def _same_samples(batched, single, options: SimulationOptions) -> None:
    """Samples equal to the integrator's tolerance (rtol |x| + atol per state), the same lengths and statuses."""
    for (Yb, Ub, TMb, VMb, stop_b, t_b, st_b), (Y1, U1, TM1, VM1, stop_1, t_1, st_1) in zip(batched, single):
        assert stop_b.status == stop_1.status and t_b == t_1
        assert (st_b.n_samples, st_b.n_steps, st_b.n_rhs, st_b.n_saturated) == \
               (st_1.n_samples, st_1.n_steps, st_1.n_rhs, st_1.n_saturated)
        tol = options.rtol * np.max(np.abs(Y1), axis=0) + options.atol
        assert np.all(np.abs(Yb - Y1) <= tol)
        assert np.all(np.abs(Ub - U1) <= options.rtol * np.max(np.abs(U1)) + options.atol)
        for a, b in ((TMb, TM1), (VMb, VM1)):
            assert np.all(np.abs(a - b) <= options.rtol * np.max(np.abs(b)) + options.atol)


@pytest.mark.parametrize("options", [
    SimulationOptions(t_after=0.2),
    SimulationOptions(t_after=0.2, velocity="difference", encoder_counts=(14400, 2000), velocity_filter_hz=50,
                      u_limit=(2.0, 0.3)),
    SimulationOptions.testbed(t_after=0.2),
], ids=["ideal", "encoders-saturation", "testbed"])
def test_a_block_gives_the_one_plant_loop_samples(model, plan, options):
    """zoh_batch on a block of 5 plants: every plant's samples are those of its own zoh_loop call."""
    loop = ClosedLoop(plan, ConstantGain.paper(), options)
    perts = _plants(5)
    plants = [p.plant(model) for p in perts]
    batched = loop._integrate_many(plants, perts)
    single = [loop._integrate(pl, p) for pl, p in zip(plants, perts)]
    _same_samples(batched, single, options)
    for b, one in zip(batched, single):  # a plant's arithmetic does not depend on its neighbours in the lockstep
        assert all(np.array_equal(x, y) for x, y in zip(b[:4], one[:4]))
    if options.u_limit is not None:
        assert any(r[6].n_saturated > 0 for r in single)  # the saturation path is exercised


def test_blow_ups_inside_a_block(model, plan):
    """A plant that leaves max|x| <= max_norm stops where its own loop stops; its neighbours run to the end."""
    perts = [Perturbation(), Perturbation(dq0=0.5), Perturbation(EI_scale=0.9)]
    plants = [p.plant(model) for p in perts]
    free = ClosedLoop(plan, ConstantGain.paper(), SimulationOptions(t_after=0.2))
    peaks = [float(np.max(np.abs(free._integrate(pl, p)[0]))) for pl, p in zip(plants, perts)]
    options = SimulationOptions(t_after=0.2, max_norm=1.1 * max(peaks[0], peaks[2]))
    assert peaks[1] > options.max_norm
    loop = ClosedLoop(plan, ConstantGain.paper(), options)
    batched = loop._integrate_many(plants, perts)
    single = [loop._integrate(pl, p) for pl, p in zip(plants, perts)]
    assert [r[4].status for r in single] == ["success", "blow_up", "success"]
    _same_samples(batched, single, options)


def test_summaries_in_blocks_equal_one_summary_per_plant(model, plan, monkeypatch):
    """summaries() across several blocks (BATCH_PLANTS lowered to 3) gives each plant's summary() metrics,
    in order, with progress called once per run."""
    monkeypatch.setattr(prepared, "BATCH_PLANTS", 3)
    loop = ClosedLoop(plan, ConstantGain.paper(), SimulationOptions(t_after=0.2))
    perts = _plants(7) + [None]
    seen: list[int] = []
    runs = loop.summaries(model, perts, progress=lambda i, s: seen.append(i))
    assert seen == list(range(len(perts)))
    for pert, run in zip(perts, runs):
        one = loop.summary(model, pert)
        assert run.perturbation is pert and run.status == one.status
        tol = loop.options.rtol * np.max(np.abs(one.metrics.residual_peak_tip)) + loop.options.atol
        assert np.all(np.abs(run.metrics.residual_peak_tip - one.metrics.residual_peak_tip) <= tol)
        assert run.stats.n_rhs == one.stats.n_rhs


_FORKED: list = []  # (loop, model, plants): inherited by the forked workers (an ArmModel with kernels does not pickle)


def _block_statuses(_: int) -> list[str]:
    loop, model, perts = _FORKED[0]
    return [s.status for s in loop.summaries(model, perts)]


def test_forked_workers_run_blocks_after_the_parent(model, plan):
    """The study backends fork their workers after warming the kernels in the parent: a child must run the
    parallel block loop too (numba's GNU-OpenMP layer kills such a child; numerics.jitcache picks a fork-safe
    one)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import numba

    loop = ClosedLoop(plan, ConstantGain.paper(), SimulationOptions(t_after=0.05))
    perts = [Perturbation(EI_scale=0.9 + 0.02 * i) for i in range(3)]
    _FORKED[:] = [(loop, model, perts)]
    here = _block_statuses(0)
    assert numba.threading_layer() != "omp"
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("fork")) as pool:
        assert list(pool.map(_block_statuses, [0, 1])) == [here, here]
