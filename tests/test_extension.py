"""The study layer's extension points, used as a new engineer would: a planner registered from this file alone.

The toy planner below is one class and one registration.  It must be accepted by
the study schema (with its own keys and their errors), planned and simulated by
the runner on the serial and on the process backend, and show up in
summary.csv, plans.csv and the report's figures -- nothing else is touched.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
import pandas as pd
import pytest
from pydantic import Field

from flexopt.planners import PlannerResult
from flexopt.reports import build_figures
from flexopt.studies import (PlannerSpec, PlanProblem, ProcessBackend, SerialBackend, StudyError, load_results,
                             parse_study, planner_kinds, register_backend, register_planner, run_study)
from flexopt.trajectories import PolynomialFamily
from conftest import study_toml


@register_planner(role="method")
class ToyPlanner(PlannerSpec):
    """Toy planner (tests): the Eq. (15) polynomial with m = 1 and the same b_1 on every joint."""

    kind: Literal["toy"]
    b: Annotated[float, Field(ge=-5, le=5)] = 0.5

    def plan(self, problem: PlanProblem) -> PlannerResult:
        fam = PolynomialFamily(problem.theta0, problem.thetaf, problem.tf, 1)
        return PlannerResult.planned(fam.trajectory(np.full((fam.n, 1), self.b), name="toy"))


STUDY = study_toml(name="toy", motion={"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0], "tf": 4.0},
                   planners=[{"kind": "quintic"}, {"name": "toy-planner", "kind": "toy", "b": 0.8}, {"kind": "rigid"}],
                   simulation={"sample_period": 0.001, "t_after": 0.5},
                   sweep={"tf": [3.0, 4.0], "planners": ["toy-planner"]}, report={"formats": ["html"]})


def test_the_toy_kind_is_registered_and_validated_by_its_own_spec():
    assert "toy" in planner_kinds()
    spec = parse_study(STUDY, "toy.toml").study.planner("toy-planner")
    assert isinstance(spec, ToyPlanner) and spec.b == 0.8 and spec.role == "method"
    with pytest.raises(StudyError) as e:
        parse_study(STUDY.replace("b = 0.8", "bb = 0.8"), "toy.toml")
    assert e.value.issues[0].path == "planners[1].bb" and "did you mean 'b'" in e.value.summary
    with pytest.raises(StudyError) as e:
        parse_study(STUDY.replace("b = 0.8", "b = 9.0"), "toy.toml")
    assert e.value.issues[0].path == "planners[1].b" and "<= 5" in e.value.summary
    with pytest.raises(StudyError) as e:
        parse_study(STUDY.replace('kind = "toy"', 'kind = "tyo"'), "toy.toml")
    assert "did you mean 'toy'" in e.value.summary and "toy" in e.value.issues[0].expected


@pytest.fixture(scope="module")
def toy_runs(tmp_path_factory):
    loaded = parse_study(STUDY, "toy.toml")
    out = {}
    for name, backend in (("serial", SerialBackend()), ("fork", ProcessBackend(workers=2, start_method="fork"))):
        d = tmp_path_factory.mktemp(name) / "toy"
        with backend:
            run = run_study(loaded, d, backend=backend)
        assert run.ok, run.failures
        out[name] = d
    return out


@pytest.mark.parametrize("backend", ["serial", "fork"])
def test_a_registered_planner_runs_end_to_end(toy_runs, backend):
    res = load_results(toy_runs[backend])
    s = res.summary.set_index("planner")
    assert s.loc["toy-planner", "kind"] == "toy" and s.loc["toy-planner", "role"] == "method"
    assert s.loc["rigid", "role"] == "baseline" and s.loc["toy-planner", "status"] == "success"
    # a method: its desired source came from the backward recursion, so it has an initial elastic error
    assert s.loc["toy-planner", "plan_e2"] > 0 and s.loc["toy-planner", "e2"] == s.loc["toy-planner", "plan_e2"]
    plans = res.plans[res.plans["planner"] == "toy-planner"]
    assert set(plans["role"]) == {"method"} and len(plans) == 2 * 201
    np.testing.assert_allclose(plans.sort_values("t").groupby("joint")["theta"].last(), [1.0, 1.0], atol=1e-12)
    sweep = res.sweep[res.sweep["series"] == "toy-planner"]
    assert sorted(sweep["tf_s"]) == [3.0, 4.0] and set(sweep["role"]) == {"method"}
    figures = {f.key: f for f in build_figures(res)}
    legend = lambda f: {l.get_label() for ax in f.figure.axes for l in ax.get_lines()}  # noqa: E731
    assert any(lab.startswith("toy-planner") for lab in legend(figures["joints-tf4-nominal"]))
    assert any(lab.startswith("toy-planner") for lab in legend(figures["plans"]))
    assert "toy-planner" in legend(figures["sweep-planners"])


def test_serial_and_process_backends_agree(toy_runs):
    a, b = (pd.read_csv(toy_runs[k] / "summary.csv").set_index("run") for k in ("serial", "fork"))
    cols = [c for c in a.columns if "seconds" not in c and pd.api.types.is_numeric_dtype(a[c])]
    pd.testing.assert_frame_equal(a[cols], b.loc[a.index, cols])


def test_registration_rejects_misuse():
    with pytest.raises(ValueError, match="role"):
        register_planner(role="benchmark")

    with pytest.raises(TypeError, match="Literal"):
        @register_planner(role="method")
        class NoKind(PlannerSpec):
            """No kind."""

            def plan(self, problem):
                return None

    with pytest.raises(TypeError, match="plan"):
        @register_planner(role="method")
        class NoPlan(PlannerSpec):
            """No plan."""

            kind: Literal["noplan"]

    with pytest.raises(ValueError, match="already registered"):
        @register_planner(role="baseline")
        class Impostor(PlannerSpec):
            """Claims an existing kind."""

            kind: Literal["quintic"]

            def plan(self, problem):
                return None

    assert "noplan" not in planner_kinds()


class ReversedBackend:
    """A toy execution backend (tests): runs the tasks last to first in this process."""

    def __init__(self):
        self.calls = 0

    def map(self, fn, items, on_done=None):
        items = list(items)
        out = [None] * len(items)
        for i in reversed(range(len(items))):
            out[i] = fn(items[i])
            self.calls += 1
            if on_done is not None:
                on_done(i, out[i])
        return out

    def close(self, cancel=False):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def test_a_registered_backend_runs_the_missing_points(results_copy, quick_study):
    from flexopt.studies import BACKENDS, make_backend

    made = []
    register_backend("reversed")(lambda workers: made.append(ReversedBackend()) or made[-1])
    try:
        for p in list((results_copy / "sweep" / "points").glob("tf00[34]*-e2-*.json")):
            p.unlink()
        with make_backend(1, "reversed") as backend:
            run = run_study(quick_study, results_copy, backend=backend)
    finally:
        BACKENDS.pop("reversed")
    assert made[0].calls == 2 and run.counts["sweep"]["computed"] == 2 and run.counts["plan"]["computed"] == 0
    sweep = pd.read_csv(results_copy / "sweep.csv")
    assert sweep[sweep["series"] == "e2"]["e2"].notna().all()


def test_a_plan_that_breaks_the_contract_is_an_error_not_a_crash():
    from flexopt.studies import execute_task

    @register_planner(role="baseline")
    class Sloppy(PlannerSpec):
        """Returns a bare trajectory instead of a PlannerResult (tests)."""

        kind: Literal["sloppy"]

        def plan(self, problem):
            return PolynomialFamily(problem.theta0, problem.thetaf, problem.tf, 1).trajectory()

    r = execute_task({"task": "plan", "arm": {"preset": "table1", "modes": 1}, "theta0": [0, 0], "thetaf": [1, 1],
                      "tf": 3.0, "planner": {"kind": "sloppy"}, "rtol": 1e-8, "atol": 1e-10})
    assert r.status == "error" and "must return a PlannerResult" in r.message


def test_the_runner_sends_the_longest_tasks_first(results_copy, quick_study):
    """LPT order: the missing plans go to the backend by decreasing cost hint (Nelder-Mead before a quintic)."""
    from flexopt.studies import SerialBackend
    from flexopt.studies.records import PlanTask

    sent = []

    class Recording:
        def map(self, fn, items, on_done=None):
            sent.append([it.planner.data["kind"] for it in items if isinstance(it, PlanTask)])
            return SerialBackend().map(fn, items, on_done)

        def close(self, cancel=False):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            pass

    plans = results_copy / "points" / "plan"
    for prefix in ("method-", "optimal-"):
        for p in plans.glob(f"{prefix}tf*.json"):
            p.unlink()
    run = run_study(quick_study, results_copy, backend=Recording(), parts=("runs",))
    assert run.ok and run.counts["plan"]["computed"] == 2
    assert sent[0] == ["optimal", "quintic"]  # the study declares the quintic first
