"""Warm starts of pyomo.dae transcriptions: solution snapshots and consistent derivative values.

Two ways to start a collocation solve from an earlier plan:

* on the SAME mesh and time scale (e.g. the minimum-time problem from the
  fixed-t_f optimum it was built around): :func:`solution_snapshot` of the
  solved model, :func:`load_snapshot` into the new one.  Every shared
  variable starts at its solved value, so the first Ipopt iterate satisfies
  the shared constraints to the old solve's tolerance;
* from a trajectory (another mesh, a polynomial plan): the states are
  sampled from it, and :func:`consistent_derivatives` then sets every
  derivative variable from its own discretisation equation (the derivative
  of the collocation polynomial through the sampled states), instead of the
  trajectory's analytic derivative, which the discretisation cannot
  represent exactly (a Hermite interpolant's jerk jumps at every mesh point).
"""

from __future__ import annotations

__all__ = ["solution_snapshot", "load_snapshot", "consistent_derivatives", "matching_snapshot", "same_model",
           "scaled_snapshot"]


def solution_snapshot(m) -> dict:
    """{(variable name, index): value} of every variable of a solved model (None values skipped)."""
    import pyomo.environ as pyo

    snap = {}
    for comp in m.component_objects(pyo.Var, descend_into=True):
        name = comp.local_name
        for idx, vd in comp.items():
            if vd.value is not None:
                snap[(name, idx)] = float(vd.value)
    return snap


def scaled_snapshot(snapshot: dict | None, name: str, factor: float) -> dict | None:
    """A copy of ``snapshot`` with every value of variable ``name`` multiplied by ``factor`` (a change of units)."""
    if not snapshot:
        return snapshot
    return {k: (v * factor if k[0] == name else v) for k, v in snapshot.items()}


def load_snapshot(m, snapshot: dict | None) -> int:
    """Set every free variable of ``m`` found in ``snapshot``; returns how many were set."""
    import pyomo.environ as pyo

    if not snapshot:
        return 0
    n = 0
    for comp in m.component_objects(pyo.Var, descend_into=True):
        name = comp.local_name
        for idx, vd in comp.items():
            v = snapshot.get((name, idx))
            if v is not None and not vd.fixed:
                lb, ub = vd.lb, vd.ub
                if (lb is None or v >= lb) and (ub is None or v <= ub):
                    vd.set_value(v)
                    n += 1
    return n


def consistent_derivatives(m, *dvars) -> None:
    """Set each free derivative variable from its ``<name>_disc_eq`` (the collocation polynomial's derivative)."""
    from pyomo.util.calc_var_value import calculate_variable_from_constraint

    for dv in dvars:
        disc = m.find_component(f"{dv.local_name}_disc_eq")
        if disc is None:
            continue
        for idx in disc:
            var = dv[idx]
            if not var.fixed:
                calculate_variable_from_constraint(var, disc[idx])


def same_model(a, b) -> bool:
    """True when two ArmModels have the same structure and parameters (modes, n, parameter vector)."""
    if a is b:
        return True
    if a is None or b is None:
        return False
    return (a.n == b.n and tuple(a.modes) == tuple(b.modes) and a.params.shape == b.params.shape
            and bool((a.params == b.params).all()))


def matching_snapshot(init, options, duration: float, model) -> dict | None:
    """``init.solution`` when ``init`` was solved for the same arm model, on the same mesh (nfe, ncp,
    scheme) and with the same duration; else None."""
    snap = getattr(init, "solution", None)
    if not snap:
        return None
    if not same_model(getattr(getattr(init, "recursion", None), "model", None), model):
        return None
    same = (getattr(init, "nfe", None) == options.nfe and getattr(init, "ncp", None) == options.ncp
            and getattr(init, "scheme", None) == options.scheme)
    traj = getattr(init, "trajectory", None)
    T = getattr(traj, "duration", None)
    if not same or T is None or abs(T - duration) > 1e-9 * max(1.0, duration):
        return None
    return snap
