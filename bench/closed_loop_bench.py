"""Benchmark: closed-loop runs per second and a 1000-plant Monte Carlo (issue 10 part 4, issue 9 speed).

The paper's run: Table-1 arm, quintic Theta (0, 0) -> (pi/2, pi/2) with t_f = 5 s,
planned ONCE on the nominal model by ``backward_recursion``, t_after = 2 s (7 s,
3501 samples), 2 ms zero-order hold, ``ConstantGain.paper()``, on the plant
``Perturbation.paper()`` (m_tip +10 %, EI -20 %, initial errors, noise).

Measured in this process, interleaved, median of REPS runs each:

* before: the start commit's ``simulate`` path (8f1537b), reproduced here: its
  sample loop (verbatim below: ``dop853_advance`` on ``kernels.plant_rhs``), a
  fresh ``ArmModel`` of the perturbed arm per run (with the Gauss-Legendre
  nodes its mode code recomputed per link), the desired source sampled per
  run, the 5-point sampled-loop check point by point, the metrics;
* after: ``simulate()`` (series and metrics) and ``ClosedLoop.summary()``
  (metrics only, the Monte Carlo path); runs_per_s_per_core is the latter;
* scipy: the same sampled loop with ``scipy.integrate.solve_ivp(DOP853)``
  per sample interval on the compiled plant RHS called from Python (1 run);
* the largest differences of states and residuals between the old and the
  new loop on the paper's cases (nominal and disturbed plant, t_f = 5 and 3 s);
* mc: 1000 perturbed plants (EI x U(0.8, 1.2), tip masses x U(0.9, 1.1),
  joint errors U(-0.01, 0.01), the paper's dq0 and noise, one seed each) on 2
  worker processes (``summarise_plants`` on chunks of 25 through
  ``ProcessPoolExecutor.map``, as ``run_plants`` does; the pool is forked
  after the loop is compiled and warmed: compile excluded),
  and 100 of them serially for the ratio.

BLAS runs single-threaded (OPENBLAS_NUM_THREADS / OMP_NUM_THREADS = 1 unless
set): the figures are per core, and two workers must not oversubscribe 2 cores.
Per-run times are CPU time of the running thread (``time.thread_time``), so
that other processes on a shared machine do not count (the wall-clock
medians are printed too); the Monte Carlo reports its wall time and the
CPU time of its busier worker (what the wall time is on 2 free cores).

``--start-commit REV`` also times the real ``simulate`` at REV in a temporary
git worktree (a separate process: a cross-check of the "before" replica only).
Absolute figures depend on the machine's load; the ratios do not.  The last
line is one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # per-core figures (before numpy is imported)

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import multiprocessing  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from flexopt.control import ConstantGain, backward_recursion  # noqa: E402
from flexopt.model.dynamics import ArmModel  # noqa: E402
from flexopt.model.links import table1  # noqa: E402
from flexopt.numerics.ode import dop853_advance  # noqa: E402
from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions, simulate, summarise_plants  # noqa: E402
from flexopt.simulation import compiled as clc  # noqa: E402
from flexopt.simulation import loop as cl  # noqa: E402
from flexopt.simulation.stability import sampled_closed_loop  # noqa: E402
from flexopt.trajectories import quintic  # noqa: E402

THETA0, THETAF = [0.0, 0.0], [math.pi / 2, math.pi / 2]
REPS = 15
TARGET_RUNS_PER_S = 25.0
TARGET_MC_S = 25.0
START_COMMIT = "8f1537b"


# ---------------------------------------------------------------------------- the old path (8f1537b)
_OLD_LOOPS: dict = {}


def old_zoh_loop(model: ArmModel):
    """The start commit's compiled sample loop, verbatim (dop853_advance on kernels.plant_rhs)."""
    key = model.kernels.key
    if key in _OLD_LOOPS:
        return _OLD_LOOPS[key]
    rhs = model.kernels.plant_rhs
    n, N = model.n, model.N
    _measure_angle, _filtered_difference = clc.measure_angle, clc.filtered_difference

    @numba.njit
    def loop(t0, Ts, y0, thd, dthd, uff, Kp, Kd, nth, ndth, ulim, qstep, difference, alpha,
             p, K, D, rtol, atol, max_norm):
        ns = thd.shape[0]
        Y = np.zeros((ns, 2 * N))
        U = np.zeros((ns, n))
        TM = np.zeros((ns, n))
        VM = np.zeros((ns, n))
        u = np.zeros(n)
        prev = np.zeros(n)
        vf = np.zeros(n)
        args = (u, p, K, D)
        y = y0.copy()
        h = 0.0
        status = 0
        k_last = ns - 1
        n_rhs = 0
        n_steps = 0
        n_sat = 0
        for k in range(ns):
            for i in range(2 * N):
                Y[k, i] = y[i]
            for j in range(n):
                th_m = _measure_angle(y[j], nth[k, j], qstep[j])
                if difference:
                    if k == 0:
                        prev[j] = th_m
                    vf[j] = _filtered_difference(th_m, prev[j], vf[j], alpha, Ts)
                    prev[j] = th_m
                    v_m = vf[j] + ndth[k, j]
                else:
                    v_m = y[N + j] + ndth[k, j]
                TM[k, j] = th_m
                VM[k, j] = v_m
                v = uff[k, j] + Kp[k, j] * (thd[k, j] - th_m) + Kd[k, j] * (dthd[k, j] - v_m)
                if abs(v) > ulim[j]:
                    v = ulim[j] if v > 0 else -ulim[j]
                    n_sat += 1
                u[j] = v
                U[k, j] = v
            if k == ns - 1:
                break
            st, y_new, h, nr, nst = dop853_advance(rhs, t0 + k * Ts, t0 + (k + 1) * Ts, y, args,
                                                   rtol, atol, h)
            n_rhs += nr
            n_steps += nst
            if st != 0:
                status = 10 + st
                k_last = k
                break
            big = 0.0
            for i in range(2 * N):
                a = abs(y_new[i])
                if not (a <= big):
                    big = a
            if not (big <= max_norm):
                status = 2
                k_last = k
                break
            y = y_new
        return status, k_last, Y, U, TM, VM, n_rhs, n_steps, n_sat

    _OLD_LOOPS[key] = loop
    return loop


