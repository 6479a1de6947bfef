"""Forward-dynamics right-hand side speed, q'' = M^{-1}(W u - h - K q), Table-1 arm.

Prints evaluations per second for
  * flexopt's compiled kernel called from Python, one state at a time;
  * the same kernel inside a compiled loop (what the integrators see);
  * a plain numpy reference written the obvious way: sympy.lambdify of the
    same symbolic M(q), h(q, q') to numpy, then numpy.linalg.solve.
The last line is one JSON object.  Target: >= 200,000 evaluations/s and >= 20x the reference.
"""

from __future__ import annotations

import json
import time

import numba
import numpy as np
import sympy as sp

from flexopt.model import codegen
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import table1


def rate(fn, n_calls, repeats=5):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn(n_calls)
        best = min(best, time.perf_counter() - t)
    return n_calls / best


@numba.njit
def _compiled_loop(fd, states, u, p, K, D, out, n_calls):
    acc = 0.0
    m = states.shape[0]
    for i in range(n_calls):
        x = states[i % m]
        N = x.shape[0] // 2
        fd(x[:N], x[N:], u, p, K, D, out)
        acc += out[0]
    return acc


def main():
    model = ArmModel(table1())
    N, n = model.N, model.n
    rng = np.random.default_rng(0)
    states = np.concatenate([rng.uniform(-np.pi, np.pi, (64, n)), rng.normal(0, 0.05, (64, model.ne)),
                             rng.normal(0, 0.5, (64, N))], axis=1)
    u = np.array([1.0, -0.3])
    k = model.kernels
    out = np.empty(N)
    p, K, D = model.params, model.K, model.D

    def python_calls(n_calls):
        fd = k.forward_dynamics
        for i in range(n_calls):
            x = states[i & 63]
            fd(x[:N], x[N:], u, p, K, D, out)

    _compiled_loop(k.forward_dynamics, states, u, p, K, D, out, 10)

    def compiled_calls(n_calls):
        _compiled_loop(k.forward_dynamics, states, u, p, K, D, out, n_calls)

    sa = codegen.symbolic_arm(n, model.modes, False)
    M_f = sp.lambdify([sa.q, sa.p], sa.M, "numpy")
    h_f = sp.lambdify([sa.q, sa.qd, sa.p], sa.h, "numpy")
    W = model.W

    def reference(q, qd):
        M = np.asarray(M_f(q, p), dtype=float)
        h = np.asarray(h_f(q, qd, p), dtype=float).ravel()
        return np.linalg.solve(M, W @ u - h - K @ q - D @ qd)

    x = states[3]
    qdd_ref = reference(x[:N], x[N:])
    k.forward_dynamics(x[:N], x[N:], u, p, K, D, out)
    max_diff = float(np.max(np.abs(out - qdd_ref)))

    def reference_calls(n_calls):
        for i in range(n_calls):
            xx = states[i & 63]
            reference(xx[:N], xx[N:])

    r_py = rate(python_calls, 100_000)
    r_jit = rate(compiled_calls, 1_000_000)
    r_ref = rate(reference_calls, 3_000, repeats=3)
    print(f"arm: {model.arm.name}, N = {N} generalized coordinates")
    print(f"compiled kernel, called from Python : {r_py:12,.0f} evaluations/s")
    print(f"compiled kernel, in a compiled loop : {r_jit:12,.0f} evaluations/s")
    print(f"plain numpy reference (lambdify)    : {r_ref:12,.0f} evaluations/s")
    print(f"ratio (Python calls / reference)    : {r_py / r_ref:12.1f}x")
    print(f"ratio (compiled loop / reference)   : {r_jit / r_ref:12.1f}x")
    print(f"max |q''_flexopt - q''_reference|   : {max_diff:.2e}")
    result = {
        "bench": "model_rhs",
        "evals_per_s_python_calls": round(r_py),
        "evals_per_s_compiled_loop": round(r_jit),
        "evals_per_s_numpy_reference": round(r_ref),
        "ratio_python_calls": round(r_py / r_ref, 1),
        "ratio_compiled_loop": round(r_jit / r_ref, 1),
        "max_abs_diff": max_diff,
        "target_evals_per_s": 200_000,
        "target_ratio": 20,
        "meets_target": bool(r_py >= 200_000 and r_py / r_ref >= 20),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
