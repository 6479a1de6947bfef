"""Planner benchmark and evidence (Sec. 3.3, Eq. 14-16): Table-1 arm, (0, 0) -> (pi/2, pi/2), t_f = 3 s.

Prints
  1. Nelder-Mead (the paper's method) at m = 5 to J <= 1e-6 J_quintic: wall time and recursions, against
     a naive baseline timed in the same process (Nelder-Mead on the raw B with scipy's default simplex)
     and against Gauss-Newton least squares;
  2. the Pyomo collocation of the same problem: build + solve time, Ipopt iterations;
  3. the well-posed cross-check on J~ = J + Sec. 4.2 torque term (u_max = (20, 2) N m) at m = 5 and the
     refinement table (nfe = 10, 20, 40), plus the isolated m = 1 optimum of plain J (nfe up to 80);
  4. Radau against Gauss-Legendre on the same mesh (why Legendre is the default);
  5. the m-table: J of the quintic, of the optimal polynomial (Nelder-Mead, least squares) and of the
     collocation for m in {1, 2, 3, 5, 7}, and the free-trajectory bound (plain J and J~).
Last line: one JSON object.
"""

from __future__ import annotations

import json
import time

import numpy as np
import scipy.optimize as so

from flexopt.model.dynamics import ArmModel
from flexopt.model.links import table1
from flexopt.planners import CollocationPlanProblem, FreeTrajectoryProblem, OptimalPlanProblem

TH0 = np.zeros(2)
THF = np.full(2, np.pi / 2)
TF = 3.0
UMAX = np.array([20.0, 2.0])
TORQUE = dict(torque_weight=1.0, u_max=UMAX)
NM_TARGET_S = 20.0
PYOMO_TARGET_S = 30.0
T_GRID = np.linspace(0.0, TF, 601)


def dev(a, b) -> float:
    """max |theta_a(t) - theta_b(t)| over the motion (rad)."""
    return float(np.abs(a.trajectory(T_GRID) - b.trajectory(T_GRID)).max())


def warm_up(model):
    p = OptimalPlanProblem(model, TH0, THF, TF, 1)
    p.solve("least-squares")
    CollocationPlanProblem(model, TH0, THF, TF, 1, nfe=4).solve()


def naive_nelder_mead(prob, target, max_rec):
    """Baseline: scipy Nelder-Mead on the raw B (default initial simplex), same target, capped."""
    n0 = prob.n_recursions
    best = [np.inf]

    class Done(Exception):
        pass

    def f(b):
        v = prob.cost(b.reshape(prob.shape))
        best[0] = min(best[0], v)
        if v <= target or prob.n_recursions - n0 >= max_rec:
            raise Done
        return v

    t = time.perf_counter()
    try:
        so.minimize(f, np.zeros(prob.shape).ravel(), method="Nelder-Mead",
                    options={"adaptive": True, "maxfev": 10**9, "maxiter": 10**9})
    except Done:
        pass
    return time.perf_counter() - t, prob.n_recursions - n0, best[0]


def section_nm(model):
    prob = OptimalPlanProblem(model, TH0, THF, TF, 5)
    Jq = prob.quintic.J
    target = 1e-6 * Jq
    nm = prob.solve("nelder-mead", target=target)
    ls = OptimalPlanProblem(model, TH0, THF, TF, 5).solve("least-squares", target=target)
    lb = OptimalPlanProblem(model, TH0, THF, TF, 5).solve("l-bfgs-b", target=target)
    sq = OptimalPlanProblem(model, TH0, THF, TF, 5).solve("slsqp", target=target)
    base_s, base_rec, base_J = naive_nelder_mead(OptimalPlanProblem(model, TH0, THF, TF, 5), target,
                                                 max_rec=3 * nm.n_recursions)
    rec_ms = 1e3 * nm.seconds / max(nm.n_recursions, 1)
    print("== 1. shooting, m = 5, target J <= 1e-6 J_quintic "
          f"(J_quintic = {Jq:.6g}, target {target:.3g})")
    print(f"{'method':<34}{'status':<16}{'J':>12}{'J/J_q':>11}{'iter':>7}{'recursions':>12}{'s':>8}")
    for name, r in (("nelder-mead (paper; orthonormal)", nm), ("l-bfgs-b (FD gradient)", lb),
                    ("slsqp (FD gradient)", sq), ("least-squares (Gauss-Newton, FD)", ls)):
        print(f"{name:<34}{r.status:<16}{r.J:12.4e}{r.ratio:11.3e}{r.iterations:7d}{r.n_recursions:12d}{r.seconds:8.2f}")
    reached = base_J <= target
    print(f"{'baseline: nelder-mead on raw B':<34}{'target_reached' if reached else 'capped':<16}"
          f"{base_J:12.4e}{base_J / Jq:11.3e}{'':>7}{base_rec:12d}{base_s:8.2f}")
    print(f"  {rec_ms:.2f} ms per recursion inside Nelder-Mead; "
          f"NM recursions vs baseline: {base_rec / nm.n_recursions:.1f}x "
          f"({'baseline reached the target' if reached else f'baseline capped at {base_rec} recursions, J/J_q = {base_J / Jq:.2e}'}); "
          f"least squares needs {nm.n_recursions / max(ls.n_recursions, 1):.0f}x fewer recursions than NM")
    return prob, nm, ls, dict(base_s=base_s, base_rec=base_rec, base_J=base_J, reached=reached)


