"""The paper's Sec. 4.2 simulations as tables, plus the speed of the closed-loop simulator.

Table-1 arm, Theta (0, 0) -> (pi/2, pi/2), quintic, nominal plant without
damping and the disturbed plant of ``Perturbation.paper()``; the method
(backward recursion + Eq. 10 feedforward) against rigid computed torque and
a ZVD-shaped quintic, all with the same joint PD: the experiment's constant
gains and the Sec. 4.2 scheduled gain (along the method's desired motion).

Sampling: the constant gains run with the default digital controller
(``SimulationOptions()``: 2 ms zero-order hold, exact joint velocity), the
scheduled gain (Kd ~ 4-5) at 0.1 ms.  At the testbed's 5 ms the paper's
gains are unstable in this model whatever the velocity estimate: section
"testbed sampling" prints the spectral radius of the linearised sampled loop
(``flexopt.simulation.stability``) against Ts and the velocity estimate
(exact, or the filtered backward difference of the measured angles), and
simulations with the testbed's measurement chain.

Speed: one 7 s closed-loop run with a 5 ms ZOH and a gain stable there
(Kd_2 = 0.15), flexopt's compiled sample loop against a plain Python loop
calling scipy ``solve_ivp(DOP853)`` on each hold interval with the model's
numeric right-hand side (same tolerances; the final states are compared),
and the compiled loop with the testbed estimate against the exact velocity
(same run at 2 ms).  The last line is one JSON object.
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
from flexopt.simulation.stability import check_sampled_loop

TH0 = np.zeros(2)
THF = np.array([np.pi / 2, np.pi / 2])
DEFAULT = SimulationOptions()  # 2 ms zero-order hold, exact velocity
FAST = SimulationOptions(sample_period=1e-4, output_period=1e-3, t_after=2.0)
TESTBED = SimulationOptions(sample_period=0.005)  # the testbed's period
CHAIN = dict(velocity="difference", encoder_counts=(14400, 2000))  # the testbed's measurement chain
OPTIONS = {"paper": DEFAULT, "scheduled": FAST}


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
                opts = OPTIONS[gname]
                for name, src in sources.items():
                    res = simulate(model, src, gain, opts, pert)
                    rows.append(({"tf_s": tf, "plant": plant, "gain": gname, "Ts_ms": 1e3 * opts.sample_period,
                                  "planner": name}, res))
    seconds_table = time.perf_counter() - t_start
    df = metrics_table(rows)
    df = df.loc[:, ~df.columns.duplicated()]
    cols = ["tf_s", "plant", "gain", "Ts_ms", "planner", "status", "final_error_rad", "end_error_rad",
            "residual_peak_tip1_m", "residual_peak_tip2_m", "residual_rms_tip1_m", "residual_rms_tip2_m",
            "peak_u1_Nm", "peak_u2_Nm", "e2", "peak_deflection_ratio_desired", "peak_deflection_ratio_sim",
            "zoh_gain_ratio", "sampled_spectral_radius", "valid"]
    print(f"\n== closed loop: paper gains at the default {1e3 * DEFAULT.sample_period:g} ms ZOH, scheduled gain at "
          f"{1e3 * FAST.sample_period:g} ms; t_after = {FAST.t_after:g} s ({len(rows)} runs in {seconds_table:.1f} s)")
    print(df[cols].to_string(index=False, formatters={"sampled_spectral_radius": "{:.7f}".format}))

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
    p5 = res_of(5.0, "nominal", "paper", "method")
    print(f"  method, nominal, scheduled gain: residual peak / link length = {m5 / lengths}")
    print(f"  method, nominal, paper gains:    residual peak / link length = {p5 / lengths}")

    # ---------------------------------------------------------------- testbed sampling
    src5 = PLANNERS["method"](model, TH0, THF, 5.0)
    rigid5 = PLANNERS["rigid"](model, TH0, THF, 5.0)
    paper = ConstantGain.paper()
    disturbed = Perturbation.paper().plant(model)
    lim = zoh_velocity_gain_limit(model, TESTBED.sample_period, THF)
    print("\n== testbed sampling: spectral radius of the linearised sampled loop, paper gains, max over 5 points")
    print("   of the t_f = 5 s motion and over the nominal and disturbed plants (< 1: stable)")
    print(f"  5 ms joint velocity-gain bound 2 J/Ts at Theta_f: joint 1 {lim[0]:.3g}, joint 2 {lim[1]:.3g} N m s/rad "
          f"(paper Kd = 0.2)")
    estimates = [("exact", None), ("difference", None)] + [("difference", fc) for fc in (100.0, 50.0, 30.0, 20.0,
                                                                                          10.0, 5.0)]
    header = "".join(f"{('exact' if v == 'exact' else 'diff' if fc is None else f'{fc:g} Hz'):>10s}"
                     for v, fc in estimates)
    print(f"  {'Ts':>7s}{header}")
    radius = {}
    for Ts in (1e-3, 2e-3, 2.5e-3, 3e-3, 4e-3, 5e-3):
        cells = []
        for v, fc in estimates:
            o = SimulationOptions(sample_period=Ts, velocity=v, velocity_filter_hz=fc)
            r = max(check_sampled_loop(p, src5, paper, o).max_spectral_radius for p in (model, disturbed))
            radius[(Ts, v, fc)] = r
            cells.append(f"{r:10.6f}")
        print(f"  {1e3 * Ts:5.1f}ms" + "".join(cells))
    sched5 = schedule_gain(model, src5)
    print(f"  scheduled gain (k {sched5.k.min():.3g}-{sched5.k.max():.3g}, Kd = k/2) at 5 ms: " + ", ".join(
        f"{'exact' if v == 'exact' else 'diff' if fc is None else f'{fc:g} Hz'} "
        f"{check_sampled_loop(model, src5, sched5, SimulationOptions(sample_period=5e-3, velocity=v, velocity_filter_hz=fc)).max_spectral_radius:.3g}"
        for v, fc in (("exact", None), ("difference", None), ("difference", 30.0), ("difference", 10.0),
                      ("difference", 5.0))))
    sched_ts = [Ts for Ts in (1e-4, 1.5e-4, 2e-4, 3e-4, 5e-4, 1e-3)
                if check_sampled_loop(model, src5, sched5, SimulationOptions(sample_period=Ts)).stable]
    print(f"  scheduled gain, exact velocity: stable at Ts in {[1e3 * t for t in sched_ts]} ms (grid 0.1-1 ms)")

    print("\n== testbed measurement chain in simulation (method and rigid CT, t_f = 5 s, paper gains, nominal)")
    chain = {}
    for label, o in (("default 2 ms, exact", DEFAULT),
                     ("1 ms, encoders + diff 50 Hz", SimulationOptions(sample_period=1e-3, velocity_filter_hz=50.0,
                                                                         **CHAIN)),
                     ("2 ms, encoders + diff 100 Hz", SimulationOptions(sample_period=2e-3, velocity_filter_hz=100.0,
                                                                          **CHAIN)),
                     ("5 ms, exact", TESTBED),
                     ("5 ms, encoders + diff 20 Hz", SimulationOptions(sample_period=5e-3, velocity_filter_hz=20.0,
                                                                         **CHAIN))):
        rm, rr = simulate(model, src5, paper, o), simulate(model, rigid5, paper, o)
        chain[label] = rm.metrics.residual_peak
        print(f"  {label:30s} rho {rm.metrics.sampled_spectral_radius:9.6f}  method residual peak "
              f"{np.array2string(rm.metrics.residual_peak_tip, formatter={'float_kind': '{:.3g}'.format})} m, "
              "rigid/method "
              f"{np.array2string(rr.metrics.residual_peak_tip / rm.metrics.residual_peak_tip, precision=2)}, "
              f"final error {rm.metrics.final_joint_error:.3g} rad")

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
    loop_ms = {}
    for label, o in (("exact", DEFAULT), ("difference", SimulationOptions(velocity_filter_hz=50.0, **CHAIN))):
        simulate(model, src5, paper, o)
        loop_ms[label] = 1e3 * min(simulate(model, src5, paper, o).stats.seconds for _ in range(7))
    print(f"  compiled loop, 2 ms, 7 s run: exact velocity {loop_ms['exact']:.1f} ms, encoders + filtered difference "
          f"{loop_ms['difference']:.1f} ms (min of 7; ratio {loop_ms['difference'] / loop_ms['exact']:.2f})")

    print(json.dumps({
        "critical_tf_s": sweep.critical_tf,
        "e2_tf2": sweep.e2_at(2.0), "e2_tf3": sweep.e2_at(3.0), "e2_tf5": sweep.e2_at(5.0),
        "residual_peak_method_tf5_m": float(m5.max()),
        "residual_peak_method_tf5_paper_default_m": float(p5.max()),
        "default_sample_period_s": DEFAULT.sample_period,
        "rho_5ms_exact": radius[(5e-3, "exact", None)],
        "rho_5ms_best_filtered_difference": min(v for k, v in radius.items() if k[0] == 5e-3 and k[1] == "difference"),
        "rho_2ms_exact": radius[(2e-3, "exact", None)],
        "residual_peak_chain_m": chain,
        **{f"ratio_{k}": float(v) for k, v in ratios.items()},
        "zoh5ms_kd2_bound": float(lim[1]),
        "sim_ms": sim_ms, "scipy_loop_ms": ref_ms, "speedup": ref_ms / sim_ms, "state_diff": diff,
        "loop_ms_exact": loop_ms["exact"], "loop_ms_difference": loop_ms["difference"],
        "loop_ratio_difference_over_exact": loop_ms["difference"] / loop_ms["exact"],
    }))


if __name__ == "__main__":
    main()
