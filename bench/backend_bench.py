"""Benchmark: execution backends (issue 10): closed-loop runs per core, a 1000-plant Monte Carlo on the
serial, process and Dask backends, a fresh Dask worker's first task, and the paper study end to end.

* runs_per_s_per_core: the paper's run (Table-1 arm, quintic Theta (0, 0) -> (pi/2, pi/2), t_f = 5 s,
  planned once by ``backward_recursion``, t_after = 2 s: 7 s at a 2 ms zero-order hold, paper gains, on
  ``Perturbation.paper()``) by ``ClosedLoop.summary``; median CPU time of the thread over REPS runs (load
  on other cores does not count).
* Monte Carlo: 1000 perturbed plants (EI x U(0.8, 1.2), tip masses x U(0.9, 1.1), joint errors
  U(-0.01, 0.01) rad, dq0 = 1e-3, noise; one seed each) in chunks of CHUNK plants per task
  (``summarise_plants``, the chunk task of ``run_plants``, with the ClosedLoop prepared once), mapped by ``ProcessBackend(2)`` (forked after the
  kernels are compiled here) and by ``DaskBackend(2)`` (a 2-worker LocalCluster, started and warmed
  before the clock starts), wall time of ``map``; serial: SERIAL plants in this process, scaled to 1000
  (the per-plant cost is constant).  The busier worker's CPU time is printed too, and the ratios on CPU
  time (``*_cpu``: what the wall-time ratios are on free cores; on a shared machine the wall times of
  runs a few minutes apart see different loads).
* fresh_worker_extra_s: a fresh 1-worker LocalCluster without the warm-up plugin; wall time of its first
  study run task (the same closed loop, as ``execute_task`` data) minus that of the same task again.
  worker_warmup_s: the ``WarmKernels`` plugin's warm-up on another fresh worker (what a study waits
  for once per worker instead).  Both are compile (or cache-load) time: <= 1 s needs the compile cache.
* paper_study_s: ``flexopt run studies/paper.toml --no-report -j 2`` in a fresh process into an empty
  results directory (``--skip-paper`` leaves it out), with the metadata's plan/run/sweep split.

Absolute figures depend on the machine's load (ratios are measured back to back in this process).
The last line is one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # per-core figures (before numpy is imported)

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from functools import lru_cache  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from flexopt.control import ConstantGain, backward_recursion  # noqa: E402
from flexopt.model.dynamics import ArmModel  # noqa: E402
from flexopt.model.links import table1  # noqa: E402
from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions, summarise_plants  # noqa: E402
from flexopt.studies import DaskBackend, ProcessBackend, execute_task  # noqa: E402
from flexopt.trajectories import quintic  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
THETA0, THETAF, TF = [0.0, 0.0], [math.pi / 2, math.pi / 2], 5.0
REPS = 15
PLANTS = 1000
CHUNK = 50
SERIAL = 100
TARGETS = {"runs_per_s_per_core": 25.0, "dask_over_process": 1.3, "serial_over_dask": 1.7,
           "fresh_worker_extra_s": 1.0, "paper_study_s": 30.0}


# ---------------------------------------------------------------------------- the run and its plants
@lru_cache(maxsize=1)
def setup():
    """(model, plan, ClosedLoop) of the paper's run: the plan sampled once for many plants."""
    model = ArmModel(table1())
    plan = backward_recursion(model, quintic(THETA0, THETAF, TF))
    loop = ClosedLoop(plan, ConstantGain.paper(), SimulationOptions(sample_period=0.002, t_after=2.0))
    return model, plan, loop


def mc_perturbations(count: int, seed: int = 2024) -> list[Perturbation]:
    """The Monte Carlo plants (as branch i10c's closed_loop_bench)."""
    rng = np.random.default_rng(seed)
    return [Perturbation(m_tip_scale=float(rng.uniform(0.9, 1.1)), EI_scale=float(rng.uniform(0.8, 1.2)),
                         dtheta0=tuple(float(v) for v in rng.uniform(-0.01, 0.01, 2)), dq0=1e-3,
                         noise_theta=1.6e-5, noise_dtheta=1.6e-5, seed=i) for i in range(count)]


def mc_chunk(task) -> dict:
    """Task: ``summarise_plants`` (the chunk task of ``run_plants``) on (loop, arm, plants); residual peaks,
    the thread's CPU time and the worker's pid."""
    loop, arm, perts = task
    c = time.thread_time()
    peaks = [float(s.metrics.residual_peak) for s in summarise_plants(loop, arm, perts)]
    return {"peaks": peaks, "cpu_s": time.thread_time() - c, "pid": os.getpid()}


