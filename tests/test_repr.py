"""Readable reprs of the public objects: one line with the facts that identify the object, no addresses, no arrays."""

from __future__ import annotations

import numpy as np

from flexopt.control import ConstantGain, backward_recursion
from flexopt.planners import CollocationPlanProblem, FreeTrajectoryProblem, MinTimeProblem, OptimalPlanProblem
from flexopt.planners.shooting import plan_optimal
from flexopt.simulation import ClosedLoop, SimulationOptions, simulate
from flexopt.studies import load_results
from flexopt.trajectories import quintic


def _readable(obj, *facts: str) -> str:
    text = repr(obj)
    assert text.startswith(type(obj).__name__ + "(") and " at 0x" not in text and "array(" not in text, text
    assert "\n" not in text and len(text) < 200, text
    for fact in facts:
        assert fact in text, (fact, text)
    return text


def test_model_problems_and_results_print_their_facts(model, quick_results):
    _readable(model, "arm='table1'", f"modes={model.modes}", f"N={model.N}")
    end = [np.pi / 2, np.pi / 2]
    for problem in (OptimalPlanProblem(model, [0, 0], end, 3.0, 5), CollocationPlanProblem(model, [0, 0], end, 3.0, 2),
                    FreeTrajectoryProblem(model, [0, 0], end, 3.0)):
        _readable(problem, "arm='table1'", "thetaf=[1.571, 1.571]", "tf=3")
    _readable(MinTimeProblem(model, [0, 0], end), "tf_bounds=")
    source = backward_recursion(model, quintic([0, 0], end, 5.0))
    _readable(source, f"status={source.status!r}", "tf=5")
    opts = SimulationOptions(t_after=0.2)
    _readable(ClosedLoop(source, ConstantGain.paper(), opts), "tf=5", "sample_period=0.002")
    run = simulate(model, source, ConstantGain.paper(), opts)
    _readable(run, f"status={run.status!r}", f"residual_peak={run.metrics.residual_peak:.4g} m")
    plan = plan_optimal(model, [0, 0], end, 5.0, m=1, method="least-squares")
    _readable(plan, f"status={plan.status!r}", f"J={plan.J:.4g}")
    _readable(load_results(quick_results), "study='quick'", "state='complete'")