def section_pyomo(model, nm):
    print("\n== 2. collocation (pyomo.dae + Ipopt), m = 5, plain J, Gauss-Legendre ncp = 3")
    print(f"{'init':<10}{'nfe':>5}{'status':>10}{'iter':>6}{'build s':>9}{'solve s':>9}"
          f"{'J colloc':>12}{'J recursion':>13}{'J_rec/J_q':>11}{'dev rad':>9}")
    out = {}
    for init, name in ((None, "quintic"), (nm, "shooting")):
        c = CollocationPlanProblem(model, TH0, THF, TF, 5, nfe=40).solve(init=init)
        out[name] = c
        print(f"{name:<10}{c.nfe:5d}{c.status:>10}{c.iterations or 0:6d}{c.build_seconds:9.2f}{c.solve_seconds:9.2f}"
              f"{c.J:12.3e}{c.J_recursion:13.3e}{c.J_recursion / nm.J_quintic:11.2e}{dev(c, nm):9.3f}")
    print("  (m >= 4: 10 coefficients for 8 initial elastic conditions, J* = 0 on a manifold: the two methods"
          " reach different zero-J trajectories; the agreement test is the torque-penalised problem below)")
    return out["quintic"]


def section_cross_check(model):
    print("\n== 3a. well-posed cross-check: J~ = J + (1/tf) int sum (u/u_max)^2, u_max = (20, 2) N m, m = 5")
    prob = OptimalPlanProblem(model, TH0, THF, TF, 5, **TORQUE)
    nm = prob.solve("nelder-mead")
    ls = OptimalPlanProblem(model, TH0, THF, TF, 5, **TORQUE).solve("least-squares")
    best = nm if nm.J_tilde <= ls.J_tilde else ls
    print(f"  shooting NM: J~ = {nm.J_tilde:.8f} (J {nm.J:.4e}, torque {nm.torque_term:.5f}), "
          f"{nm.n_recursions} recursions, {nm.seconds:.1f} s")
    print(f"  shooting LS: J~ = {ls.J_tilde:.8f}, {ls.n_recursions} recursions, {ls.seconds:.1f} s; "
          f"quintic J~ = {nm.J_tilde_quintic:.5f}; NM/LS trajectories differ by {dev(nm, ls):.2e} rad")
    print(f"{'nfe':>5}{'status':>10}{'iter':>6}{'J~ colloc':>14}{'rel gap':>11}{'J~ rec(B_c)':>14}"
          f"{'beta rel diff':>15}{'dev rad':>10}{'s':>7}")
    gaps = {}
    beta_s = prob.to_beta(best.B)
    for nfe in (10, 20, 40):
        c = CollocationPlanProblem(model, TH0, THF, TF, 5, nfe=nfe, **TORQUE).solve(init=None)
        g = abs(c.J_tilde - best.J_tilde) / best.J_tilde
        gaps[nfe] = g
        db = float(np.abs(prob.to_beta(c.B) - beta_s).max() / np.abs(beta_s).max())
        print(f"{nfe:5d}{c.status:>10}{c.iterations or 0:6d}{c.J_tilde:14.8f}{g:11.2e}{c.J_tilde_recursion:14.8f}"
              f"{db:15.2e}{dev(c, best):10.2e}{c.build_seconds + c.solve_seconds:7.1f}")
    print("== 3b. isolated optimum of plain J at m = 1 (2 coefficients, J* > 0), collocation from the shooting optimum")
    s1 = OptimalPlanProblem(model, TH0, THF, TF, 1).solve("nelder-mead")
    print(f"  shooting NM: J = {s1.J:.8e}, {s1.n_recursions} recursions")
    print(f"{'nfe':>5}{'status':>10}{'J colloc':>16}{'rel gap':>11}{'J rec(B_c)':>16}{'dev rad':>10}")
    gaps1 = {}
    for nfe in (10, 20, 40, 80):
        c = CollocationPlanProblem(model, TH0, THF, TF, 1, nfe=nfe).solve(init=s1)
        gaps1[nfe] = abs(c.J - s1.J) / s1.J
        print(f"{nfe:5d}{c.status:>10}{c.J:16.8e}{gaps1[nfe]:11.2e}{c.J_recursion:16.8e}{dev(c, s1):10.2e}")
    cq = CollocationPlanProblem(model, TH0, THF, TF, 1, nfe=40).solve()
    print(f"  from the quintic instead, nfe = 40 finds another local minimum: J = {cq.J:.5e} "
          f"(recursion {cq.J_recursion:.5e}), {dev(cq, s1):.2f} rad away")
    return best, gaps, gaps1