def old_simulate(model, source, gain, options, pert, parts=None):
    """The start commit's simulate() with a sampled controller, step by step (``parts``: seconds per stage)."""
    clock = time.thread_time
    t_a = clock()
    plant = model
    if pert.changes_parameters:
        arm = pert.apply(model.arm)
        for _ in arm.links:  # the old clamped_modes computed leggauss(200) for every link
            np.polynomial.legendre.leggauss(200)
        plant = ArmModel(arm)
    t_b = clock()
    n, N = plant.n, plant.N
    t0, tf = float(source.t0), float(source.tf)
    theta_f = np.asarray(source.trajectory(tf), float).reshape(-1)
    err = pert.initial_error(plant)
    Ts = options.sample_period
    t = cl.sample_grid(t0, tf + options.t_after, Ts)
    d = source.desired(t)
    thd = np.array(d.theta, dtype=float, order="C").reshape(t.size, n)
    dthd = np.array(d.dtheta, dtype=float, order="C").reshape(t.size, n)
    uff = np.array(d.u_ff, dtype=float, order="C").reshape(t.size, n)
    Q_d = np.asarray(d.Q, float).reshape(t.size, -1)
    Kp, Kd = cl.gain_samples(gain, t, n)
    noise = pert.noise(t.size, n)
    y0 = np.zeros(2 * N)
    y0[:n] = thd[0] + err.dtheta0
    y0[n:N] = err.dq0
    loop = old_zoh_loop(plant)
    t_c = clock()
    code, k_last, Y, U, TM, VM, n_rhs, n_steps, n_sat = loop(
        t0, Ts, y0, thd, dthd, uff, Kp, Kd, np.array(noise.theta, dtype=float, order="C"),
        np.array(noise.dtheta, dtype=float, order="C"), options.torque_limits(n),
        options.quantisation_steps(n), options.velocity == "difference", options.filter_coefficient,
        np.array(plant.params, dtype=float, order="C"), np.array(plant.K, dtype=float, order="C"),
        np.array(plant.D, dtype=float, order="C"), options.rtol, options.atol, options.max_norm)
    t_d = clock()
    status = "success" if code == 0 else f"code {code}"
    m = k_last + 1
    t, Y, U, TM, VM = t[:m], Y[:m], U[:m], TM[:m], VM[:m]
    dW = np.einsum("ij,ij->i", U[:-1], np.diff(Y[:, :n], axis=0))
    work = np.concatenate([[0.0], np.cumsum(dW)])
    stats = cl.SimulationStats(int(m), int(n_steps), int(n_rhs), int(n_sat), float(t_d - t_c))
    decim = int(round(options.effective_output_period / Ts))
    zoh_ratio = cl.zoh_gain_ratio(plant, Ts, Kd, (thd[0], theta_f))
    t_e = clock()
    tc = np.linspace(t0, tf, 5)  # check_sampled_loop(n_points=5), point by point as at the start commit
    thc = source.desired(tc).theta
    rho = max(sampled_closed_loop(plant, gain, options, th, tk).spectral_radius for tk, th in zip(tc, thc))
    t_f = clock()
    res = cl.finish_result(plant, options, pert, t, Y, U, thd[:m], dthd[:m], source.model.tip_deflection(Q_d[:m]),
                     work, status, "success", stats, t0, tf, theta_f, decim, source.e2,
                     source.peak_deflection_ratio, zoh_ratio, rho, TM, VM)
    t_g = clock()
    if parts is not None:
        for key, dt in (("perturbed model", t_b - t_a), ("sampling (desired, gains, noise)", t_c - t_b),
                        ("sample loop (integrator)", t_d - t_c), ("sampled-loop check", t_f - t_e),
                        ("metrics and result", (t_e - t_d) + (t_g - t_f))):
            parts.setdefault(key, []).append(dt)
    return res


