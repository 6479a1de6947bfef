"""Minimum-time rest-to-rest motion within the validity and motor limits (issue 12).

Table-1 arm, two clamped modes per link, Theta (0, 0) -> (pi/2, pi/2), the limits of studies/min_time.toml:

* the small-deflection validity limit |w_i(L_i)| <= 0.10 L_i;
* motor torques |u_1| <= 22 N m, |u_2| <= 1.8 N m and torque rates |u_1'| <= 70, |u_2'| <= 6.5 N m/s:
  the peaks of the paper's own fast motion (optimal plan at t_f = 3 s, Figs. 23-24: 21.2 and 1.75 N m,
  65.8 and 6.2 N m/s in this model), rounded up -- the motors are assumed able to do what the paper asked
  of them, and no more.

Prints
  1. the paper's plan at 3 s against these limits (the baseline: it leaves the validity limit);
  2. t_f,min of the Eq. (15) polynomial planner (m = 5) by bisection, feasibility on the fine grid;
  3. t_f,min of the collocation (free t_f, free joint motion), the problem of studies/min_time.toml from every
     start of multistart_min_time, each with mesh refinement until the re-run is rest-to-rest (J <= 1e-6) and
     inside every limit, and the free-trajectory bound 1 % below the answer;
  4. the closed loop of the min-time plan (paper gains, 2 ms ZOH) on the nominal and the disturbed plant;
  5. the binding constraint with its Ipopt multiplier (dt_f / d limit).
Absolute times depend on the machine (the lead re-runs this on a quiet one); the ratios are taken in the
same process.  Last line: one JSON object.
"""

from __future__ import annotations

import json
import resource
import time

import numpy as np

from flexopt.control.feedback import ConstantGain
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import table1
from flexopt.planners import (
    MinTimeProblem,
    OptimalPlanProblem,
    PathConstraints,
    check_constraints,
    polynomial_min_time,
)
from flexopt.planners.min_time import multistart_min_time
from flexopt.simulation import Perturbation, SimulationOptions, simulate

TH0 = np.zeros(2)
THF = np.full(2, np.pi / 2)
LIMITS = PathConstraints(u_max=(22.0, 1.8), du_max=(70.0, 6.5), deflection_ratio=0.10)
PAPER_TF = 3.0
TARGET_COLLOCATION_S = 60.0
TARGET_RESIDUAL_MM = 0.5


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (the ipopt executable): less load-sensitive than wall time."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


def fmt_check(chk) -> str:
    return ", ".join(f"{r.name} {r.activity:.3f}" + (f" (viol {r.relative_violation:.1e})" if r.violation > 0 else "")
                     for r in chk.rows)


def section_paper(model):
    prob = OptimalPlanProblem(model, TH0, THF, PAPER_TF, 5)
    plan = prob.solve("nelder-mead", target=1e-6 * prob.quintic.J)
    chk = check_constraints(model, plan.recursion, LIMITS)
    print(f"== 1. the paper's optimal plan at t_f = {PAPER_TF} s (m = 5, Nelder-Mead): J = {plan.J:.2e}")
    print(f"  activity (1 = on the limit): {fmt_check(chk)}")
    peak = max(chk.row("deflection", i).activity for i in range(model.n)) * LIMITS.deflection_ratio
    print(f"  inside the limits: {chk.satisfied}  (peak tip deflection {100 * peak:.1f} % L)")
    return plan, chk


def section_polynomial(model):
    t, c = time.perf_counter(), cpu_seconds()
    poly = polynomial_min_time(model, TH0, THF, LIMITS, m=5, tf_bracket=(2.5, 4.0), tf_tol=0.02)
    s = time.perf_counter() - t
    poly_cpu = cpu_seconds() - c
    print(f"\n== 2. Eq. (15) polynomial, m = 5, bisection on t_f (least squares on J + penalty; feasible: J <= "
          f"{poly.J_tol:g} and the fine-grid check): {poly.status}, {s:.1f} s")
    print(f"{'t_f':>8}{'feasible':>10}{'J':>12}{'worst viol':>12}{'status':>16}{'recursions':>12}{'s':>7}")
    for st in poly.steps:
        print(f"{st.tf:8.4f}{str(st.feasible):>10}{st.J:12.3e}{st.worst_violation:12.2e}{st.status:>16}"
              f"{st.n_recursions:12d}{st.seconds:7.1f}")
    print(f"  t_f,min (polynomial) = {poly.tf:.4f} s (infeasible at {poly.tf_infeasible:.4f} s); at t_f,min: "
          f"{fmt_check(poly.constraints)}")
    return poly, s, poly_cpu