def chunks(perts) -> list:
    model, _, loop = setup()
    return [(loop, model.arm, perts[i:i + CHUNK]) for i in range(0, len(perts), CHUNK)]


def busiest_cpu(results) -> float:
    per: dict = {}
    for r in results:
        per[r["pid"]] = per.get(r["pid"], 0.0) + r["cpu_s"]
    return max(per.values())


def peaks_of(results) -> np.ndarray:
    return np.array([v for r in results for v in r["peaks"]])


def run_task_data() -> dict:
    """The same closed loop as a study run task (plain data, what a Dask worker receives)."""
    traj = quintic(THETA0, THETAF, TF)
    plan = {"x": traj.breakpoints.tolist(), "c": traj.coefficients.tolist(), "name": "quintic"}
    return {"task": "run", "arm": {"preset": "table1", "modes": 2}, "theta0": THETA0, "thetaf": THETAF,
            "rtol": 1e-8, "atol": 1e-10, "planner": {"kind": "quintic"}, "trajectory": plan,
            "controller": {"kind": "constant", "Kp": [13.0, 10.0], "Kd": [0.2, 0.2]},
            "simulation": {"sample_period": 0.002, "t_after": 2.0, "rtol": 1e-8, "atol": 1e-10, "seed": 0},
            "scenario": {"name": "disturbed", "preset": "paper"}, "series": False}


def _timed(backend, fn, item) -> float:
    t = time.perf_counter()
    r = backend.map(fn, [item])[0]
    assert r["status"] == "success", r
    return time.perf_counter() - t


# ---------------------------------------------------------------------------- parts
def per_core() -> dict:
    model, _, loop = setup()
    pert = Perturbation.paper()
    t = time.perf_counter()
    loop.summary(model, pert)
    first = time.perf_counter() - t
    for _ in range(2):
        loop.summary(model, pert)
    cpu, wall = [], []
    for _ in range(REPS):
        c, w = time.thread_time(), time.perf_counter()
        loop.summary(model, pert)
        cpu.append(time.thread_time() - c)
        wall.append(time.perf_counter() - w)
    ms = 1e3 * float(np.median(cpu))
    print(f"closed loop (ClosedLoop.summary, the Monte Carlo path): first call {first:.2f} s; {ms:.1f} ms CPU "
          f"(median of {REPS}; wall {1e3 * np.median(wall):.1f} ms) -> {1e3 / ms:.1f} runs/s per core "
          f"(target >= {TARGETS['runs_per_s_per_core']:g})")
    return {"run_ms": ms, "runs_per_s_per_core": 1e3 / ms}


def monte_carlo() -> dict:
    perts = mc_perturbations(PLANTS)
    parts = chunks(perts)
    mc_chunk(chunks(perts[:2])[0])  # compiled and prepared here before the pool forks
    t = time.perf_counter()
    serial = [mc_chunk(c) for c in chunks(perts[:SERIAL])]
    serial_s = (time.perf_counter() - t) * PLANTS / SERIAL
    with ProcessBackend(workers=2, start_method="fork", warmup=False) as pb:
        t = time.perf_counter()
        proc = pb.map(mc_chunk, parts)
        process_s = time.perf_counter() - t
    with DaskBackend(workers=2) as db:
        t = time.perf_counter()
        db.warm_up([{"arm": {"preset": "table1", "modes": 2}}])  # the worker plugin
        db.map(mc_chunk, chunks(perts[:1]) + chunks(perts[1:2]))  # each worker's nominal model (memoised)
        warm_s = time.perf_counter() - t
        t = time.perf_counter()
        dask = db.map(mc_chunk, parts)
        dask_s = time.perf_counter() - t
    serial_cpu_s = sum(r["cpu_s"] for r in serial) * PLANTS / SERIAL
    same = bool(np.array_equal(peaks_of(proc), peaks_of(dask))
                and np.array_equal(peaks_of(serial), peaks_of(proc)[:SERIAL]))
    print(f"Monte Carlo, {PLANTS} plants in {len(parts)} tasks of {CHUNK}: serial {serial_s:.1f} s "
          f"(from {SERIAL}), process(2) {process_s:.1f} s (busier worker CPU {busiest_cpu(proc):.1f} s), "
          f"dask(2) {dask_s:.1f} s (busier worker CPU {busiest_cpu(dask):.1f} s; cluster warm-up {warm_s:.1f} s "
          f"not counted); identical results: {same}")
    print(f"  dask/process {dask_s / process_s:.2f} (target <= {TARGETS['dask_over_process']:g}), "
          f"serial/dask {serial_s / dask_s:.2f} (target >= {TARGETS['serial_over_dask']:g}); on CPU time "
          f"(what the wall times are on free cores): serial {serial_cpu_s:.1f} s / busier dask worker "
          f"{busiest_cpu(dask):.1f} s = {serial_cpu_s / busiest_cpu(dask):.2f}")
    return {"mc_plants": PLANTS, "mc_chunk": CHUNK, "mc_serial_s": serial_s, "mc_process_s": process_s,
            "mc_dask_s": dask_s, "mc_dask_warmup_s": warm_s, "dask_over_process": dask_s / process_s,
            "serial_over_dask": serial_s / dask_s, "mc_identical": same,
            "mc_process_busiest_cpu_s": busiest_cpu(proc), "mc_dask_busiest_cpu_s": busiest_cpu(dask),
            "mc_serial_cpu_s": serial_cpu_s, "serial_over_dask_cpu": serial_cpu_s / busiest_cpu(dask),
            "dask_over_process_cpu": busiest_cpu(dask) / busiest_cpu(proc)}


