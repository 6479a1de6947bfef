"""Benchmark of the robustness analysis (issue 9): closed-loop runs per core, a 1000-plant Monte Carlo, scipy ratio.

The paper's run: Table-1 arm, quintic Theta (0, 0) -> (pi/2, pi/2), t_f = 5 s planned once
by ``backward_recursion``, t_after = 2 s (7 s, 3501 samples), 2 ms zero-order hold,
``ConstantGain.paper()``, on a perturbed plant.

* runs_per_s_per_core: ``ClosedLoop.summary`` on ``Perturbation.paper()`` (the path every
  sensitivity point and Monte Carlo plant takes), CPU time of this thread, median of REPS;
* sensitivity: one 41-point EI curve of the plan against the rigid reference
  (:func:`flexopt.simulation.sensitivity_curve`), serially: wall time per point;
* monte_carlo_1000_s: 1000 plants drawn by :func:`flexopt.simulation.robustness.draw_plants`
  (EI x U(0.8, 1.2) and tip masses x N(1, 0.05) per link, payload + U(0, 0.05) kg,
  damping U(0, 0.01), joint errors U(-0.01, 0.01) rad, the paper's dq0 and noise, one noise
  seed each) on 2 worker processes in chunks of 25 (``closed_loop_bench._timed_chunk``:
  ``summarise_plants`` per chunk, with the worker's pid and CPU seconds; the pool is forked after
  the loop is compiled and warmed, and warmed itself: compile excluded).  Wall time, and the
  CPU time of the busier worker (what the wall time is on 2 free cores);
* speedup_vs_scipy: the same sampled loop with ``scipy.integrate.solve_ivp`` per sample
  interval (``closed_loop_bench.scipy_simulate``), CPU time, this process.

Helpers come from ``bench/closed_loop_bench.py``.  Per-run figures are CPU times (a shared
machine's other processes do not count); the ratios are measured in this process.  The last
line is one JSON object.
"""

from __future__ import annotations

import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # per-core figures (before numpy is imported)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import multiprocessing  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402

import numpy as np  # noqa: E402

import closed_loop_bench as clb  # noqa: E402
from flexopt.control import ConstantGain, backward_recursion  # noqa: E402
from flexopt.model.dynamics import ArmModel  # noqa: E402
from flexopt.model.links import table1  # noqa: E402
from flexopt.simulation import (ClosedLoop, Distribution, MonteCarloResult, Perturbation, PlantRuns,  # noqa: E402
                                SimulationOptions, rigid_desired, sensitivity_curve)
from flexopt.simulation.robustness import draw_plants  # noqa: E402
from flexopt.trajectories import quintic  # noqa: E402

THETA0, THETAF = [0.0, 0.0], [math.pi / 2, math.pi / 2]
REPS = 15
TARGET_RUNS_PER_S = 25.0
TARGET_MC_S = 25.0