def section_schemes(model):
    print("\n== 4. Radau vs Gauss-Legendre, m = 2, plain J, from the quintic "
          "(shooting optimum J = 2.61e-6; columns: collocation J and the recursion's J of its B)")
    s = OptimalPlanProblem(model, TH0, THF, TF, 2).solve("least-squares")
    print(f"  shooting: J = {s.J:.4e}")
    print(f"{'scheme':<20}{'nfe':>5}{'status':>10}{'J colloc':>12}{'J rec(B_c)':>12}{'s':>7}")
    for scheme in ("LAGRANGE-RADAU", "LAGRANGE-LEGENDRE"):
        for nfe in (20, 40):
            c = CollocationPlanProblem(model, TH0, THF, TF, 2, nfe=nfe, scheme=scheme).solve()
            print(f"{scheme:<20}{nfe:5d}{c.status:>10}{c.J:12.3e}{c.J_recursion:12.3e}"
                  f"{c.build_seconds + c.solve_seconds:7.1f}")


def section_m_table(model):
    print("\n== 5. m-table, plain J (Fig. 18); collocation nfe = 40 warm-started from NM and from the quintic;"
          " free trajectory nfe = 40, jerk_weight 1e-4")
    print(f"{'m':>3}{'J quintic':>11}{'J NM':>11}{'J_NM/J_q':>10}{'NM rec':>8}{'NM s':>6}{'J LS':>11}"
          f"{'J col(NM)':>11}{'J rec':>10}{'J col(q)':>10}{'J rec':>10}{'best/J_q':>10}{'dev m=5':>9}")
    rows = {}
    res = {}
    for m in (1, 2, 3, 5, 7):
        r = OptimalPlanProblem(model, TH0, THF, TF, m).solve("nelder-mead", maxiter=20000)
        ls = OptimalPlanProblem(model, TH0, THF, TF, m).solve("least-squares")
        cw = CollocationPlanProblem(model, TH0, THF, TF, m, nfe=40).solve(init=r)
        cq = CollocationPlanProblem(model, TH0, THF, TF, m, nfe=40).solve()
        res[m] = (r, ls, cw, cq)
    for m, (r, ls, cw, cq) in res.items():
        best = min(r.J, ls.J, cw.J_recursion, cq.J_recursion)
        rows[m] = dict(J_nm=r.J, ratio_nm=r.ratio, J_ls=ls.J, J_col=cw.J, J_col_rec=cw.J_recursion, J_col_q=cq.J,
                       J_col_q_rec=cq.J_recursion, best=best, nm_recursions=r.n_recursions, nm_seconds=r.seconds)
        print(f"{m:3d}{r.J_quintic:11.4e}{r.J:11.3e}{r.ratio:10.2e}{r.n_recursions:8d}{r.seconds:6.1f}{ls.J:11.3e}"
              f"{cw.J:11.3e}{cw.J_recursion:10.2e}{cq.J:10.2e}{cq.J_recursion:10.2e}{best / r.J_quintic:10.2e}"
              f"{dev(r, res[5][0]):9.3f}")
    print("  (J rec: the recursion's J of the collocation's B; best: the lowest J by recursion among the four."
          " m = 1, 2 have isolated optima found by all; m >= 3 is numerically zero and ill-conditioned"
          " (Jacobian singular values down to ~1e-5 at m = 3), so optimisers stop at different tiny J)")
    free = FreeTrajectoryProblem(model, TH0, THF, TF, nfe=40).solve(reference=res[2][0])
    print(f"  free trajectory (plain J): J colloc {free.J:.3e}, J recursion {free.J_recursion:.3e}, "
          f"R = {free.regularisation:.3f}; regularised bound gap to m = 2: {free.gap.gap:.3e} (>= 0 expected; "
          f"eps R = {free.epsilon * free.regularisation:.2e} dominates J here)")
    fr = FreeTrajectoryProblem(model, TH0, THF, TF, nfe=40, **TORQUE)
    ps = {m: OptimalPlanProblem(model, TH0, THF, TF, m, **TORQUE).solve("least-squares") for m in (1, 3, 5, 7)}
    ft = fr.solve(reference=ps[5])
    print(f"  free trajectory (J~, u_max = (20, 2)): J~ colloc {ft.J_tilde:.5f}, recursion {ft.J_tilde_recursion:.5f}, "
          f"R = {ft.regularisation:.1f}, eps = {ft.epsilon:.2e}, {ft.solve_seconds:.1f} s")
    for m, p in ps.items():
        g = fr.gap(ft, p)
        print(f"    m = {m}: polynomial J~ = {p.J_tilde:.5f} (J {p.J:.2e}), bound gap {g.gap:.5f} "
              f"({100 * g.relative_gap:.1f} %), trajectory {dev(p, ps[7]):.3f} rad from m = 7")
    return rows, free, ft


