"""Benchmark (issue 26): closed loops at the speed of the arithmetic -- many plants per call, evaluations per run.

The paper's run: Table-1 arm (2 modes per link), quintic Theta (0, 0) -> (pi/2, pi/2) planned once on the nominal
model by ``backward_recursion``, t_f = 5 s + 2 s after (3501 samples at the 2 ms hold), ``ConstantGain.paper()``,
on Monte Carlo plants (EI x U(0.8, 1.2), tip masses x U(0.9, 1.1), joint errors U(-0.01, 0.01), dq0, noise, one
seed each: a new plant for every run, so that no per-plant memo helps).  Measured in this process, interleaved:

* single: the current one-plant loop, ``ClosedLoop.summary`` plant after plant (``compiled.zoh_loop`` per call);
* batched: ``ClosedLoop.summaries`` on the same number of plants: blocks of ``BATCH_PLANTS`` plants through
  ``compiled.zoh_batch`` (``zoh_loop`` on each plant, in parallel over the plants: numba ``prange``);
* for the ideal loop (``SimulationOptions()``, the paper's gains) and the testbed loop
  (``SimulationOptions.testbed()``: encoders, filtered difference, delay, strain gauges, friction) with the
  controller the testbed studies run there, the strain-rate law designed by ``bench/testbed_bench.py`` (its
  gains read from ``bench/results/testbed_bench.json``); and, for the record, the paper's gains on the testbed
  loop (``testbed_paper_gains``), which the loop's delay destabilises: that run chatters, and its steps shrink
  to follow the chatter (more evaluations per run, not a slower loop).  Per-core figures are runs per CPU second of the whole
  process (``time.process_time``: every thread); ``speedup_vs_single`` is the ratio of wall times;
* accuracy: the residuals (peak and RMS tip deflection after t_f, per link) of the batched loop against the
  one-plant loop on the 16 perturbed plants of the sensitivity table (EI x 0.8, 0.9, 1.1, 1.2 x tip masses x 1.1,
  1.2, t_f = 5 and 3 s): ``max_rel_diff``;
* the integration scheme within a held sample: evaluations per run and residuals of other embedded pairs with
  the same error control and tolerance (Cash-Karp 5(4), Dormand-Prince 5(4), Verner 6(5)), written here, against
  DOP853 (``numerics.ode.dop853_hold``), on two of those plants; and the state error of each against DOP853 at
  rtol 1e-13 (the reference);
* where a run's time goes: the compiled loop (right-hand-side evaluations at the measured cost of one, the
  integrator's own arithmetic), the Python around it (perturbed plant, noise, metrics, stability check) and the
  I/O of a summary row (``summary_table(...).to_csv``);
* ``mc_1000_s``: 1000 plants through ``run_plants`` in this process (blocks in parallel over the cores), wall time;
* a fresh process's first closed loop with a warm kernel cache against its second (a subprocess, twice: the
  first call fills the cache if needed).

``--main-job``: the main job on a fresh checkout, as a new user runs it: this repository cloned into a
temporary folder, ``bash scripts/bootstrap.sh setup`` there (untimed: the venv, the solver, the kernels of the
shipped studies), then ``bash scripts/bootstrap.sh paper`` timed (``main_job_s``). ``--main-job-in DIR
--main-job-home HOME``: the same in a fresh clone already set up (a CI run's), only the main job timed.  Without it ``main_job_s``
is null and the command is printed.  The result is written to ``bench/results/closed_loop_speed_bench.json`` (``--out``) and is
the last line printed; ``python bench/performance_doc.py`` writes ``docs/performance.md`` from it.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numba
import numpy as np
from numba import njit

from flexopt.control import ConstantGain, backward_recursion
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import table1
from flexopt.numerics.ode import dop853_hold
from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions, run_plants, summary_table
from flexopt.simulation.prepared import BATCH_PLANTS
from flexopt.trajectories import quintic

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))  # compile_bench (the baseline's checkout)
OUT = ROOT / "bench" / "results" / "closed_loop_speed_bench.json"
THETA0, THETAF = [0.0, 0.0], [math.pi / 2, math.pi / 2]
TARGETS = {"runs_per_s_per_core_ideal": 60.0, "runs_per_s_per_core_testbed": 40.0, "mc_1000_s": 10.0,
           "max_rel_diff": 1e-3, "first_minus_warm_s": 1.0, "main_job_s": 120.0}
MAIN_JOB_COMMAND = "bash scripts/bootstrap.sh setup && time bash scripts/bootstrap.sh paper"
SENSITIVITY_PLANTS = [(ei, mt) for ei in (0.8, 0.9, 1.1, 1.2) for mt in (1.1, 1.2)]


def mc_perturbations(count: int, seed: int) -> list[Perturbation]:
    """Monte Carlo plants (as bench/backend_bench.py's), ``seed`` picks the set."""
    rng = np.random.default_rng(seed)
    return [Perturbation(m_tip_scale=float(rng.uniform(0.9, 1.1)), EI_scale=float(rng.uniform(0.8, 1.2)),
                         dtheta0=tuple(float(v) for v in rng.uniform(-0.01, 0.01, 2)), dq0=1e-3,
                         noise_theta=1.6e-5, noise_dtheta=1.6e-5, seed=seed * 10_000 + i) for i in range(count)]


def timed(fn):
    """(result, wall s, CPU s of the process)."""
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


# ---------------------------------------------------------------------------- other schemes in a held sample
def _tableau(c, rows, b, b_low, fsal_error):
    A = np.zeros((len(c), len(c)))
    for i, r in enumerate(rows):
        A[i + 1, :len(r)] = r
    return np.array(c, float), A, np.array(b, float), np.array(b, float) - np.array(b_low, float), fsal_error


SCHEMES = {
    # Cash & Karp (1990) 5(4): 6 stages, the error from the 6 stages
    "cash_karp_54": (_tableau(
        [0, 1 / 5, 3 / 10, 3 / 5, 1, 7 / 8],
        [[1 / 5], [3 / 40, 9 / 40], [3 / 10, -9 / 10, 6 / 5], [-11 / 54, 5 / 2, -70 / 27, 35 / 27],
         [1631 / 55296, 175 / 512, 575 / 13824, 44275 / 110592, 253 / 4096]],
        [37 / 378, 0, 250 / 621, 125 / 594, 0, 512 / 1771],
        [2825 / 27648, 0, 18575 / 48384, 13525 / 55296, 277 / 14336, 1 / 4], False), 4),
    # Dormand & Prince (1980) 5(4): 7 stages, the 7th f(t + h, y_new) enters the error
    "dormand_prince_54": (_tableau(
        [0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1, 1],
        [[1 / 5], [3 / 40, 9 / 40], [44 / 45, -56 / 15, 32 / 9],
         [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
         [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
         [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]],
        [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0],
        [5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40], True), 4),
    # Verner (1978) 6(5), IMSL's DVERK: 8 stages, the error from the 8 stages
    "verner_65": (_tableau(
        [0, 1 / 6, 4 / 15, 2 / 3, 5 / 6, 1, 1 / 15, 1],
        [[1 / 6], [4 / 75, 16 / 75], [5 / 6, -8 / 3, 5 / 2], [-165 / 64, 55 / 6, -425 / 64, 85 / 96],
         [12 / 5, -8, 4015 / 612, -11 / 36, 88 / 255], [-8263 / 15000, 124 / 75, -643 / 680, -81 / 250,
                                                       2484 / 10625, 0],
         [3501 / 1720, -300 / 43, 297275 / 52632, -319 / 2322, 24068 / 84065, 0, 3850 / 26703]],
        [3 / 40, 0, 875 / 2244, 23 / 72, 264 / 1955, 0, 125 / 11592, 43 / 616],
        [13 / 160, 0, 2375 / 5984, 5 / 16, 12 / 85, 3 / 44, 0, 0], False), 5),
}


@njit
def rk_hold(rhs, t, t_end, y, args, rtol, atol, h_guess, C, A, B, E, fsal_error, exponent, K, ytmp, ynew):
    """An embedded explicit pair over one held sample, in place, with DOP853's controller (safety 0.9, factors
    0.2-10, no growth after a rejection, a clipped last step keeps its proposal); (h_next, n_rhs, n_steps)."""
    n = y.shape[0]
    S = C.shape[0]
    n_rhs = 0
    n_steps = 0
    rhs(t, y, args, K[0])
    n_rhs += 1
    h_abs = h_guess if h_guess > 0.0 else t_end - t
    while t < t_end:
        rejected = False
        while True:
            h = h_abs
            clipped = False
            if t + h >= t_end:
                h = t_end - t
                clipped = True
            last = S - 1 if fsal_error else S
            for s in range(1, last):
                for i in range(n):
                    acc = 0.0
                    for j in range(s):
                        acc += A[s, j] * K[j, i]
                    ytmp[i] = y[i] + h * acc
                rhs(t + C[s] * h, ytmp, args, K[s])
                n_rhs += 1
            for i in range(n):
                acc = 0.0
                for j in range(last):  # B of a 7th stage f(t + h, y_new) is 0 (and the stage not yet there)
                    acc += B[j] * K[j, i]
                ynew[i] = y[i] + h * acc
            if fsal_error:
                rhs(t + h, ynew, args, K[S - 1])
                n_rhs += 1
            es = 0.0
            for i in range(n):
                e = 0.0
                for j in range(S):
                    e += E[j] * K[j, i]
                es += (h * e / (atol + max(abs(y[i]), abs(ynew[i])) * rtol)) ** 2
            err = math.sqrt(es / n)
            if err < 1.0:
                f = 10.0 if err == 0.0 else min(10.0, 0.9 * err ** exponent)
                if rejected:
                    f = min(1.0, f)
                h_new = h * f
                h_abs = max(h_new, h_abs) if clipped and not rejected else h_new
                break
            h_abs = h * max(0.2, 0.9 * err ** exponent)
            rejected = True
        t += h
        n_steps += 1
        for i in range(n):
            y[i] = ynew[i]
        if t < t_end:
            if fsal_error:
                for i in range(n):
                    K[0, i] = K[S - 1, i]
            else:
                rhs(t, y, args, K[0])
                n_rhs += 1
    return h_abs, n_rhs, n_steps


@njit
def held_loop(rhs, scheme, t0, Ts, y0, thd, dthd, uff, Kp, Kd, p, K, D, rtol, atol, C, A, B, E, fsal_error, exponent):
    """Eq. (13) on the ideal loop (exact measurements), the plant held over each sample by DOP853 (scheme 0) or
    :func:`rk_hold` with the given tableau; (Y (ns, 2N), n_rhs)."""
    ns, n = thd.shape
    N = y0.shape[0] // 2
    Y = np.empty((ns, 2 * N))
    u = np.zeros(n)
    args = (u, p, K, D, np.empty(N), np.empty(N), np.empty((N, N)), np.empty((8, N)))
    work = (np.empty((12, 2 * N)), np.empty(2 * N), np.empty(2 * N))
    Kw = np.empty((C.shape[0], 2 * N))
    y = y0.copy()
    h = 0.0
    n_rhs = 0
    for k in range(ns):
        for i in range(2 * N):
            Y[k, i] = y[i]
        for j in range(n):
            u[j] = uff[k, j] + Kp[k, j] * (thd[k, j] - y[j]) + Kd[k, j] * (dthd[k, j] - y[N + j])
        if k == ns - 1:
            break
        if scheme == 0:
            _, h, nr, _ = dop853_hold(rhs, t0 + k * Ts, t0 + (k + 1) * Ts, y, args, rtol, atol, h, work)
        else:
            h, nr, _ = rk_hold(rhs, t0 + k * Ts, t0 + (k + 1) * Ts, y, args, rtol, atol, h, C, A, B, E, fsal_error,
                               exponent, Kw, work[1], work[2])
        n_rhs += nr
    return Y, n_rhs


@njit
def rhs_cost(rhs, y, args, m):
    """m evaluations of the plant's right-hand side (a moving state); their sum (keeps them)."""
    out = np.empty(y.shape[0])
    s = 0.0
    for k in range(m):
        y[0] = 0.1 + 1e-9 * k
        rhs(0.0, y, args, out)
        s += out[y.shape[0] // 2 + 1]
    return s


def residuals(plant, t, tf, Y):
    """Peak and RMS tip deflection per link after t_f (m), (2, n)."""
    tip = plant.tip_deflection(Y[:, plant.n:plant.N])[t > tf + 1e-12]
    return np.array([np.max(np.abs(tip), axis=0), np.sqrt(np.mean(tip ** 2, axis=0))])


def schemes_section(model, plans, gain) -> dict:
    """Evaluations per run and accuracy of other embedded pairs (same controller and tolerance) against DOP853."""
    opts = SimulationOptions()
    out: dict = {}
    for ei, mt in ((0.8, 1.1), (1.2, 1.2)):
        plant = Perturbation(EI_scale=ei, m_tip_scale=mt).plant(model)
        loop = ClosedLoop(plans[5.0], gain, opts)
        y0 = np.zeros(2 * plant.N)
        y0[:plant.n] = loop.theta_d[0]
        rhs = plant.kernels.held_rhs
        dummy = _tableau([0.0], [], [1.0], [1.0], False)
        base = (loop.t0, opts.sample_period, y0, loop.theta_d, loop.dtheta_d, loop.u_ff, loop.Kp, loop.Kd,
                plant.params, plant.K, plant.D)
        ref, _ = held_loop(rhs, 0, *base, 1e-13, 1e-15, *dummy[:4], False, -0.125)
        res_ref = residuals(plant, loop.t, 5.0, ref)
        Y8, n8 = held_loop(rhs, 0, *base, opts.rtol, opts.atol, *dummy[:4], False, -0.125)
        res8 = residuals(plant, loop.t, 5.0, Y8)
        rows = {"dop853": {"rhs_per_run": int(n8), "state_err_vs_reference": float(np.max(np.abs(Y8 - ref))),
                           "residual_rel_diff_vs_dop853": 0.0,
                           "residual_rel_err_vs_reference": float(np.max(np.abs(res8 / res_ref - 1)))}}
        for name, ((C, A, B, E, fsal), order_low) in SCHEMES.items():
            Y, nr = held_loop(rhs, 1, *base, opts.rtol, opts.atol, C, A, B, E, fsal, -1.0 / (order_low + 1))
            res = residuals(plant, loop.t, 5.0, Y)
            rows[name] = {"rhs_per_run": int(nr), "state_err_vs_reference": float(np.max(np.abs(Y - ref))),
                          "residual_rel_diff_vs_dop853": float(np.max(np.abs(res / res8 - 1))),
                          "residual_rel_err_vs_reference": float(np.max(np.abs(res / res_ref - 1)))}
        out[f"EI {ei:g}, m_tip {mt:g}"] = rows
    return out


# ---------------------------------------------------------------------------- a fresh process
FRESH = textwrap.dedent("""
    import math, time
    import numpy as np
    from flexopt.control import ConstantGain, backward_recursion
    from flexopt.model.dynamics import ArmModel
    from flexopt.model.links import table1
    from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions
    from flexopt.trajectories import quintic
    model = ArmModel(table1())
    rec = backward_recursion(model, quintic([0, 0], [math.pi / 2] * 2, 5.0))
    loop = ClosedLoop(rec, ConstantGain.paper(), SimulationOptions())
    t = time.perf_counter(); loop.summary(model, Perturbation.paper()); first = time.perf_counter() - t
    t = time.perf_counter(); loop.summary(model, Perturbation(EI_scale=0.9)); warm = time.perf_counter() - t
    print(first, warm)
""")


BASELINE_CHILD = textwrap.dedent("""
    import json, math, sys, time
    import numpy as np
    from flexopt.control import ConstantGain, backward_recursion
    from flexopt.model.dynamics import ArmModel
    from flexopt.model.links import table1
    from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions
    from flexopt.trajectories import quintic
    perts = []
    for seed in json.loads(sys.argv[1]):
        rng = np.random.default_rng(seed)
        perts.append([Perturbation(m_tip_scale=float(rng.uniform(0.9, 1.1)), EI_scale=float(rng.uniform(0.8, 1.2)),
                                   dtheta0=tuple(float(v) for v in rng.uniform(-0.01, 0.01, 2)), dq0=1e-3,
                                   noise_theta=1.6e-5, noise_dtheta=1.6e-5, seed=seed * 10_000 + i)
                      for i in range(int(sys.argv[2]))])
    model = ArmModel(table1())
    plan = backward_recursion(model, quintic([0.0, 0.0], [math.pi / 2, math.pi / 2], 5.0))
    loop = ClosedLoop(plan, ConstantGain.paper(), SimulationOptions())
    loop.summaries(model, perts[0][:2])
    cpu = []
    for block in perts:
        c = time.process_time()
        loop.summaries(model, block)
        cpu.append((time.process_time() - c) / len(block))
    print(json.dumps(cpu))
""")


def baseline_cpu_ms(ref: str, seeds: list[int], plants: int) -> list[float] | None:
    """CPU ms per run of ``ClosedLoop.summaries`` (ideal loop, the paper's gains) on the code of commit ``ref``,
    in a child process with that commit's ``flexopt/`` (the kernel cache of this run), one figure per seed."""
    import tempfile

    from compile_bench import checkout_source

    with tempfile.TemporaryDirectory(prefix="flexopt-baseline-") as tmp:
        if not checkout_source(ref, Path(tmp)):
            return None
        env = dict(os.environ, PYTHONPATH=tmp)
        out = subprocess.run([sys.executable, "-c", BASELINE_CHILD, json.dumps(seeds), str(plants)], env=env,
                             capture_output=True, text=True, cwd=tmp)
        if out.returncode != 0:
            print(out.stderr[-2000:])
            return None
        return [1e3 * v for v in json.loads(out.stdout.strip().splitlines()[-1])]


def fresh_process() -> tuple[float, float]:
    """(first closed loop, second) in a new process whose kernels are in the cache (s)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    subprocess.run([sys.executable, "-c", FRESH], check=True, capture_output=True, env=env)  # fills the cache
    out = subprocess.run([sys.executable, "-c", FRESH], check=True, capture_output=True, text=True, env=env)
    first, warm = (float(v) for v in out.stdout.split())
    return first, warm


TESTBED_GAINS_NOTE: dict = {}
#: the issue's yardstick of a machine's speed: the backward recursion took 7.0 ms of CPU on its fresh 2-core
#: machine (and 2.4 ms where the earlier target was set)
ISSUE_RECURSION_MS = 7.0


def machine_yardstick(model) -> float:
    """CPU ms of the backward recursion of the 5 s quintic (the median of 7, after one untimed): the issue's
    measure of how fast a machine is, printed next to the figures so that runs on machines of other speeds
    (or on a shared machine at another moment) can be compared."""
    traj = quintic(THETA0, THETAF, 5.0)
    backward_recursion(model, traj)
    times = []
    for _ in range(7):
        c = time.process_time()
        backward_recursion(model, traj)
        times.append(time.process_time() - c)
    return 1e3 * float(np.median(times))


def designed_strain_rate(model, plan):
    """The strain-rate law the testbed studies run, with the gains bench/testbed_bench.py designed for the
    method's 5 s plan (its result file), on the testbed loop."""
    from flexopt.studies.controllers.strain_rate import StrainRateController

    gains = json.loads((ROOT / "bench" / "results" / "testbed_bench.json").read_text())["remedy_gains"]["5"]
    TESTBED_GAINS_NOTE.update(gains)
    spec = StrainRateController(kind="strain_rate", name="strain-rate", design=False, Kp=gains["Kp"],
                                Kd=gains["Kd"], Ks=gains["Ks"])
    return spec.build_law(model, plan, SimulationOptions.testbed())


def main_job(checkout: Path | None = None, home: Path | None = None) -> float:
    """Seconds of ``bash scripts/bootstrap.sh paper`` in a fresh clone of this repository, after its setup.

    ``checkout``: a clone whose setup has already run (e.g. the fresh clone a CI run just set up, with the
    ``home`` it ran under, where its kernel cache is): only the main job is run and timed there."""
    import shutil
    import tempfile

    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "FLEXOPT_CACHE")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p)
    if home is not None:
        env["HOME"] = str(home)
    tmp = Path(tempfile.mkdtemp(prefix="flexopt-main-job-"))
    try:
        if checkout is None:
            checkout = tmp / "flexopt"
            subprocess.run(["git", "clone", "-q", str(ROOT), str(checkout)], check=True)
            env["FLEXOPT_CACHE"] = str(tmp / "cache")
            subprocess.run(["bash", "scripts/bootstrap.sh", "setup"], cwd=checkout, env=env, check=True,
                           stdout=subprocess.DEVNULL)
        start = time.perf_counter()
        subprocess.run(["bash", "scripts/bootstrap.sh", "paper"], cwd=checkout, env=env, check=True,
                       stdout=subprocess.DEVNULL)
        return time.perf_counter() - start
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------------------- main
def per_run(loop, model, sets, method) -> dict:
    """Runs on each plant set by ``method`` ("single" or "batched"): runs, wall and CPU seconds, the runs."""
    runs, wall, cpu = [], 0.0, 0.0
    for perts in sets:
        if method == "single":
            r, w, c = timed(lambda: [loop.summary(model, p) for p in perts])
        else:
            r, w, c = timed(lambda: loop.summaries(model, perts))
        runs += r
        wall += w
        cpu += c
    return {"runs": runs, "wall": wall, "cpu": cpu}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3, help="plant sets of BATCH_PLANTS per loop and method")
    ap.add_argument("--mc", type=int, default=1000, help="Monte Carlo plants through run_plants")
    ap.add_argument("--out", type=Path, default=OUT, help="result file (JSON)")
    ap.add_argument("--main-job", action="store_true", help="also time the main job on a fresh clone")
    ap.add_argument("--baseline", default=None, help="also time the code of this commit (a child process)")
    ap.add_argument("--main-job-in", type=Path, default=None,
                    help="time the main job in this already set-up fresh clone instead (implies --main-job)")
    ap.add_argument("--main-job-home", type=Path, default=None, help="the HOME that clone was set up under")
    args = ap.parse_args()

    model = ArmModel(table1())
    gain = ConstantGain.paper()
    plans = {tf: backward_recursion(model, quintic(THETA0, THETAF, tf)) for tf in (5.0, 3.0)}
    testbed_law = designed_strain_rate(model, plans[5.0])
    loops = {"ideal": ClosedLoop(plans[5.0], gain, SimulationOptions()),
             "testbed": ClosedLoop(plans[5.0], testbed_law, SimulationOptions.testbed()),
             "testbed_paper_gains": ClosedLoop(plans[5.0], gain, SimulationOptions.testbed())}
    t = time.perf_counter()
    for lp in loops.values():  # compile (or load) both loops and the many-plant loop
        lp.summaries(model, mc_perturbations(2, 1))
        lp.summary(model, Perturbation())
    recursion_ms = machine_yardstick(model)
    print(f"machine yardstick: the backward recursion of the 5 s quintic takes {recursion_ms:.2f} ms CPU here "
          f"(the issue's fresh machine: {ISSUE_RECURSION_MS} ms)")
    print(f"kernels loaded/compiled: {time.perf_counter() - t:.1f} s; {numba.get_num_threads()} numba threads "
          f"({numba.threading_layer()}), BATCH_PLANTS = {BATCH_PLANTS}")

    # -- runs per second per core: single against batched, interleaved, a new plant set for every measurement
    seed = 100
    acc: dict = {(k, m): {"runs": [], "wall": 0.0, "cpu": 0.0} for k in loops for m in ("single", "batched")}
    for _ in range(args.reps):
        for kind, lp in loops.items():
            for method in ("single", "batched"):
                seed += 1
                r = per_run(lp, model, [mc_perturbations(BATCH_PLANTS, seed)], method)
                a = acc[(kind, method)]
                a["runs"] += r["runs"]
                a["wall"] += r["wall"]
                a["cpu"] += r["cpu"]
    speed = {}
    for (kind, method), a in acc.items():
        n = len(a["runs"])
        speed[f"{kind}_{method}"] = {"runs": n, "cpu_ms_per_run": 1e3 * a["cpu"] / n,
                                     "wall_ms_per_run": 1e3 * a["wall"] / n, "runs_per_s_per_core": n / a["cpu"]}
        print(f"{kind:8s} {method:8s}: {n} runs, {1e3 * a['cpu'] / n:6.1f} ms CPU/run "
              f"({n / a['cpu']:5.1f} runs/s per core), {1e3 * a['wall'] / n:6.1f} ms wall/run")

    # -- against the code before the change (--baseline REF), interleaved with this code at the same moment
    base = None
    if args.baseline:
        seeds = [700 + i for i in range(args.reps)]
        old, new = [], []
        for sd in seeds:  # alternate: the baseline child on one plant set, then this code on the same set
            o = baseline_cpu_ms(args.baseline, [sd], BATCH_PLANTS)
            if o is None:
                break
            old += o
            _, _, c = timed(lambda: loops["ideal"].summaries(model, mc_perturbations(BATCH_PLANTS, sd)))
            new.append(1e3 * c / BATCH_PLANTS)
        if old:
            base = {"ref": args.baseline, "cpu_ms_per_run": round(float(np.median(old)), 2),
                    "new_cpu_ms_per_run": round(float(np.median(new)), 2),
                    "speedup": round(float(np.median(old)) / float(np.median(new)), 2)}
            print(f"against {args.baseline} (ideal, blocks, median of {len(old)} plant sets): "
                  f"{base['cpu_ms_per_run']:.1f} -> {base['new_cpu_ms_per_run']:.1f} ms CPU per run, "
                  f"x{base['speedup']:.2f}")

    # -- where a run's time goes (ideal loop, one plant per call): the compiled loop's CPU on its own
    single = acc[("ideal", "single")]["runs"]
    lp = loops["ideal"]
    loop_cpu = []
    for p in mc_perturbations(BATCH_PLANTS, 999):
        plant_p = p.plant(model)
        c = time.thread_time()
        lp._integrate(plant_p, p)  # the one-plant loop alone (its inputs: initial state, noise, gauges)
        loop_cpu.append(time.thread_time() - c)
    plant = model
    N = plant.N
    wsp = (np.array([0.5, 0.1]), plant.params, plant.K, plant.D, np.empty(N), np.empty(N), np.empty((N, N)),
           np.empty((8, N)))
    rhs_cost(plant.kernels.held_rhs, np.full(2 * N, 0.01), wsp, 10)
    m = 200_000
    _, _, c_rhs = timed(lambda: rhs_cost(plant.kernels.held_rhs, np.full(2 * N, 0.01), wsp, m))
    rhs_us = 1e6 * c_rhs / m  # CPU time: the machine may be shared
    loop_ms = 1e3 * float(np.mean(loop_cpu))
    rhs_per_run = float(np.mean([r.stats.n_rhs for r in single]))
    samples = float(np.mean([r.stats.n_samples for r in single]))
    summary_table(single[:1]).to_csv(io.StringIO())  # pandas imported (a first table pays its import)
    _, _, c_io = timed(lambda: summary_table(single).to_csv(io.StringIO()))
    cpu_run_ms = speed["ideal_single"]["cpu_ms_per_run"]
    breakdown = {"rhs_us": rhs_us, "rhs_ms": rhs_per_run * rhs_us * 1e-3,
                 "integrator_ms": loop_ms - rhs_per_run * rhs_us * 1e-3, "loop_ms": loop_ms,
                 "python_ms": cpu_run_ms - loop_ms, "io_ms": 1e3 * c_io / len(single), "cpu_ms": cpu_run_ms}
    print(f"one run: {cpu_run_ms:.1f} ms CPU = compiled loop {loop_ms:.1f} ms ({rhs_per_run:.0f} RHS x "
          f"{rhs_us:.3f} us = {breakdown['rhs_ms']:.1f} ms, integrator {breakdown['integrator_ms']:.1f} ms) + "
          f"Python {breakdown['python_ms']:.1f} ms; summary row to CSV {breakdown['io_ms']:.2f} ms")

    # -- evaluations per run on the testbed loop: what adds them
    tb_rhs = {}
    for name, o in (("ideal", SimulationOptions()), ("testbed", SimulationOptions.testbed()),
                    ("testbed_without_friction", SimulationOptions.testbed(friction=None)),
                    ("testbed_without_friction_delay", SimulationOptions.testbed(friction=None, delay_samples=0)),
                    ("testbed_without_friction_delay_gauges",
                     SimulationOptions.testbed(friction=None, delay_samples=0, gauges=None))):
        runs = ClosedLoop(plans[5.0], gain, o).summaries(model, mc_perturbations(8, 555))
        tb_rhs[name] = round(float(np.mean([r.stats.n_rhs for r in runs])))
    runs = loops["testbed"].summaries(model, mc_perturbations(8, 555))
    tb_rhs["testbed_strain_rate"] = round(float(np.mean([r.stats.n_rhs for r in runs])))
    print("RHS evaluations per run: " + ", ".join(f"{k} {v}" for k, v in tb_rhs.items()))

    # -- the 16 perturbed plants of the sensitivity table: batched against one plant per call
    max_rel = 0.0
    for tf, plan in plans.items():
        lp = ClosedLoop(plan, gain, SimulationOptions())
        perts = [Perturbation(EI_scale=ei, m_tip_scale=mt) for ei, mt in SENSITIVITY_PLANTS]
        b = lp.summaries(model, perts)
        s = [lp.summary(model, p) for p in perts]
        for x, y in zip(b, s):
            for f in ("residual_peak_tip", "residual_rms_tip"):
                ref = np.asarray(getattr(y.metrics, f))
                max_rel = max(max_rel, float(np.max(np.abs(np.asarray(getattr(x.metrics, f)) - ref) / ref)))
    print(f"16 sensitivity plants: batched - single residuals, max relative {max_rel:.3g}")

    # -- other schemes in a held sample
    schemes = schemes_section(model, plans, gain)
    for case, rows in schemes.items():
        for name, r in rows.items():
            print(f"  {case}, {name:18s}: {r['rhs_per_run']:6d} RHS/run, state error vs rtol-1e-13 reference "
                  f"{r['state_err_vs_reference']:.2g}, residuals vs DOP853 {r['residual_rel_diff_vs_dop853']:.2g}")

    # -- 1000-plant Monte Carlo through run_plants, in this process
    perts = mc_perturbations(args.mc, 7)
    mc, w_mc, c_mc = timed(lambda: run_plants(loops["ideal"], model.arm, perts, chunk_size=4 * BATCH_PLANTS))
    assert all(r.ok for r in mc)
    single_est = args.mc * speed["ideal_single"]["cpu_ms_per_run"] * 1e-3 / max(numba.get_num_threads(), 1)
    print(f"Monte Carlo, {args.mc} plants: {w_mc:.1f} s wall, {c_mc:.1f} s CPU (the one-plant loop on "
          f"{numba.get_num_threads()} cores, perfectly shared: {single_est:.1f} s)")

    first, warm = fresh_process()
    print(f"fresh process, warm cache: first closed loop {first:.3f} s, second {warm:.3f} s")
    main_job_s = (main_job(args.main_job_in, args.main_job_home) if args.main_job or args.main_job_in is not None
                  else None)
    if main_job_s is None:
        print(f"main job: not run here; measure with: {MAIN_JOB_COMMAND} (or --main-job)")
    else:
        print(f"main job on a fresh clone (after setup): {main_job_s:.1f} s wall")

    result = {
        "runs_per_s_per_core_ideal": round(speed["ideal_batched"]["runs_per_s_per_core"], 1),
        "runs_per_s_per_core_testbed": round(speed["testbed_batched"]["runs_per_s_per_core"], 1),
        "runs_per_s_per_core_ideal_single": round(speed["ideal_single"]["runs_per_s_per_core"], 1),
        "runs_per_s_per_core_testbed_single": round(speed["testbed_single"]["runs_per_s_per_core"], 1),
        "runs_per_s_per_core_testbed_paper_gains": round(speed["testbed_paper_gains_batched"]["runs_per_s_per_core"],
                                                         1),
        "testbed_controller": {"kind": "strain_rate", **TESTBED_GAINS_NOTE},
        "speedup_vs_single": round(speed["ideal_single"]["wall_ms_per_run"] / speed["ideal_batched"]["wall_ms_per_run"],
                                   2),
        "speedup_vs_single_testbed": round(speed["testbed_single"]["wall_ms_per_run"]
                                           / speed["testbed_batched"]["wall_ms_per_run"], 2),
        "mc_1000_s": round(w_mc, 2), "mc_1000_cpu_s": round(c_mc, 2), "mc_plants": args.mc,
        "mc_1000_single_est_s": round(single_est, 2),
        "max_rel_diff": float(f"{max_rel:.3g}"),
        "rhs_per_run": round(rhs_per_run), "rhs_per_run_by_loop": tb_rhs, "rhs_per_sample": round(rhs_per_run / (samples - 1), 2),
        "samples_per_run": round(samples),
        "breakdown_ms": {k: round(v, 3) for k, v in breakdown.items()},
        "schemes": schemes,
        "first_run_fresh_s": round(first, 3), "warm_run_s": round(warm, 3),
        "first_minus_warm_s": round(first - warm, 3),
        "main_job_s": main_job_s, "main_job_command": MAIN_JOB_COMMAND, "baseline": base,
        "cores": numba.get_num_threads(), "batch_plants": BATCH_PLANTS, "reps": args.reps,
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "recursion_ms": round(recursion_ms, 3), "issue_recursion_ms": ISSUE_RECURSION_MS,
        "speed": {k: {kk: round(vv, 2) if isinstance(vv, float) else vv for kk, vv in v.items()}
                  for k, v in speed.items()},
        "targets": TARGETS,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