def section_collocation(model, poly):
    print("\n== 3. collocation, free t_f over s in [0, 1] (car_example pattern), free joint motion: the problem of "
          "studies/min_time.toml (t_ref = tf_guess = 3.5 s, bounds [1, 8] s), every start of multistart_min_time "
          "mesh-refined (40 -> 80), the best verified one, and the free-trajectory bound 1 % below it")
    print(f"{'nfe':>5}{'ncp':>5}{'status':>16}{'t_f':>9}{'|dt_f|':>9}{'J re-run':>11}{'worst viol':>12}{'ok':>5}{'s':>8}")

    def show(st):
        print(f"{st.nfe:5d}{st.ncp:5d}{st.status:>16}{st.value:9.4f}{st.change:9.4f}{st.J_recursion:11.2e}"
              f"{st.worst_violation:12.2e}{str(st.accepted):>5}{st.seconds:8.1f}", flush=True)

    t, c = time.perf_counter(), cpu_seconds()
    ref = multistart_min_time(lambda nfe: MinTimeProblem(model, TH0, THF, LIMITS, tf_bounds=(1.0, 8.0), tf_guess=3.5,
                                                         nfe=nfe), nfe=40, max_nfe=80,
                              on_start=lambda st: print(f"  start {st.label:<15} t_f {st.tf:.4f} s  {st.status:<14} "
                                                        f"verified {st.verified}  mesh {st.mesh}  {st.seconds:.0f} s",
                                                        flush=True))
    total = time.perf_counter() - t
    total_cpu = cpu_seconds() - c
    r = ref.result
    for st in ref.steps:
        show(st)
    lb = r.lower_bound
    if lb is not None:
        T, J, within, status = lb.tried[0]
        print(f"  free-trajectory bound: at t_f = {T:.4f} s (1 % below) the least J within the limits is {J:.2e} "
              f"({status}, limits {'met' if within else 'not met'}): "
              + ("no rest-to-rest motion, t_f,min is within 1 % of the least duration" if lb.bounded
                 else "a shorter motion exists (the answer was local)") + f" ({lb.seconds:.0f} s)")
    print(f"  mesh used: {ref.mesh}; converged: {ref.converged}; t_f,min (collocation) = {r.tf:.4f} s; "
          f"re-run J = {r.J_recursion:.2e}; fine grid: {fmt_check(r.constraints)}")
    print(f"  last mesh: build {r.build_seconds:.1f} s + solve {r.solve_seconds:.1f} s, {r.iterations} Ipopt iterations; "
          f"whole refinement {total:.1f} s wall, {total_cpu:.1f} s CPU (Python + ipopt)")
    return ref, total, total_cpu


def section_closed_loop(model, r):
    opts = SimulationOptions()
    gain = ConstantGain.paper()
    print(f"\n== 4. closed loop of the min-time plan (t_f = {r.tf:.3f} s), paper gains, {1e3 * opts.sample_period:.0f} ms ZOH")
    out = {}
    for name, pert in (("nominal", None), ("disturbed", Perturbation.paper())):
        sim = simulate(model, r.recursion, gain, opts, perturbation=pert)
        met = sim.metrics
        out[name] = met
        print(f"  {name:<10} status {sim.status:<8} residual tip {1e3 * met.residual_peak:7.3f} mm "
              f"(links {', '.join(f'{1e3 * v:.3f}' for v in met.residual_peak_tip)} mm), "
              f"final joint error {met.final_joint_error:.2e} rad, peak |u| {', '.join(f'{v:.2f}' for v in met.peak_u)} N m")
    return out