# ---------------------------------------------------------------------------- scipy baseline
def scipy_simulate(model, source, gain, options, pert):
    """The same sampled loop (exact velocity, noise, no quantisation) with solve_ivp(DOP853) per interval."""
    plant = pert.plant(model)
    n, N = plant.n, plant.N
    Ts = options.sample_period
    t = cl.sample_grid(source.t0, source.tf + options.t_after, Ts)
    d = source.desired(t)
    Kp, Kd = cl.gain_samples(gain, t, n)
    noise = pert.noise(t.size, n)
    err = pert.initial_error(plant)
    y = np.zeros(2 * N)
    y[:n] = d.theta[0] + err.dtheta0
    y[n:N] = err.dq0
    Y = np.empty((t.size, 2 * N))
    nfev = 0
    for k in range(t.size):
        Y[k] = y
        th_m = y[:n] + noise.theta[k]
        v_m = y[N:N + n] + noise.dtheta[k]
        u = d.u_ff[k] + Kp[k] * (d.theta[k] - th_m) + Kd[k] * (d.dtheta[k] - v_m)
        if k == t.size - 1:
            break
        sol = solve_ivp(lambda tt, yy: plant.rhs(tt, yy, u), (t[k], t[k + 1]), y, method="DOP853",
                        rtol=options.rtol, atol=options.atol)
        nfev += sol.nfev
        y = sol.y[:, -1]
    tip = plant.tip_deflection(Y[:, n:N])
    win = t >= source.tf - 1e-9
    return np.max(np.abs(tip[win]), axis=0), nfev


