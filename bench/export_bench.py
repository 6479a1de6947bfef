"""Export: how accurate the stored reference must be, what it costs to store, and sampling it against recomputing.

For the paper's arm (Table 1, 2 modes per link) and two plans (the quintic at t_f = 5 s and the optimal m = 5
polynomial at t_f = 3 s), the ReferenceFit of u_ff (Eq. 10) and the desired tip deflections is built at three
tolerances.  For each: nodes, JSON size, the dense error against the recursion (60 001 points), and the round trip:
the closed loop (paper gains, 1 ms zero-order hold, nominal and the paper's disturbed plant) on the exported 1 kHz
samples against the closed loop on the recursion itself (relative difference of the residual tip peak).  Baseline
representation: the recursion's own dense DOP853 solution (t nodes + 7th-order coefficients), which would need
Eq. (10) evaluated again at export time.  Speed: sampling the stored fit at 1 kHz against recomputing it
(backward recursion + Eq. (10) at every sample), measured in this process.

Last line: one JSON object.
"""

from __future__ import annotations

import json
import time

import numpy as np

from flexopt.control import ConstantGain, backward_recursion
from flexopt.control.reference import REFERENCE_TOL, ReferenceFit, fit_reference
from flexopt.model import ArmModel, table1
from flexopt.planners import plan_optimal
from flexopt.simulation import Perturbation, SimulationOptions, simulate
from flexopt.simulation.replay import ReplaySource
from flexopt.trajectories import quintic

RATE = 1000.0
TOLS = (1e-4, 1e-6, 1e-8)


def _best_of(fn, k=3):
    best = np.inf
    for _ in range(k):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    model = ArmModel(table1())
    th0, thf = [0.0, 0.0], [np.pi / 2, np.pi / 2]
    plans = {"quintic-tf5": quintic(th0, thf, 5.0),
             "optimal-m5-tf3": plan_optimal(model, th0, thf, tf=3.0, m=5, target=1e-6 * 0.3344).trajectory}
    opts = SimulationOptions(sample_period=1.0 / RATE, t_after=2.0)
    gain = ConstantGain.paper()
    plants = {"nominal": None, "disturbed": Perturbation.paper(seed=1)}
    rows, out = [], {}
    for pname, traj in plans.items():
        rec = backward_recursion(model, traj)
        dense_floats = rec.solution.t_nodes.size + rec.solution.dense_coeffs.size
        tt = np.linspace(traj.t0, traj.tf, 60001)
        d = rec.desired(tt)
        truth = np.hstack([d.u_ff, model.tip_deflection(d.Q)])
        scale = np.max(np.abs(truth), axis=0)
        stored = {k: simulate(model, rec, gain, opts, p).metrics.residual_peak for k, p in plants.items()}
        t = traj.t0 + np.arange(int(np.ceil((traj.tf - traj.t0) * RATE - 1e-9)) + 1) / RATE
        s = traj.evaluate(t)
        for tol in TOLS:
            fit = ReferenceFit.from_data(json.loads(json.dumps(fit_reference(rec, model.tip_deflection, tol).to_data())))
            kb = len(json.dumps(fit.to_data(), separators=(",", ":"))) / 1e3
            u, w = fit.evaluate(tt)
            dense_err = float(np.max(np.abs(np.hstack([u, w]) - truth) / scale))
            src = ReplaySource(traj.t0, traj.tf, RATE, s.theta, s.dtheta, fit.evaluate(t)[0], model.ne)
            diffs = {k: abs(simulate(model, src, gain, opts, p).metrics.residual_peak - stored[k]) / stored[k]
                     for k, p in plants.items()}
            rows.append((pname, tol, fit.n_nodes, kb, fit.max_rel_error, dense_err, diffs["nominal"],
                         diffs["disturbed"]))
        fit = fit_reference(rec, model.tip_deflection)
        t_stored = _best_of(lambda: (fit.evaluate(t), fit.derivative(t)))
        t_recompute = _best_of(lambda: (lambda r: (r.desired(t), fit_reference(r, model.tip_deflection)))(
            backward_recursion(model, traj)), k=2)
        out[pname] = {"dense_solution_floats": int(dense_floats), "stored_nodes": fit.n_nodes,
                      "stored_floats": fit.n_nodes * 2 * model.n, "sample_stored_s": t_stored,
                      "recompute_s": t_recompute, "speedup": t_recompute / t_stored,
                      "residual_nominal_m": stored["nominal"], "residual_disturbed_m": stored["disturbed"]}
    print("plan            tol     nodes  JSON kB  midpoint err  dense err  round trip |dr|/r nominal  disturbed")
    for r in rows:
        print(f"{r[0]:15s} {r[1]:6.0e} {r[2]:6d} {r[3]:8.1f} {r[4]:12.2e} {r[5]:10.2e} {r[6]:22.2e} {r[7]:10.2e}")
    for pname, o in out.items():
        print(f"{pname}: dense DOP853 solution {o['dense_solution_floats']} floats vs stored fit "
              f"{o['stored_floats']} floats; sampling the stored fit at 1 kHz {o['sample_stored_s'] * 1e3:.1f} ms vs "
              f"recomputing {o['recompute_s'] * 1e3:.0f} ms (x{o['speedup']:.0f})")
    worst = max(max(r[6], r[7]) for r in rows if r[1] == REFERENCE_TOL)
    print(json.dumps({"bench": "export", "rate_hz": RATE, "default_tol": REFERENCE_TOL,
                      "worst_round_trip_rel_diff_at_default_tol": worst, "target": 0.01,
                      "rows": [dict(zip(("plan", "tol", "nodes", "json_kb", "midpoint_err", "dense_err",
                                         "rt_nominal", "rt_disturbed"), r)) for r in rows], "plans": out}))


if __name__ == "__main__":
    main()