def main():
    model = ArmModel(table1())
    OptimalPlanProblem(model, TH0, THF, PAPER_TF, 1).solve("least-squares", maxiter=2)  # compile the kernels
    paper, paper_chk = section_paper(model)
    poly, poly_s, poly_cpu = section_polynomial(model)
    ref, coll_s, coll_cpu = section_collocation(model, poly)
    r = ref.result
    cl = section_closed_loop(model, r)
    b = r.binding
    L = model.link_lengths
    per_ratio = b.multiplier * L[b.index] if (b.kind == "deflection" and b.multiplier is not None) else None
    print(f"\n== 5. binding at t_f,min: {b.name} (activity {b.activity:.4f}, peak {b.peak:.4g} {b.unit} at "
          f"t = {b.t_peak:.3f} s); Ipopt multiplier: dt_f/d(limit) = -{b.multiplier:.3g} s per {b.unit}"
          + (f" = -{per_ratio:.3g} s per unit of delta (-{0.01 * per_ratio:.3g} s per % of L)" if per_ratio else ""))
    others = sorted((x for x in r.constraints.rows if x is not b), key=lambda x: -(x.multiplier or 0.0))
    print("  others: " + "; ".join(f"{x.name} activity {x.activity:.3f}, multiplier {x.multiplier:.2g}" for x in others))
    last = ref.steps[-1]
    col_last_s = r.build_seconds + r.solve_seconds
    nominal_mm = 1e3 * cl["nominal"].residual_peak
    print(f"\nt_f,min: collocation {r.tf:.4f} s <= polynomial {poly.tf:.4f} s (gap {poly.tf - r.tf:.4f} s, "
          f"{100 * (poly.tf - r.tf) / poly.tf:.1f} %); the paper's 3 s plan is {'inside' if paper_chk.satisfied else 'outside'} "
          f"the limits; min-time / paper t_f = {r.tf / PAPER_TF:.3f}")
    print(f"collocation {coll_s:.1f} s wall / {coll_cpu:.1f} s CPU (last mesh {col_last_s:.1f} s) vs polynomial "
          f"bisection {poly_s:.1f} s wall / {poly_cpu:.1f} s CPU: ratio {coll_s / poly_s:.2f} "
          f"(wall above CPU means a shared machine)")
    print(json.dumps({
        "tf_min_collocation": r.tf, "tf_min_lower_bound": r.tf_min_lower_bound,
        "starts": [dict(label=st.label, tf=st.tf, status=st.status, verified=st.verified, mesh=st.mesh)
                   for st in r.starts], "start_spread": r.start_spread,
        "tf_min_polynomial": poly.tf, "tf_gap": poly.tf - r.tf,
        "tf_polynomial_infeasible": poly.tf_infeasible, "collocation_verified": bool(r.verified),
        "collocation_s": round(coll_s, 2), "collocation_cpu_s": round(coll_cpu, 2),
        "collocation_last_mesh_s": round(col_last_s, 2), "polynomial_cpu_s": round(poly_cpu, 2),
        "collocation_target_s": TARGET_COLLOCATION_S, "polynomial_s": round(poly_s, 2),
        "collocation_over_polynomial_s": round(coll_s / poly_s, 3),
        "mesh": ref.mesh, "smoothness_weight": r.smoothness_weight, "regularisation": r.regularisation, "mesh_steps": [dict(nfe=s.nfe, tf=s.value, J_recursion=s.J_recursion,
                                              worst_violation=s.worst_violation, accepted=s.accepted) for s in ref.steps],
        "J_recursion": r.J_recursion, "worst_violation": r.constraints.worst_violation,
        "max_violation": r.constraints.max_violation,
        "nominal_residual_mm": nominal_mm, "disturbed_residual_mm": 1e3 * cl["disturbed"].residual_peak,
        "residual_target_mm": TARGET_RESIDUAL_MM, "meets_residual_target": bool(nominal_mm <= TARGET_RESIDUAL_MM),
        "binding_constraint": b.name, "binding_activity": b.activity, "binding_multiplier": b.multiplier,
        "below_paper_tf": bool(r.tf < PAPER_TF), "paper_plan_inside_limits": bool(paper_chk.satisfied),
        "paper_plan_peak_deflection_ratio": LIMITS.deflection_ratio * max(r_.activity for r_ in paper_chk.rows
                                                                           if r_.kind == "deflection"),
        "limits": {"u_max": LIMITS.u_max, "du_max": LIMITS.du_max, "deflection_ratio": LIMITS.deflection_ratio},
        "last_step_seconds": last.seconds,
    }))


if __name__ == "__main__":
    main()