# ---------------------------------------------------------------------------- helpers
def _median_ms(xs) -> float:
    return 1e3 * float(np.median(xs))


def _chunks(loop, model, perts, size):
    return [(loop, model.arm, perts[i:i + size]) for i in range(0, len(perts), size)]


def _timed_chunk(task):
    """summarise_plants on one chunk, with this worker's pid and CPU seconds."""
    loop, arm, perts = task
    s = time.process_time()
    out = summarise_plants(loop, arm, perts)
    return os.getpid(), time.process_time() - s, out


def mc_perturbations(count: int, seed: int = 2024) -> list[Perturbation]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        out.append(Perturbation(m_tip_scale=float(rng.uniform(0.9, 1.1)), EI_scale=float(rng.uniform(0.8, 1.2)),
                                dtheta0=tuple(float(v) for v in rng.uniform(-0.01, 0.01, 2)), dq0=1e-3,
                                noise_theta=1.6e-5, noise_dtheta=1.6e-5, seed=i))
    return out


def start_commit_ms(rev: str, reps: int) -> float | None:
    """Median ms of the real simulate() at ``rev`` (temporary git worktree, separate process)."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = f"""
import json, math, time, numpy as np
from flexopt.control import ConstantGain, backward_recursion
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import table1
from flexopt.simulation import Perturbation, SimulationOptions, simulate
from flexopt.trajectories import quintic
m = ArmModel(table1())
rec = backward_recursion(m, quintic([0.0, 0.0], [math.pi / 2, math.pi / 2], 5.0))
g, o, p = ConstantGain.paper(), SimulationOptions(), Perturbation.paper()
simulate(m, rec, g, o, p)
ts = []
for _ in range({reps}):
    t = time.perf_counter(); simulate(m, rec, g, o, p); ts.append(time.perf_counter() - t)
