"""How the model's cost grows with the number of links: time to a ready model, and the RHS cost against N.

For n = 2..6 links with 2 modes each (a chain of steel strips of decreasing
size, see ``arm_of``):

* ``ready_s``: a FRESH process on ONE core (CPU affinity {0}), with an EMPTY
  cache (a temporary ``FLEXOPT_CACHE``: no generated code, no compiled
  kernel), builds the ``ArmModel`` and evaluates ``mass_matrix``, ``bias``,
  ``forward_dynamics`` and the plant right-hand side: generation (tracing)
  plus compilation, timed inside the process (interpreter and imports
  reported apart);
  ``ready_cpu_s`` is the same interval in the process's CPU time (on a
  shared machine the wall time includes waiting for the core);
* ``warm_s``: the same in another fresh process, cache now populated;
* RHS cost: one evaluation of the plant right-hand side (forward dynamics) in
  a compiled loop, in this process, for the default backend and for the
  generic kernels; the exponent p of cost ~ N^p is fitted by least squares on
  log-log axes over n = 2..6 (N = n + n_e = 3 n).

The symbolic generator this replaces took 76 s + 16 s (generate + compile)
for 3 x 2 and 684 s + 270 s for 4 x 2 (issue 13; not rerun here).  The last
line is one JSON object with ``ready_s`` and ``rhs_exponent`` (the larger of
the two fitted exponents).  Targets: ready <= 30 s for 4 x 2, <= 120 s for
6 x 2, exponent <= 3.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np

from flexopt.model.dynamics import ArmModel
from flexopt.model.links import Arm, Link

STRUCTURES = [(n, 2) for n in range(2, 7)]

_CHILD = r"""
import os, sys, time, json
t_start = time.perf_counter()
os.sched_setaffinity(0, {0})
import numpy as np
from flexopt.model.dynamics import ArmModel
sys.path.insert(0, %(bench_dir)r)
from scaling_bench import arm_of
t_import = time.perf_counter(); c_import = time.process_time()
model = ArmModel(arm_of(%(n)d, %(m)d))
N, n = model.N, model.n
q = np.full(N, 0.1); qd = np.full(N, 0.2); u = np.ones(n)
model.mass_matrix(q); model.bias(q, qd); model.forward_dynamics(q, qd, u)
model.rhs(0.0, np.concatenate([q, qd]), u)
t_ready = time.perf_counter(); c_ready = time.process_time()
print(json.dumps({"import_s": t_import - t_start, "ready_s": t_ready - t_import,
                  "ready_cpu_s": c_ready - c_import, "backend": model.backend}))
