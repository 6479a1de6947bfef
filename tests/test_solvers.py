"""Real-solver tests for flexopt.solvers (no mocks: these fail when Ipopt is broken)."""

from __future__ import annotations

import math

import pytest

pytestmark = pytest.mark.numerics

pyo = pytest.importorskip("pyomo.environ")
dae = pytest.importorskip("pyomo.dae")

from flexopt import solvers as S  # noqa: E402


def double_integrator(nfe: int = 10, ncp: int = 3):
    """x'' = u on [0, 1], rest to rest from 0 to 1, min ∫u² dt (optimum 12, x = 3t² − 2t³)."""
    m = pyo.ConcreteModel()
    m.t = dae.ContinuousSet(bounds=(0.0, 1.0))
    m.x = pyo.Var(m.t, initialize=0.0)
    m.v = pyo.Var(m.t, initialize=0.0)
    m.z = pyo.Var(m.t, initialize=0.0)  # running cost: z' = u², z(0) = 0
    m.dx = dae.DerivativeVar(m.x, wrt=m.t)
    m.dv = dae.DerivativeVar(m.v, wrt=m.t)  # this is u
    m.dz = dae.DerivativeVar(m.z, wrt=m.t)

    def _xdot(m, t):
        return m.dx[t] == m.v[t]

    def _zdot(m, t):
        return m.dz[t] == m.dv[t] ** 2

    m.xdot = pyo.Constraint(m.t, rule=_xdot)
    m.zdot = pyo.Constraint(m.t, rule=_zdot)
    m.bc = pyo.ConstraintList()
    m.bc.add(m.x[0.0] == 0.0)
    m.bc.add(m.v[0.0] == 0.0)
    m.bc.add(m.z[0.0] == 0.0)
    m.bc.add(m.x[1.0] == 1.0)
    m.bc.add(m.v[1.0] == 0.0)
    m.cost = pyo.Objective(expr=m.z[1.0])
    pyo.TransformationFactory("dae.collocation").apply_to(
        m, wrt=m.t, nfe=nfe, ncp=ncp, scheme="LAGRANGE-RADAU"
    )
    # derivative eqs. at t=0 are not collocation equations in Radau: drop them
    m.xdot[0.0].deactivate()
    m.zdot[0.0].deactivate()
    m.dv[0.0].fix(0.0)
    return m


def test_double_integrator_radau_exact():
    m = double_integrator()
    out = S.solve(m, options={"tol": 1e-12})
    assert out.status == "optimal", out
    assert out.iterations is None or out.iterations >= 1
    assert out.objective == pytest.approx(12.0, rel=1e-6)
    assert pyo.value(m.cost) == pytest.approx(12.0, rel=1e-6)
    err = max(abs(pyo.value(m.x[t]) - (3 * t**2 - 2 * t**3)) for t in m.t)
    assert err < 1e-6
    uerr = max(abs(pyo.value(m.dv[t]) - (6 - 12 * t)) for t in m.t if t > 0)
    assert uerr < 1e-5


@pytest.mark.parametrize("name", ["ipopt"])
def test_ipopt_executable_solves_dae(name):
    assert S.ipopt_executable() is not None, "run scripts/bootstrap.sh setup to build .venv/bin/ipopt"
    assert S.ipopt_version() and S.ipopt_version().startswith("3.")
    m = double_integrator(nfe=5)
    out = S.solve(m, solver=name, options={"tol": 1e-12})
    assert out.status == "optimal" and out.iterations and out.iterations > 0, out
    assert pyo.value(m.cost) == pytest.approx(12.0, rel=1e-6)


def test_probe_reports_a_real_solver():
    probes = S.probe_solvers()
    assert {p.name for p in probes} == set(S.DEFAULT_SOLVERS)
    good = [p for p in probes if p.solved]
    assert good, [p.message for p in probes]
    for p in good:
        assert p.available and p.objective == pytest.approx(17.014017, abs=1e-5)
    assert S.default_solver() in {p.name for p in good}


def _infeasible():
    m = pyo.ConcreteModel()
    m.x = pyo.Var(initialize=0.5)
    m.y = pyo.Var(initialize=0.5)
    m.disk = pyo.Constraint(expr=m.x**2 + m.y**2 <= 1.0)
    m.far = pyo.Constraint(expr=m.x + m.y >= 3.0)
    m.obj = pyo.Objective(expr=(m.x - 2.0) ** 2)
    return m


def test_infeasible_problem_reports_without_raising():
    out = S.solve(_infeasible())
    assert out.status in ("infeasible", "restoration_failure"), out
    assert not out.ok and out.message


def test_iteration_limit_reports_without_raising():
    m = S._hs071()  # needs ~8 iterations from its standard start
    out = S.solve(m, options={"max_iter": 2})
    assert out.status == "max_iterations", out
    assert out.iterations == 2
    assert out.objective is not None and abs(out.objective - 17.014017) > 1e-4


def test_unknown_solver_is_an_error_outcome():
    out = S.solve(_infeasible(), solver="no_such_solver_xyz")
    assert out.status == "error" and not out.ok


def test_doctor_report():
    rep = S.doctor(names=("ipopt",))
    d = rep.to_dict()
    assert d["packages"]["pyomo"] and d["packages"]["numpy"]
    assert d["probes"][0]["name"] == "ipopt"
    text = S.format_doctor(rep)
    assert "ipopt" in text and "PyNumero" in text
    assert math.isfinite(rep.probes[0].seconds)