def fresh_worker() -> dict:
    task = run_task_data()
    with DaskBackend(workers=1, warm=False) as db:
        first = _timed(db, execute_task, task)
        again = min(_timed(db, execute_task, task) for _ in range(3))
    with DaskBackend(workers=1) as db:
        t = time.perf_counter()
        db.warm_up([task])
        plugin_s = time.perf_counter() - t
        timings = db.client.run(lambda dask_worker: [p.timings for n, p in dask_worker.plugins.items()
                                                     if n.startswith("flexopt-warm-")])
        warmed_first = _timed(db, execute_task, task)
    stages = next(iter(timings.values()))[0] or {}
    print(f"fresh Dask worker, no warm-up: first run task {first:.2f} s, warm {again:.2f} s -> extra "
          f"{first - again:.2f} s (target <= {TARGETS['fresh_worker_extra_s']:g} s)")
    print(f"  with the WarmKernels plugin: warm-up {plugin_s:.2f} s on the worker "
          f"({', '.join(f'{k} {v:.2f}' for k, v in stages.items())}), then the first task {warmed_first:.2f} s")
    return {"fresh_first_task_s": first, "warm_task_s": again, "fresh_worker_extra_s": first - again,
            "worker_warmup_s": plugin_s, "warm_stages": stages, "warmed_first_task_s": warmed_first}


def paper_study() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "paper"
        cmd = [sys.executable, "-m", "flexopt.cli", "run", str(ROOT / "studies" / "paper.toml"), "--out-dir", str(out),
               "--no-report", "--quiet", "-j", "2"]
        t = time.perf_counter()
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        seconds = time.perf_counter() - t
        meta = json.loads((out / "metadata.json").read_text()) if (out / "metadata.json").exists() else {}
    tm = meta.get("timings", {})
    print(f"paper study (fresh process, 2 workers): {seconds:.1f} s, exit {r.returncode}; plan "
          f"{tm.get('plan_s', float('nan')):.1f} s, runs {tm.get('run_s', float('nan')):.1f} s, sweep "
          f"{tm.get('sweep_s', float('nan')):.1f} s (target <= {TARGETS['paper_study_s']:g} s on the issue's machine)")
    if r.returncode != 0:
        print(r.stderr[-2000:])
    return {"paper_study_s": seconds, "paper_exit_code": r.returncode,
            "paper_phases_s": {k: tm.get(k) for k in ("plan_s", "run_s", "sweep_s")}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-paper", action="store_true", help="leave the paper study out (minutes on a slow machine)")
    args = ap.parse_args()
    # the task functions travel by reference: Dask's spawned workers import this file as a module
    here = str(Path(__file__).resolve().parent)
    os.environ["PYTHONPATH"] = os.pathsep.join([here] + [p for p in [os.environ.get("PYTHONPATH")] if p])
    sys.path.insert(0, here)
    import backend_bench as mod

    out = {**mod.per_core(), **mod.monte_carlo(), **mod.fresh_worker()}
    out.update(paper_study() if not args.skip_paper else {"paper_study_s": None})
    out["targets"] = TARGETS
    out["cpu_count"] = os.cpu_count()
    print(json.dumps(out, sort_keys=True))


if __name__ == "__main__":
    main()
