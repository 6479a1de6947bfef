"""How much geared rotor inertia makes the testbed's 5 ms sampling stable with the paper's gains (issue 13).

The testbed (Sec. 4.1) sampled at 5 ms with Kp = (13, 10), Kd = (0.2, 0.2).  In
the Table-1 model that loop is unstable: at high frequency joint 2 is a small
inertia (hub 2.25e-4 kg m^2 plus what the clamped modes leave) and sampled
velocity feedback needs Kd Ts < 2 J.  A DC servo behind a gear adds its rotor
inertia J_m N^2 on the joint (:class:`flexopt.model.Actuator`).  This bench:

1. the spectral radius rho of the linearised sampled loop
   (:func:`flexopt.simulation.stability.sampled_loop_spectral_radius`, exact
   velocity, worst of Theta = 0, pi/4, pi/2) at 5 ms against J_m N^2 on joint 2
   and on both joints, nominal and paper-disturbed plant;
2. the smallest J_m N^2 on joint 2 with rho < 1 (bisection), also with the
   testbed's filtered velocity difference, and what it means for a motor
   (a 25 mm DC motor has J_m ~ 1e-6 kg m^2: the gear ratio that gives it);
3. closed-loop runs at 5 ms (quintic, t_f = 5 s, Sec. 3.2) without and with
   twice that inertia: without, the tips keep vibrating (residual peak in the
   2 s after t_f); with, the residual is that of the 2 ms controller;
4. viscous joint friction on joint 2 instead of the inertia (plant only): the
   smallest b with rho < 1 (continuous damping acts between the samples too).
The last line is one JSON object.
"""

from __future__ import annotations

import json
import time

import numpy as np

from flexopt.control import ConstantGain, backward_recursion
from flexopt.model import Actuator, ArmModel, table1
from flexopt.simulation import Perturbation, SimulationOptions, simulate
from flexopt.simulation.stability import sampled_loop_spectral_radius
from flexopt.trajectories import quintic

TS = 0.005
THETAS = [np.zeros(2), np.full(2, np.pi / 4), np.full(2, np.pi / 2)]
GAIN = ConstantGain.paper()
J_MOTOR = 1.08e-6  # kg m^2: rotor of a 25 mm precious-metal-brush DC motor (e.g. maxon RE 25 class)


def arm_with(J1: float, J2: float, b2: float = 0.0):
    return table1().with_actuators((Actuator(rotor_inertia=J1), Actuator(rotor_inertia=J2, viscous=b2)))


def rho(arm, options, disturbed: bool = False) -> float:
    model = ArmModel(arm)
    if disturbed:
        model = Perturbation.paper(model).plant(model)
    return max(sampled_loop_spectral_radius(model, GAIN, options, th) for th in THETAS)


def threshold(options, lo=0.0, hi=1e-3, disturbed=False, tol=1e-7, make=lambda v: arm_with(0.0, v)) -> float:
    """Smallest value v (J_m N^2 on joint 2 by default) with rho(make(v)) < 1 (rho decreases with v)."""
    if rho(make(hi), options, disturbed) >= 1.0:
        return float("nan")
    while hi - lo > tol * max(hi, 1e-12) * 1e3:
        mid = 0.5 * (lo + hi)
        if rho(make(mid), options, disturbed) < 1.0:
            hi = mid
        else:
            lo = mid
    return hi


def run(arm, options):
    model = ArmModel(arm)
    rec = backward_recursion(model, quintic([0.0, 0.0], [np.pi / 2, np.pi / 2], 5.0))
    return simulate(model, rec, GAIN, options)


def main():
    start = time.perf_counter()
    exact = SimulationOptions(sample_period=TS, t_after=2.0)
    diff = SimulationOptions(sample_period=TS, t_after=2.0, velocity="difference", velocity_filter_hz=50.0)
    rho0 = rho(table1(), exact)
    print(f"Table 1, Ts = {TS * 1e3:g} ms, paper gains Kp = (13, 10), Kd = (0.2, 0.2): rho = {rho0:.4f} (unstable)")
    print(f"\n{'J_m N^2 (kg m^2)':>18s} {'joint 2 only':>14s} {'both joints':>12s} {'joint 2, disturbed':>19s}")
    table = []
    for J in (1e-5, 3e-5, 1e-4, 1.5e-4, 2e-4, 5e-4, 1e-3):
        r2, rb, rd = rho(arm_with(0.0, J), exact), rho(arm_with(J, J), exact), rho(arm_with(0.0, J), exact, True)
        table.append({"J_reflected": J, "rho_joint2": r2, "rho_both": rb, "rho_joint2_disturbed": rd})
        print(f"{J:18.1e} {r2:14.6f} {rb:12.6f} {rd:19.6f}")
    Jx = threshold(exact)
    Jd = threshold(exact, disturbed=True)
    Jf = threshold(diff)
    hub2 = table1().links[1].J_hub
    print(f"\nsmallest J_m N^2 on joint 2 for rho < 1 at 5 ms: {Jx:.3e} kg m^2 (exact velocity, nominal), "
          f"{Jd:.3e} (paper-disturbed plant), {Jf:.3e} (filtered difference, 50 Hz)")
    print(f"  = {Jx / hub2:.2f} x the Table-1 hub inertia of joint 2 ({hub2:.3g} kg m^2); with a rotor of "
          f"{J_MOTOR:.2e} kg m^2 a gear ratio N >= {np.sqrt(Jx / J_MOTOR):.1f}")
    rho_2x = rho(arm_with(0.0, 2 * Jx), exact)
    print("\nclosed loop at 5 ms, quintic t_f = 5 s (paper gains):")
    bare = run(table1(), exact)
    geared = run(arm_with(0.0, 2 * Jx), exact)
    for name, r in (("Table 1", bare), (f"J_m N^2 = {2 * Jx:.2e} on joint 2", geared)):
        m = r.metrics
        print(f"  {name:34s} status {r.status!r:>40s}  final error {m.final_joint_error:.4g} rad, "
              f"residual tip {m.residual_peak:.4g} m")
    print("\nviscous joint friction on joint 2 instead (plant only, no added inertia):")
    fric = []
    for b in (0.05, 0.1, 0.2, 1.0):
        r = rho(arm_with(0.0, 0.0, b), exact)
        fric.append({"viscous": b, "rho": r})
        print(f"  b = {b:5.2f} N m s/rad: rho = {r:.4f}")
    bx = threshold(exact, hi=1.0, make=lambda v: arm_with(0.0, 0.0, v))
    print(f"  smallest b for rho < 1: {bx:.3f} N m s/rad ({bx / GAIN.Kd[1]:.2f} x Kd_2)")
    print(f"({time.perf_counter() - start:.1f} s)")
    print(json.dumps({
        "bench": "actuators",
        "sample_period_s": TS,
        "rho_table1": rho0,
        "rotor_inertia_threshold_joint2": Jx,
        "rotor_inertia_threshold_joint2_disturbed": Jd,
        "rotor_inertia_threshold_joint2_filtered_difference": Jf,
        "threshold_over_hub_inertia": Jx / hub2,
        "gear_ratio_for_25mm_motor": float(np.sqrt(Jx / J_MOTOR)),
        "rho_at_twice_threshold": rho_2x,
        "closed_loop_table1_status": bare.status,
        "closed_loop_geared_status": geared.status,
        "closed_loop_geared_final_error_rad": geared.metrics.final_joint_error,
        "closed_loop_geared_residual_tip_m": geared.metrics.residual_peak,
        "sweep": table,
        "viscous_only": fric,
        "viscous_threshold_joint2": bx,
    }))


if __name__ == "__main__":
    main()
