"""Forward-dynamics right-hand side speed, q'' = M^{-1}(W u - h - K q), Table-1 arm (2 links x 2 modes).

Prints evaluations per second, measured in this process, for
  * flexopt's compiled kernel (the recursive model; for 2 links its straight-line
    terms, ``backend="auto"``), called from Python one state at a time and inside
    a compiled loop (what the integrators see);
  * the same with the generic kernels (``backend="generic"``, one compilation
    for every structure);
  * TODAY'S GENERATOR: the symbolic Lagrangian's generated code
    (flexopt.model.codegen, the test oracle) with the forward-dynamics assembly
    it used (Cholesky), compiled here exactly as the package did before;
  * a plain numpy reference written the obvious way: sympy.lambdify of the
    symbolic M(q), h(q, q') to numpy, then numpy.linalg.solve.
Rounds are interleaved and the ratios are medians over rounds (the machine may
be loaded).  The last line is one JSON object.  Targets: >= 200,000
evaluations/s from Python, >= 20x the numpy reference, and no slower than
today's generator (ratio >= 1) in both figures.
"""

from __future__ import annotations

import json
import time

import numba
import numpy as np
import sympy as sp

from flexopt.model import codegen, symbolic
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import table1
from flexopt.numerics.linalg import cholesky_solve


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


def todays_forward_dynamics(n: int, modes: tuple[int, ...]):
    """The forward dynamics as flexopt compiled it before the recursive model (generated code + Cholesky)."""
    kern = codegen.load_numeric(n, modes, False)
    mass_matrix, bias = kern.mass_matrix, kern.bias
    N = n + sum(modes)

    @numba.njit
    def forward_dynamics(q, qd, u, p, K, D, out):
        M = np.empty((N, N))
        h = np.empty(N)
        r = np.empty(N)
        mass_matrix(q, p, M)
        bias(q, qd, p, h)
        for i in range(N):
            s = -h[i]
            for j in range(N):
                s -= K[i, j] * q[j] + D[i, j] * qd[j]
            if i < n:
                s += u[i]
            r[i] = s
        return cholesky_solve(M, r, out)

    return forward_dynamics


def main():
    model = ArmModel(table1())
    generic = ArmModel(table1(), backend="generic")
    N, n = model.N, model.n
    rng = np.random.default_rng(0)
    states = np.concatenate([rng.uniform(-np.pi, np.pi, (64, n)), rng.normal(0, 0.05, (64, model.ne)),
                             rng.normal(0, 0.5, (64, N))], axis=1)
    u = np.array([1.0, -0.3])
    out = np.empty(N)
    K, D = model.K, model.D
    old_p = symbolic.parameter_vector(model.arm, model.mode_shapes)
    kernels = {
        "flexopt": (model.kernels.forward_dynamics, model.params),
        "generic": (generic.kernels.forward_dynamics, generic.params),
        "today": (todays_forward_dynamics(n, model.modes), old_p),
    }
    for fd, p in kernels.values():
        _compiled_loop(fd, states, u, p, K, D, out, 10)

    def python_calls(fd, p, n_calls):
        for i in range(n_calls):
            x = states[i & 63]
            fd(x[:N], x[N:], u, p, K, D, out)

    sa = codegen.symbolic_arm(n, model.modes, False)
    M_f = sp.lambdify([sa.q, sa.p], sa.M, "numpy")
    h_f = sp.lambdify([sa.q, sa.qd, sa.p], sa.h, "numpy")
    W = model.W

    def reference(q, qd):
        M = np.asarray(M_f(q, old_p), dtype=float)
        h = np.asarray(h_f(q, qd, old_p), dtype=float).ravel()
        return np.linalg.solve(M, W @ u - h - K @ q - D @ qd)

    diffs = {}
    for name, (fd, p) in kernels.items():
        d = 0.0
        for x in states[:16]:
            fd(x[:N], x[N:], u, p, K, D, out)
            ref = reference(x[:N], x[N:])
            d = max(d, float(np.max(np.abs(out - ref)) / max(1.0, np.max(np.abs(ref)))))
        diffs[name] = d

    def reference_calls(n_calls):
        for i in range(n_calls):
            xx = states[i & 63]
            reference(xx[:N], xx[N:])

    py = {k: [] for k in kernels}
    jit = {k: [] for k in kernels}
    for _ in range(7):  # interleaved rounds
        for name, (fd, p) in kernels.items():
            t = time.perf_counter()
            python_calls(fd, p, 20_000)
            py[name].append(20_000 / (time.perf_counter() - t))
            t = time.perf_counter()
            _compiled_loop(fd, states, u, p, K, D, out, 200_000)
            jit[name].append(200_000 / (time.perf_counter() - t))
    t = time.perf_counter()
    reference_calls(2_000)
    r_ref = 2_000 / (time.perf_counter() - t)
    best = {k: (max(py[k]), max(jit[k])) for k in kernels}
    ratio_py = float(np.median(np.array(py["flexopt"]) / np.array(py["today"])))
    ratio_jit = float(np.median(np.array(jit["flexopt"]) / np.array(jit["today"])))
    ratio_gen_jit = float(np.median(np.array(jit["generic"]) / np.array(jit["today"])))
    print(f"arm: {model.arm.name}, N = {N} generalized coordinates, flexopt backend {model.backend!r}")
    print(f"{'':38s} {'Python calls/s':>15s} {'compiled loop/s':>16s}")
    for name, label in (("flexopt", "flexopt (recursive, straight-line)"), ("generic", "flexopt generic kernels"),
                        ("today", "today's generator (sympy, oracle)")):
        print(f"{label:38s} {best[name][0]:15,.0f} {best[name][1]:16,.0f}")
    print(f"{'plain numpy reference (lambdify)':38s} {r_ref:15,.0f}")
    print(f"ratio flexopt / today's generator     : {ratio_py:6.2f}x (Python calls), {ratio_jit:6.2f}x (compiled loop)")
    print(f"ratio generic / today's generator     : {ratio_gen_jit:6.2f}x (compiled loop)")
    print(f"ratio flexopt / numpy reference       : {best['flexopt'][0] / r_ref:6.1f}x (Python calls)")
    print("max relative |q'' - q''_reference|   : " + ", ".join(f"{k} {v:.1e}" for k, v in diffs.items()))
    r_py, r_jit = best["flexopt"]
    result = {
        "bench": "model_rhs",
        "backend": model.backend,
        "evals_per_s_python_calls": round(r_py),
        "evals_per_s_compiled_loop": round(r_jit),
        "evals_per_s_generic_compiled_loop": round(best["generic"][1]),
        "evals_per_s_today_python_calls": round(best["today"][0]),
        "evals_per_s_today_compiled_loop": round(best["today"][1]),
        "evals_per_s_numpy_reference": round(r_ref),
        "ratio_to_today_python_calls": round(ratio_py, 2),
        "ratio_to_today_compiled_loop": round(ratio_jit, 2),
        "ratio_generic_to_today_compiled_loop": round(ratio_gen_jit, 2),
        "ratio_python_calls": round(r_py / r_ref, 1),
        "max_rel_diff_vs_reference": max(diffs.values()),
        "target_evals_per_s": 200_000,
        "target_ratio": 20,
        "meets_target": bool(r_py >= 200_000 and r_py / r_ref >= 20 and ratio_py >= 1.0 and ratio_jit >= 1.0),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