DISTRIBUTIONS = {
    "EI_scale": Distribution("uniform", 0.8, 1.2),
    "m_tip_scale[1]": Distribution("normal", mean=1.0, std=0.05),
    "m_tip_scale[2]": Distribution("normal", mean=1.0, std=0.05),
    "payload_mass": Distribution("uniform", 0.0, 0.05),
    "plant_damping": Distribution("uniform", 0.0, 0.01),
    "dtheta0": Distribution("uniform", -0.01, 0.01),
    "dq0_first_mode": 1e-3,
    "noise": 1.6e-5,
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=REPS)
    ap.add_argument("--mc", type=int, default=1000, help="Monte Carlo plants on 2 processes")
    ap.add_argument("--curve-points", type=int, default=41)
    args = ap.parse_args()

    model = ArmModel(table1())
    gain, opts, pert = ConstantGain.paper(), SimulationOptions(), Perturbation.paper()
    traj = quintic(THETA0, THETAF, 5.0)
    rec = backward_recursion(model, traj)
    t = time.perf_counter()
    loop = ClosedLoop(rec, gain, opts)
    reference = ClosedLoop(rigid_desired(model, traj), gain, opts)
    loop.summary(model, pert)
    reference.summary(model, pert)
    print(f"compile + first runs: {time.perf_counter() - t:.1f} s")

    # -- runs per second per core (CPU time of this thread)
    cpu, wall = [], []
    for _ in range(args.reps):
        w, s = time.perf_counter(), time.thread_time()
        summ = loop.summary(model, pert)
        cpu.append(time.thread_time() - s)
        wall.append(time.perf_counter() - w)
    run_ms = clb._median_ms(cpu)
    print(f"ClosedLoop.summary on the paper's disturbed plant: {run_ms:.1f} ms CPU (median of {args.reps}; wall "
          f"{clb._median_ms(wall):.1f} ms; load {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores); "
          f"residual peak {1e3 * summ.metrics.residual_peak:.3f} mm")

    # -- scipy, same process
    s = time.thread_time()
    sp_peak, sp_nfev = clb.scipy_simulate(model, rec, gain, opts, pert)
    scipy_ms = 1e3 * (time.thread_time() - s)
    sp_diff = float(np.max(np.abs(sp_peak - summ.metrics.residual_peak_tip)))
    print(f"scipy solve_ivp per sample: {scipy_ms:.0f} ms CPU, {sp_nfev} RHS; residual peak differs by {sp_diff:.2g} m;"
          f" speed-up {scipy_ms / run_ms:.0f}x")

    # -- one 41-point sensitivity curve against the reference, serially
    w, s = time.perf_counter(), time.process_time()
    curve = sensitivity_curve(loop, model, "EI_scale", reference=reference, points=args.curve_points)
    curve_wall, curve_cpu = time.perf_counter() - w, time.process_time() - s
    n_curve = 2 * curve.n_plants
    print(f"EI sensitivity curve, {curve.n_plants} points x (plan + reference): {curve_wall:.1f} s wall, "
          f"{curve_cpu:.1f} s CPU ({1e3 * curve_cpu / n_curve:.1f} ms CPU per run); residual at nominal "
          f"{1e3 * curve.at_nominal()[0]:.3f} mm = {curve.at_nominal()[1]:.3g} % of the reference; "
          f"5 % width {curve.width():.3g}")

    # -- Monte Carlo on 2 processes (compile excluded: forked after the warm-up, workers warmed)
    perts, draws = draw_plants(DISTRIBUTIONS, args.mc, 2024, model.arm)
    ctx = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        list(pool.map(clb._timed_chunk, clb._chunks(loop, model, perts[:4], 2)))  # warm both workers
        w = time.perf_counter()
        parts = list(pool.map(clb._timed_chunk, clb._chunks(loop, model, perts, 25)))
        mc_s = time.perf_counter() - w
    worker_cpu: dict = {}
    for pid, sec, _ in parts:
        worker_cpu[pid] = worker_cpu.get(pid, 0.0) + sec
    mc_cpu_s = max(worker_cpu.values())
    runs = PlantRuns.from_summaries([r for part in parts for r in part[2]])
    mc = MonteCarloResult(runs, None, tolerance_m=5e-3, draws=draws)
    st = mc.summary()
    print(f"Monte Carlo: {args.mc} plants on 2 processes {mc_s:.1f} s wall ({args.mc / mc_s:.1f} runs/s); CPU per "
          f"worker {', '.join(f'{v:.1f}' for v in worker_cpu.values())} s (busier {mc_cpu_s:.1f} s = the wall time on "
          f"2 free cores); outcomes {mc.outcomes}; residual median {st['median_mm']:.2f} mm, p90 {st['p90_mm']:.2f}, "
          f"p99 {st['p99_mm']:.2f}, max {st['max_mm']:.2f}; > 5 mm: {st['fraction_above_abs']:.3f}")

    runs_per_s = 1e3 / run_ms
    mc_1000 = mc_s * 1000 / args.mc
    mc_1000_cpu = mc_cpu_s * 1000 / args.mc
    out = {
        "runs_per_s_per_core": round(runs_per_s, 2),
        "run_ms_cpu": round(run_ms, 2),
        "run_ms_wall": round(clb._median_ms(wall), 2),
        "monte_carlo_1000_s": round(mc_1000, 2),
        "monte_carlo_1000_cpu_s_busier_worker": round(mc_1000_cpu, 2),
        "monte_carlo_worker_cpu_s": [round(v, 2) for v in worker_cpu.values()],
        "monte_carlo_n": args.mc,
        "monte_carlo_outcomes": mc.outcomes,
        "monte_carlo_p90_mm": round(st["p90_mm"], 4),
        "sensitivity_curve_points": curve.n_plants,
        "sensitivity_curve_s": round(curve_wall, 2),
        "sensitivity_curve_cpu_ms_per_run": round(1e3 * curve_cpu / n_curve, 2),
        "speedup_vs_scipy": round(scipy_ms / run_ms, 1),
        "scipy_ms": round(scipy_ms, 1),
        "scipy_residual_peak_diff_m": sp_diff,
        "load_average": round(os.getloadavg()[0], 2),
        "target_runs_per_s": TARGET_RUNS_PER_S,
        "target_mc_1000_s": TARGET_MC_S,
        "meets_runs_target": bool(runs_per_s >= TARGET_RUNS_PER_S),
        "meets_mc_target": bool(mc_1000 <= TARGET_MC_S),
        "meets_mc_target_cpu": bool(mc_1000_cpu <= TARGET_MC_S),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