"""


def arm_of(n: int, modes: int) -> Arm:
    """n steel strips, 1.0 m down to 0.5 m long, stiffness and loads decreasing towards the tip."""
    links = []
    for i in range(n):
        s = 1.0 - 0.5 * i / max(n - 1, 1)          # 1 .. 0.5
        width, thick = 0.05 * s, 0.004 * s
        links.append(Link(length=1.0 * s, rho=7850 * width * thick, EI=210e9 * width * thick**3 / 12,
                          m_tip=0.6 * s, J_tip=2e-3 * s, J_hub=1e-3 * s, n_modes=modes))
    return Arm(tuple(links), name=f"chain{n}x{modes}")


def fresh_process(n: int, m: int, cache: str) -> dict:
    env = dict(os.environ, FLEXOPT_CACHE=cache, NUMBA_CACHE_DIR=os.path.join(cache, "numba-default"))
    code = _CHILD % {"bench_dir": os.path.dirname(os.path.abspath(__file__)), "n": n, "m": m}
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["process_s"] = time.perf_counter() - t
    return res


@numba.njit
def _loop(rhs, y, args, out, n_calls):
    acc = 0.0
    for i in range(n_calls):
        y[0] = 1e-3 * (i % 7)
        rhs(0.0, y, args, out)
        acc += out[-1]
    return acc


def rhs_cost(model: ArmModel, seconds: float = 0.4) -> float:
    """Seconds per plant RHS evaluation in a compiled loop (best of 5)."""
    rng = np.random.default_rng(1)
    y = np.concatenate([rng.uniform(-1, 1, model.n), rng.normal(0, 0.01, model.ne), rng.normal(0, 0.3, model.N)])
    args = (np.ones(model.n), model.params, model.K, model.D)
    out = np.empty(2 * model.N)
    rhs = model.kernels.plant_rhs
    _loop(rhs, y, args, out, 10)
    t = time.perf_counter()
    _loop(rhs, y, args, out, 1000)
    per = max((time.perf_counter() - t) / 1000, 1e-9)
    calls = max(int(seconds / per), 1000)
    best = np.inf
    for _ in range(5):
        t = time.perf_counter()
        _loop(rhs, y, args, out, calls)
        best = min(best, (time.perf_counter() - t) / calls)
    return best


def _exponent(N, cost) -> float:
    return float(np.polyfit(np.log(N), np.log(cost), 1)[0])


def main():
    ready, ready_cpu, warm, rows = {}, {}, {}, []
    for n, m in STRUCTURES:
        key = f"{n}x{m}"
        with tempfile.TemporaryDirectory(prefix="flexopt-cold-") as cache:
            cold = fresh_process(n, m, cache)
            again = fresh_process(n, m, cache)
        ready[key] = round(cold["ready_s"], 2)
        ready_cpu[key] = round(cold["ready_cpu_s"], 2)
        warm[key] = round(again["ready_s"], 2)
        print(f"{key}: backend {cold['backend']:9s} ready {cold['ready_s']:7.2f} s cold, "
              f"{again['ready_s']:5.2f} s warm; cold CPU {cold['ready_cpu_s']:6.2f} s (imports {cold['import_s']:.2f} s, whole process "
              f"{cold['process_s']:.1f} s)", flush=True)
        rows.append((n, m, cold["backend"]))
    N, c_auto, c_gen = [], [], []
    print(f"\n{'arm':6s} {'N':>3s} {'backend':9s} {'RHS (auto)':>12s} {'RHS (generic)':>14s}")
    for n, m, backend in rows:
        arm = arm_of(n, m)
        a, g = ArmModel(arm), ArmModel(arm, backend="generic")
        ca, cg = rhs_cost(a), rhs_cost(g)
        N.append(a.N)
        c_auto.append(ca)
        c_gen.append(cg)
        print(f"{n}x{m:<4d} {a.N:3d} {a.backend:9s} {ca * 1e6:9.2f} us {cg * 1e6:11.2f} us", flush=True)
    p_auto, p_gen = _exponent(N, c_auto), _exponent(N, c_gen)
    print(f"fitted exponent of RHS cost vs N: {p_auto:.2f} (default backend), {p_gen:.2f} (generic kernels)")
    ok = ready["4x2"] <= 30 and ready["6x2"] <= 120 and max(p_auto, p_gen) <= 3
    # on a shared machine the wall time includes waiting for the core; the CPU time is what one idle core pays
    ok_cpu = ready_cpu["4x2"] <= 30 and ready_cpu["6x2"] <= 120 and max(p_auto, p_gen) <= 3
    print(json.dumps({
        "bench": "scaling",
        "ready_s": ready,
        "ready_cpu_s": ready_cpu,
        "warm_ready_s": warm,
        "rhs_us": {f"{n}x{m}": round(c * 1e6, 3) for (n, m, _), c in zip(rows, c_auto)},
        "rhs_us_generic": {f"{n}x{m}": round(c * 1e6, 3) for (n, m, _), c in zip(rows, c_gen)},
        "N": dict(zip([f"{n}x{m}" for n, m, _ in rows], N)),
        "rhs_exponent": round(max(p_auto, p_gen), 3),
        "rhs_exponent_auto": round(p_auto, 3),
        "rhs_exponent_generic": round(p_gen, 3),
        "targets": {"ready_4x2_s": 30, "ready_6x2_s": 120, "rhs_exponent": 3},
        "meets_target": bool(ok),
        "meets_target_cpu": bool(ok_cpu),
    }))


if __name__ == "__main__":
    main()