print(json.dumps({{"ms": 1e3 * float(np.median(ts))}}))
"""
    with tempfile.TemporaryDirectory() as tmp:
        wt = os.path.join(tmp, "start")
        subprocess.run(["git", "-C", repo, "worktree", "add", "--detach", wt, rev], check=True,
                       capture_output=True)
        try:
            env = dict(os.environ, PYTHONPATH=wt)
            out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tmp)
            return float(json.loads(out.stdout.strip().splitlines()[-1])["ms"]) if out.returncode == 0 else None
        finally:
            subprocess.run(["git", "-C", repo, "worktree", "remove", "--force", wt], capture_output=True)


# ---------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=REPS)
    ap.add_argument("--mc", type=int, default=1000, help="Monte Carlo plants on 2 processes")
    ap.add_argument("--start-commit", default=None, help=f"also time simulate() at this commit (e.g. {START_COMMIT})")
    args = ap.parse_args()

    model = ArmModel(table1())
    gain, opts, pert = ConstantGain.paper(), SimulationOptions(), Perturbation.paper()
    plans = {tf: backward_recursion(model, quintic(THETA0, THETAF, tf)) for tf in (5.0, 3.0)}
    rec = plans[5.0]
    t = time.perf_counter()
    old_simulate(model, rec, gain, opts, pert)
    prep = ClosedLoop(rec, gain, opts)
    prep.summary(model, pert)
    simulate(model, rec, gain, opts, pert)
    print(f"compile + first runs: {time.perf_counter() - t:.1f} s")

    # -- the same results as the old loop, on the paper's cases
    max_state, max_res = 0.0, 0.0
    for tf, plan in plans.items():
        for name, p in (("nominal", None), ("disturbed", pert)):
            a = old_simulate(model, plan, gain, opts, p or Perturbation())
            b = simulate(model, plan, gain, opts, p)
            max_state = max(max_state, float(np.max(np.abs(a.state() - b.state()))))
            d = max(float(np.max(np.abs(a.metrics.residual_peak_tip - b.metrics.residual_peak_tip))),
                    float(np.max(np.abs(a.metrics.residual_rms_tip - b.metrics.residual_rms_tip))))
            max_res = max(max_res, d)
            print(f"t_f = {tf:g} s, {name:9s}: residual peak {1e3 * b.metrics.residual_peak:.4f} mm, "
                  f"old - new: states {np.max(np.abs(a.state() - b.state())):.3g}, residuals {d:.3g} m")

    # -- timings, interleaved
    parts: dict = {}
    t_old, t_sim, t_sum, loop_s = [], [], [], []
    wall = {"old": [], "sim": [], "sum": []}
    for _ in range(args.reps):
        w, s = time.perf_counter(), time.thread_time()
        old_simulate(model, rec, gain, opts, pert, parts)
        t_old.append(time.thread_time() - s)
        wall["old"].append(time.perf_counter() - w)
        w, s = time.perf_counter(), time.thread_time()
        res = simulate(model, rec, gain, opts, pert)
        t_sim.append(time.thread_time() - s)
        wall["sim"].append(time.perf_counter() - w)
        w, s = time.perf_counter(), time.thread_time()
        summ = prep.summary(model, pert)
        t_sum.append(time.thread_time() - s)
        wall["sum"].append(time.perf_counter() - w)
        plant_p = pert.plant(model)
        s = time.thread_time()
        prep._integrate(plant_p, pert)  # the sample loop alone (with the noise draw)
        loop_s.append(time.thread_time() - s)
    before_ms, after_ms, summary_ms = _median_ms(t_old), _median_ms(t_sim), _median_ms(t_sum)
    loop_ms = _median_ms(loop_s)
    print(f"\nper run, CPU time (median of {args.reps}; machine load {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
          f"wall-clock medians: before {_median_ms(wall['old']):.1f}, simulate {_median_ms(wall['sim']):.1f}, "
          f"summary {_median_ms(wall['sum']):.1f} ms):")
    print(f"  before (start-commit path) : {before_ms:7.1f} ms   {res.stats.n_rhs + res.stats.n_samples - 1} RHS")
    for key, xs in parts.items():
        print(f"      {key:34s} {_median_ms(xs):7.2f} ms")
    print(f"  after, simulate()          : {after_ms:7.1f} ms   {res.stats.n_rhs} RHS, {res.stats.n_steps} steps")
    print(f"  after, ClosedLoop.summary(): {summary_ms:7.1f} ms")
    print(f"      sample loop (integrator)             {loop_ms:7.2f} ms")
    print(f"      everything else                      {summary_ms - loop_ms:7.2f} ms")
    print(f"  speed-up before/after      : {before_ms / after_ms:.2f}x (simulate), {before_ms / summary_ms:.2f}x (summary)")

    # -- scipy
    s = time.thread_time()
    sp_peak, sp_nfev = scipy_simulate(model, rec, gain, opts, pert)
    scipy_ms = 1e3 * (time.thread_time() - s)
    sp_diff = float(np.max(np.abs(sp_peak - summ.metrics.residual_peak_tip)))
    print(f"  scipy solve_ivp per sample : {scipy_ms:7.0f} ms   {sp_nfev} RHS; residual peak differs by {sp_diff:.2g} m")
    print(f"  speed-up vs scipy          : {scipy_ms / summary_ms:.0f}x")

    # -- Monte Carlo
    perts = mc_perturbations(args.mc)
    n_serial = min(100, args.mc)
    s = time.perf_counter()
    serial = [r for part in map(_timed_chunk, _chunks(prep, model, perts[:n_serial], 25)) for r in part[2]]
    serial_100_s = (time.perf_counter() - s) * 100 / n_serial
    ctx = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        list(pool.map(_timed_chunk, _chunks(prep, model, perts[:4], 2)))  # warm both workers
        s = time.perf_counter()
        parts_mc = list(pool.map(_timed_chunk, _chunks(prep, model, perts, 25)))
        mc_s = time.perf_counter() - s
    runs = [r for part in parts_mc for r in part[2]]
    cpu = {}
    for pid, sec, _ in parts_mc:
        cpu[pid] = cpu.get(pid, 0.0) + sec
    mc_cpu_s = max(cpu.values())
    outcomes = {o: sum(r.status == o for r in runs) for o in {r.status for r in runs}}
    loop_serial_ms = _median_ms([r.stats.seconds for r in serial])
    loop_parallel_ms = _median_ms([r.stats.seconds for r in runs])
    peaks = np.array([r.metrics.residual_peak for r in runs])
    same = all(np.array_equal(a.metrics.residual_peak_tip, b.metrics.residual_peak_tip)
               for a, b in zip(serial, runs[:n_serial]))
    print(f"\nMonte Carlo: {args.mc} plants on 2 processes {mc_s:.1f} s ({args.mc / mc_s:.1f} runs/s); "
          f"100 serially {serial_100_s:.1f} s; outcomes {outcomes}; residual peak median "
          f"{1e3 * np.median(peaks):.2f} mm, p90 {1e3 * np.percentile(peaks, 90):.2f} mm; "
          f"parallel = serial: {same}")
    print(f"  CPU time of the busier worker {mc_cpu_s:.1f} s (the wall time on 2 free cores); sample loop per run "
          f"(wall) {loop_serial_ms:.1f} ms serially, {loop_parallel_ms:.1f} ms in the workers")

    start_ms = start_commit_ms(args.start_commit, args.reps) if args.start_commit else None
    if start_ms is not None:
        print(f"start commit {args.start_commit} simulate() in its own process: {start_ms:.1f} ms")

    runs_per_s = 1e3 / summary_ms
    out = {
        "runs_per_s_per_core": round(runs_per_s, 2),
        "runs_per_s_simulate": round(1e3 / after_ms, 2),
        "before_ms": round(before_ms, 2),
        "after_ms": round(after_ms, 2),
        "summary_ms": round(summary_ms, 2),
        "integrator_ms": round(loop_ms, 2),
        "speedup_vs_before": round(before_ms / after_ms, 2),
        "speedup_vs_scipy": round(scipy_ms / summary_ms, 1),
        "scipy_ms": round(scipy_ms, 1),
        "n_rhs": int(res.stats.n_rhs),
        "n_rhs_before": int(res.stats.n_rhs + res.stats.n_samples - 1),
        "max_state_diff_vs_old": max_state,
        "max_residual_diff_vs_old_m": max_res,
        "scipy_residual_peak_diff_m": sp_diff,
        "mc_1000_s_2proc": round(mc_s * 1000 / args.mc, 2),
        "mc_1000_cpu_s_2proc": round(mc_cpu_s * 1000 / args.mc, 2),
        "mc_runs_per_s_2proc": round(args.mc / mc_s, 2),
        "mc_serial_100_s": round(serial_100_s, 2),
        "mc_parallel_speedup": round(serial_100_s * args.mc / 100 / mc_s, 2),  # 1000 serially / on 2 processes
        "mc_loop_ms_serial": round(loop_serial_ms, 2),
        "mc_loop_ms_workers": round(loop_parallel_ms, 2),
        "start_commit_ms": None if start_ms is None else round(start_ms, 2),
        "load_average": round(os.getloadavg()[0], 2),
        "target_runs_per_s": TARGET_RUNS_PER_S,
        "target_mc_1000_s": TARGET_MC_S,
        "meets_runs_target": bool(runs_per_s >= TARGET_RUNS_PER_S),
        "meets_mc_target": bool(mc_s * 1000 / args.mc <= TARGET_MC_S),
        "meets_mc_target_cpu": bool(mc_cpu_s * 1000 / args.mc <= TARGET_MC_S),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