def main():
    model = ArmModel(table1())
    warm_up(model)
    t_all = time.perf_counter()
    prob, nm, ls, base = section_nm(model)
    col = section_pyomo(model, nm)
    best, gaps, gaps1 = section_cross_check(model)
    section_schemes(model)
    rows, free, ft = section_m_table(model)
    total = time.perf_counter() - t_all
    pyomo_s = col.build_seconds + col.solve_seconds
    print(f"\nbench total {total:.0f} s")
    print(json.dumps({
        "nm_seconds": round(nm.seconds, 3), "nm_recursions": int(nm.n_recursions), "nm_status": nm.status,
        "nm_J_ratio": nm.ratio, "nm_target_s": NM_TARGET_S, "nm_meets_target": bool(nm.success and nm.seconds < NM_TARGET_S),
        "baseline_raw_nm_seconds": round(base["base_s"], 3), "baseline_raw_nm_recursions": int(base["base_rec"]),
        "baseline_reached_target": bool(base["reached"]),
        "baseline_over_nm_recursions": round(base["base_rec"] / max(nm.n_recursions, 1), 2),
        "least_squares_recursions": int(ls.n_recursions), "least_squares_seconds": round(ls.seconds, 3),
        "pyomo_build_s": round(col.build_seconds, 3), "pyomo_solve_s": round(col.solve_seconds, 3),
        "pyomo_iterations": col.iterations, "pyomo_status": col.status,
        "pyomo_J_recursion_ratio": col.J_recursion / nm.J_quintic, "pyomo_target_s": PYOMO_TARGET_S,
        "pyomo_meets_target": bool(col.success and pyomo_s < PYOMO_TARGET_S),
        "J_tilde_shooting": best.J_tilde, "J_tilde_rel_gap": {str(k): v for k, v in gaps.items()},
        "J_m1_rel_gap": {str(k): v for k, v in gaps1.items()},
        "m_table": {str(k): v for k, v in rows.items()}, "free_J_recursion": free.J_recursion,
        "free_J_tilde_recursion": ft.J_tilde_recursion, "J_quintic": nm.J_quintic,
    }))


if __name__ == "__main__":
    main()
