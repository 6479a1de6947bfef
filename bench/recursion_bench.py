"""Benchmark: one backward recursion (Eq. 11-12) of the Table-1 arm, compiled vs scipy.

Quintic Theta (0, 0) -> (pi/2, pi/2), t_f = 3 s, rtol = 1e-8, atol = 1e-10.
Times ``backward_recursion`` (compiled RHS + compiled DOP853, after warm-up,
median of >= 20 runs) against ``scipy.integrate.solve_ivp(method="DOP853")``
with the obvious numpy right-hand side (model.mass_matrix / model.bias, the M_ee
block solved by np.linalg.solve, trajectory via JointTrajectory.evaluate), same
tolerances, in the same process.  Prints the figures, the difference in Q_d(t0),
and ONE JSON object as the last line.
"""

from __future__ import annotations

import json
import time

import numpy as np
from scipy.integrate import solve_ivp

from flexopt.control import backward_recursion
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import table1
from flexopt.trajectories import quintic

RTOL, ATOL, TF = 1e-8, 1e-10, 3.0
TARGET_MS = 10.0


def numpy_rhs(model, traj):
    n, ne = model.n, model.ne
    K_ee, D_ee = model.K[n:, n:], model.D[n:, n:]

    def rhs(t, y):
        s = traj.evaluate(t)
        Q, dQ = y[:ne], y[ne:]
        q = np.concatenate([s.theta, Q])
        qd = np.concatenate([s.dtheta, dQ])
        M = model.mass_matrix(q)
        h = model.bias(q, qd)
        r = -(M[n:, :n] @ s.ddtheta + h[n:] + D_ee @ dQ + K_ee @ Q)
        return np.concatenate([dQ, np.linalg.solve(M[n:, n:], r)])

    return rhs


def main() -> None:
    model = ArmModel(table1())
    traj = quintic([0.0, 0.0], [np.pi / 2, np.pi / 2], TF)
    t = time.perf_counter()
    rec = backward_recursion(model, traj, rtol=RTOL, atol=ATOL)
    print(f"first call (compile + run): {time.perf_counter() - t:.2f} s, status {rec.status}")
    for _ in range(3):
        backward_recursion(model, traj, rtol=RTOL, atol=ATOL)
    times = []
    for _ in range(30):
        t = time.perf_counter()
        rec = backward_recursion(model, traj, rtol=RTOL, atol=ATOL)
        times.append(time.perf_counter() - t)
    rec_ms = 1e3 * float(np.median(times))

    rhs = numpy_rhs(model, traj)
    y_end = np.zeros(2 * model.ne)
    sp_times = []
    for _ in range(5):
        t = time.perf_counter()
        sol = solve_ivp(rhs, (TF, 0.0), np.zeros(2 * model.ne), method="DOP853", rtol=RTOL, atol=ATOL)
        sp_times.append(time.perf_counter() - t)
        y_end = sol.y[:, -1]
    sp_ms = 1e3 * float(np.median(sp_times))
    diff = float(np.abs(y_end - np.r_[rec.Q0, rec.dQ0]).max())
    scale = float(np.abs(np.r_[rec.Q0, rec.dQ0]).max())

    print(f"backward_recursion : median {rec_ms:.3f} ms over {len(times)} runs "
          f"(min {1e3 * min(times):.3f}, max {1e3 * max(times):.3f}); "
          f"{rec.stats.n_steps} steps, {rec.stats.n_rhs} RHS evaluations, {rec.stats.n_rejected} rejected")
    print(f"scipy solve_ivp    : median {sp_ms:.1f} ms over {len(sp_times)} runs; "
          f"{sol.nfev} RHS evaluations, status {sol.status} "
          f"(flexopt counts 3 more per step for the dense output: "
          f"{rec.stats.n_rhs - 3 * rec.stats.n_steps} without them)")
    print(f"speed-up           : {sp_ms / rec_ms:.0f}x")
    print(f"tolerances         : rtol {RTOL:g}, atol {ATOL:g}")
    print(f"e2 = |Q_d(t0)|^2 + |Q_d'(t0)|^2 = {rec.e2:.6g}; peak deflection ratio {rec.peak_deflection_ratio:.4f}")
    print(f"max |y_scipy(t0) - y_flexopt(t0)| = {diff:.3e} (max |y(t0)| = {scale:.3g})")
    print(json.dumps({
        "recursion_ms": round(rec_ms, 4), "scipy_ms": round(sp_ms, 2), "speedup": round(sp_ms / rec_ms, 1),
        "n_rhs": int(rec.stats.n_rhs), "scipy_nfev": int(sol.nfev), "e2": rec.e2, "q0_diff": diff,
        "rtol": RTOL, "atol": ATOL, "target_ms": TARGET_MS, "meets_target": bool(rec_ms < TARGET_MS),
    }))


if __name__ == "__main__":
    main()
