"""The paper's Sec. 4.2 simulations as tables, plus the speed of the closed-loop simulator.

Table-1 arm, Theta (0, 0) -> (pi/2, pi/2), quintic, nominal plant without
damping and the disturbed plant of ``Perturbation.paper()``; the method
(backward recursion + Eq. 10 feedforward) against rigid computed torque and
a ZVD-shaped quintic, all with the same joint PD: the experiment's constant
gains and the Sec. 4.2 scheduled gain (along the method's desired motion).

Runs use a 0.1 ms zero-order hold (practically continuous control): at the
testbed's 5 ms the sampled velocity feedback on joint 2 is beyond its
stability bound 2 J_2 / Ts in this model (section "testbed sampling" below).

Speed: one 7 s closed-loop run with the 5 ms ZOH, flexopt's compiled sample
loop against a plain Python loop calling scipy ``solve_ivp(DOP853)`` on each
hold interval with the model's numeric right-hand side (same tolerances; the
final states are compared).  The last line is one JSON object.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pandas as pd
from scipy.integrate import solve_ivp

from flexopt.control import ConstantGain, schedule_gain
from flexopt.model import ArmModel, table1
from flexopt.simulation import (
    PLANNERS,
    Perturbation,
    SimulationOptions,
    metrics_table,
    simulate,
    tf_sweep,
    zoh_velocity_gain_limit,
)

TH0 = np.zeros(2)
THF = np.array([np.pi / 2, np.pi / 2])
FAST = SimulationOptions(sample_period=1e-4, output_period=1e-3, t_after=2.0)
TESTBED = SimulationOptions()  # 5 ms zero-order hold


def python_zoh_loop(model, source, gain, options):
    """Reference: the same ZOH controller, one scipy solve_ivp call per hold interval."""
    n, N = model.n, model.N
    Ts = options.sample_period
    t = 0.0 + Ts * np.arange(int(np.ceil((source.tf + options.t_after) / Ts - 1e-9)) + 1)
    d = source.desired(t)
    g = gain.sample(t)
    y = np.zeros(2 * N)
    y[:n] = d.theta[0]
    for k in range(t.size - 1):
        u = d.u_ff[k] + g.Kp[k] * (d.theta[k] - y[:n]) + g.Kd[k] * (d.dtheta[k] - y[N:N + n])
        sol = solve_ivp(lambda tt, x: model.rhs(tt, x, u), (t[k], t[k + 1]), y, method="DOP853",
                        rtol=options.rtol, atol=options.atol)
        y = sol.y[:, -1]
    return y


def main() -> None:
    pd.set_option("display.width", 200)
    pd.set_option("display.max_columns", 30)
    pd.set_option("display.float_format", lambda v: f"{v:.3g}")
    model = ArmModel(table1())
    lengths = np.array([link.length for link in model.arm.links])

    # ---------------------------------------------------------------- Fig. 3 sweep
    sweep = tf_sweep(model, TH0, THF)
    print("== Fig. 3: initial elastic error |e|^2 = |Q_d(t0)|^2 + |Q_d'(t0)|^2 of the quintic")
    for tf in (1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 7.0, 8.0):
        print(f"  t_f = {tf:3.1f} s   |e|^2 = {sweep.e2_at(tf):10.4g}   envelope = "
              f"{sweep.envelope[int(np.argmin(abs(sweep.tf - tf)))]:10.4g}")
    print(f"  critical t_f = {sweep.critical_tf} s (largest t_f whose right envelope >= "
          f"{sweep.threshold:g} x the t_f = {sweep.tf[-1]:g} s level, i.e. |e|^2 >= {sweep.level:.3g}); "
          f"{sweep.tf.size} recursions in {sweep.seconds:.2f} s")

    # ---------------------------------------------------------------- closed-loop table
    rows = []
    t_start = time.perf_counter()
    for tf in (5.0, 3.0):
        sources = {name: PLANNERS[name](model, TH0, THF, tf) for name in PLANNERS}
        gains = {"paper": ConstantGain.paper(), "scheduled": schedule_gain(model, sources["method"])}
        for plant in ("nominal", "disturbed"):
            pert = Perturbation.paper() if plant == "disturbed" else None
            for gname, gain in gains.items():
                for name, src in sources.items():
                    res = simulate(model, src, gain, FAST, pert)
                    rows.append(({"tf_s": tf, "plant": plant, "gain": gname, "planner": name}, res))
    seconds_table = time.perf_counter() - t_start
    df = metrics_table(rows)
    df = df.loc[:, ~df.columns.duplicated()]
    cols = ["tf_s", "plant", "gain", "planner", "status", "final_error_rad", "end_error_rad",
            "residual_peak_tip1_m", "residual_peak_tip2_m", "residual_rms_tip1_m", "residual_rms_tip2_m",
            "peak_u1_Nm", "peak_u2_Nm", "e2", "peak_deflection_ratio_desired", "peak_deflection_ratio_sim",
            "zoh_gain_ratio", "valid"]
    print(f"\n== closed loop, 0.1 ms ZOH, t_after = {FAST.t_after:g} s ({len(rows)} runs in {seconds_table:.1f} s)")
    print(df[cols].to_string(index=False))

    def res_of(tf, plant, gain, planner):
        r = df[(df.tf_s == tf) & (df.plant == plant) & (df.gain == gain) & (df.planner == planner)].iloc[0]
        return np.array([r.residual_peak_tip1_m, r.residual_peak_tip2_m])

    print("\n== residual peak ratios baseline / method (per link), t_f = 5 s")
    ratios = {}
    for plant in ("nominal", "disturbed"):
        for gname in ("paper", "scheduled"):
            m = res_of(5.0, plant, gname, "method")
            for base in ("rigid", "zvd"):
                r = res_of(5.0, plant, gname, base) / m
                ratios[f"{base}_over_method_{plant}_{gname}"] = r.min()
                print(f"  {plant:9s} {gname:9s} {base:5s}: {r[0]:6.2f} {r[1]:6.2f}")
    m5 = res_of(5.0, "nominal", "scheduled", "method")
    print(f"  method, nominal, scheduled gain: residual peak / link length = {m5 / lengths}")

    # ---------------------------------------------------------------- testbed sampling
    print("\n== testbed sampling (5 ms ZOH): joint velocity-gain bound 2 J/Ts")
    lim = zoh_velocity_gain_limit(model, TESTBED.sample_period, THF)
    print(f"  Kd bound at Theta_f: joint 1 {lim[0]:.3g}, joint 2 {lim[1]:.3g} N m s/rad "
          f"(paper constant Kd = 0.2, scheduled Kd = 0.5 k ~ 4)")
    src5 = PLANNERS["method"](model, TH0, THF, 5.0)
    for label, gain in (("paper Kd", ConstantGain.paper()),
                        ("Kd_2 = 0.15", ConstantGain(Kp=[13.0, 10.0], Kd=[0.2, 0.15]))):
        r = simulate(model, src5, gain, TESTBED)
        print(f"  method t_f=5, {label:12s}: status {r.status}, ratio {r.metrics.zoh_gain_ratio:.3g}, "
              f"residual peak {r.metrics.residual_peak_tip} m")

    # ---------------------------------------------------------------- speed
    gain = ConstantGain(Kp=[13.0, 10.0], Kd=[0.2, 0.15])
    simulate(model, src5, gain, TESTBED)  # warm-up
    times = []
    for _ in range(5):
        t = time.perf_counter()
        res = simulate(model, src5, gain, TESTBED)
        times.append(time.perf_counter() - t)
    sim_ms = 1e3 * float(np.median(times))
    t = time.perf_counter()
    y_ref = python_zoh_loop(model, src5, gain, TESTBED)
    ref_ms = 1e3 * (time.perf_counter() - t)
    y_fast = res.state()[-1] if res.options.effective_output_period == TESTBED.sample_period else None
    diff = float(np.max(np.abs(y_fast - y_ref))) if y_fast is not None else float("nan")
    print(f"\n== speed: 7 s run, 5 ms ZOH, {res.stats.n_samples} samples, {res.stats.n_rhs} RHS evaluations")
    print(f"  flexopt compiled loop: {sim_ms:.1f} ms (median of 5, whole simulate() call)")
    print(f"  python loop + scipy solve_ivp per interval: {ref_ms:.0f} ms")
    print(f"  speedup: {ref_ms / sim_ms:.0f}x; max |x_flexopt - x_scipy| at the end: {diff:.2e}")

    print(json.dumps({
        "critical_tf_s": sweep.critical_tf,
        "e2_tf2": sweep.e2_at(2.0), "e2_tf3": sweep.e2_at(3.0), "e2_tf5": sweep.e2_at(5.0),
        "residual_peak_method_tf5_m": float(m5.max()),
        **{f"ratio_{k}": float(v) for k, v in ratios.items()},
        "zoh5ms_kd2_bound": float(lim[1]),
        "sim_ms": sim_ms, "scipy_loop_ms": ref_ms, "speedup": ref_ms / sim_ms, "state_diff": diff,
    }))


if __name__ == "__main__":
    main()
