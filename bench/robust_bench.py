"""Benchmark: plans that survive the real plant (issue 11) -- run-to-run adaptation and robust planning.

The paper's Table-1 arm, Theta (0, 0) -> (pi/2, pi/2), t_f = 5 s and 3 s, a 2 ms
zero-order hold, t_after = 2 s.  Plants:

* nominal: the planning model, no errors;
* params only: the paper's disturbed parameters (m_tip +10 %, EI -20 %), no
  initial errors, no noise;
* disturbed: the paper's disturbed plant (parameters, delta theta(t0) = 1e-2,
  delta q_i1(t0) = 1e-3, uniform noise 1.6e-5 on angles and velocities);
* Monte Carlo: MC_N plants, EI x U(0.8, 1.2), tip masses x U(0.9, 1.2), joint
  errors U(-0.01, 0.01), the paper's dq0 and noise (one seed each): p90 of the
  residual tip.

Remedies:

* the method (baseline): the optimal m = 5 plan (Eq. 16, least squares to
  J <= 1e-6 J_quintic) on the nominal model, its recursion and feedforward;
* adaptive (``flexopt.planners.adaptive.adapt``): run, identify the tip-mass and
  EI scales from the run's sensors (noisy angles, commanded torques, strain
  gauges with +-0.1 mm uniform noise), re-plan (recursion + Eq. 16) on the
  identified model; ITER re-plans.  Controller: Kp = (13, 10), Kd = (0.4, 0.4),
  inside joint 2's sampled-loop bound at 2 ms; the paper's gains (Kd = 0.2)
  reported next to it.  ``nominal_residual_mm``: the same loop on the nominal plant;
* PD design (``flexopt.planners.robust.design_gains``): for the method's plan,
  Kp = s x the paper's, Kd = f x the sampled-loop bound 2 J_j / Ts (per joint:
  joint 1's bound is ~18 N m s/rad, joint 2's ~0.44), the candidate with the least
  mean peak residual over the ensemble below whose joints settle within 0.02 rad;
* robust (``flexopt.planners.robust``): mean closed-loop residual over the 4
  corners + centre of m_tip x [1.0, 1.2], EI x [0.8, 1.0] in a 2 s window, the
  feedforward torque softly bounded by 1.4x the method's peak; shooting over
  Eq. (15) (m = 5) from the method's plan, Gauss-Newton with a forward-difference
  Jacobian every 3rd iterate and Broyden updates between, to convergence (at most ROBUST_ITER evaluations),
  from the J = 0 plan closest to the quintic, with the default proximal term.
  Variants: [kd04] the Kd = 0.4 controller, tip only; [designed] (the remedy) the
  gains designed on the ensemble for the start plan and the joint error in the
  objective (1 mrad ~ 1 mm), the feedforward on the nominal model; the same with
  the feedforward on the ensemble-mean model is measured next to it (its start
  plan, and so its designed gains and its torque bound, differ: the objectives
  are not comparable, so the remedy is declared, not picked).

* with ``--collocation``: the robust problem at t_f = 3 s (the same ensemble,
  m = 5, Kd = 0.4, window 1 s, the 1.4x soft torque bound) by the multi-scenario
  collocation (``flexopt.planners.robust_collocation``, continuous PD, NFE
  elements on the motion): build and solve seconds, its own J_R against the
  shooting objective of the same B with continuous control (the discretisation
  gap) and the 2 ms sampled objective of that B against the shooting planner's
  optimum.  Appended to the JSON as ``collocation``.

Absolute times depend on the machine's load (CPU time of this process is printed
beside the wall time); the residuals do not.  The last line is one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from flexopt.control import ConstantGain  # noqa: E402
from flexopt.model.dynamics import ArmModel  # noqa: E402
from flexopt.model.links import table1  # noqa: E402
from flexopt.planners.adaptive import adapt, optimal_replanner  # noqa: E402
from flexopt.planners.robust import Ensemble, RobustPlanProblem, design_gains  # noqa: E402
from flexopt.planners.robust_collocation import RobustCollocationProblem  # noqa: E402
from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions  # noqa: E402
from flexopt.simulation.closed_loop import zoh_velocity_gain_limit  # noqa: E402

TH0, THF = [0.0, 0.0], [math.pi / 2, math.pi / 2]
PAPER = ConstantGain(np.array([13.0, 10.0]), np.array([0.2, 0.2]))
STIFF = ConstantGain(np.array([13.0, 10.0]), np.array([0.4, 0.4]))
PARAMS = Perturbation(m_tip_scale=1.10, EI_scale=0.80)
MODEL = ArmModel(table1(2))
MC: list = []
JOINT_WEIGHT = 1.0  # robust objective: 1 mrad of joint error weighs as 1 mm of residual tip
REMEDY = ("designed", "nominal")  # the robust remedy: designed gains, feedforward on the nominal model
TARGETS = {"params_only_mm": 0.5, "disturbed_mm": 2.0, "robust_disturbed_mm": 5.0, "nominal_mm": 1.5,
           "identified_rel_err": 0.02, "robust_plan_s": 60.0, "peak_u_ratio": 1.5}


def mc_plants(n: int, seed: int = 11) -> list[Perturbation]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        out.append(Perturbation(m_tip_scale=float(rng.uniform(0.9, 1.2)), EI_scale=float(rng.uniform(0.8, 1.2)),
                                dtheta0=tuple(rng.uniform(-0.01, 0.01, 2)), dq0=1e-3, noise_theta=1.6e-5,
                                noise_dtheta=1.6e-5, seed=100 + i))
    return out


def residual(loop: ClosedLoop, model: ArmModel, pert: Perturbation):
    s = loop.summary(model, pert)
    return float(s.metrics.residual_peak) * 1e3, np.asarray(s.metrics.peak_u, float), s.metrics.sampled_spectral_radius


def evaluate(source, gain, u_method) -> dict:
    """Residual peak (mm) of one plan and gain on the nominal, params-only and disturbed plants, the MC p90,
    the disturbed plant's joint error at t_f + t_after, and the peak torque against the method's."""
    loop = ClosedLoop(source, gain, SimulationOptions())
    nom, u, _ = residual(loop, MODEL, Perturbation())
    d = loop.summary(MODEL, Perturbation.paper()).metrics
    mc = [residual(loop, MODEL, p)[0] for p in MC]
    return {"nominal": nom, "params": residual(loop, MODEL, PARAMS)[0], "disturbed": float(d.residual_peak) * 1e3,
            "disturbed_end_joint_error_rad": float(d.end_joint_error),
            "p90": float(np.percentile(mc, 90)) if mc else None, "u_ratio": float(np.max(u / u_method))}


def fmt(row: dict) -> str:
    """One line of :func:`evaluate`'s figures."""
    p90 = "n/a" if row["p90"] is None else f"{row['p90']:.2f}"
    return (f"nominal {row['nominal']:.3f} mm, params only {row['params']:.2f} mm, disturbed {row['disturbed']:.2f} mm "
            f"(joints settle to {row['disturbed_end_joint_error_rad']:.4f} rad), MC p90 {p90} mm, peak u "
            f"x{row['u_ratio']:.2f} of the method's")


def collocation_section(model: ArmModel, tf: float, nfe: int, opts: SimulationOptions, shooting_J=None,
                        shooting_s=None, m: int = 5, ens: Ensemble | None = None, u_limit_ratio: float | None = 1.4,
                        max_iter: int = 200) -> dict:
    """The robust problem at ``tf`` by multi-scenario collocation: timings, the gap, the sampled objective."""
    if ens is None:
        ens = Ensemble.from_ranges({"m_tip_scale": [1.0, 1.2], "EI_scale": [0.8, 1.0]}, "corners")
    t0, c0 = time.perf_counter(), time.process_time()
    prob = RobustCollocationProblem(model, TH0, THF, tf, m, ens, STIFF, window=1.0, statistic="mean",
                                    u_limit_ratio=u_limit_ratio, nfe=nfe, max_iter=max_iter)
    r = prob.solve()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sampled = RobustPlanProblem(model, TH0, THF, tf, m, ens, STIFF, replace(opts, t_after=1.0), statistic="mean",
                                stride=5, u_limit_ratio=u_limit_ratio, limit_weight=prob.limit_weight)
    sampled.u_limit = prob.shooting.u_limit  # the same bound (1.4x the start plan's peaks)
    J_sampled = sampled.cost(r.B)
    out = {"tf": tf, "plants": ens.size, "nfe": r.nfe, "window_nfe": r.window_nfe, "ncp": r.ncp, "status": r.status,
           "iterations": r.iterations, "build_s": r.build_seconds, "solve_s": r.solve_seconds,
           "start_s": r.start_seconds, "check_s": r.check_seconds, "wall_s": wall, "cpu_s": cpu,
           "J_start": r.J_robust_start, "J_collocation": r.J_robust, "J_shooting_continuous": r.J_robust_shooting,
           "gap": r.gap, "J_sampled_2ms": J_sampled, "J_shooting_planner_2ms": shooting_J,
           "per_plant_collocation": r.per_plant.tolist(), "per_plant_continuous": r.per_plant_shooting.tolist()}
    if shooting_s:
        out["wall_ratio_to_shooting"] = wall / shooting_s
    print(f"-- robust by multi-scenario collocation, t_f = {tf:g} s, {ens.size} plants, nfe {r.nfe} + {r.window_nfe} "
          f"x {r.ncp} ({r.status}, {r.iterations} Ipopt iterations): build {r.build_seconds:.1f} s, solve "
          f"{r.solve_seconds:.1f} s, start {r.start_seconds:.1f} s, check {r.check_seconds:.1f} s ({wall:.1f} s wall, "
          f"{cpu:.1f} s CPU); J_R start {r.J_robust_start:.4g} -> collocation {r.J_robust:.4g}, shooting (continuous) "
          f"{r.J_robust_shooting:.4g} mm^2 (gap {100 * r.gap:+.2f} %); the same B on the 2 ms loop {J_sampled:.4g}"
          + (f" against the shooting planner's {shooting_J:.4g}" if shooting_J is not None else "") + " mm^2",
          flush=True)
    return out


COLLOCATION_CASES = {  # keyword arguments of collocation_section
    "study": lambda: {},
    "agreement": lambda: {"m": 2, "ens": Ensemble.from_ranges({"EI_scale": [0.9, 1.0]}, "corners", center=False),
                          "u_limit_ratio": None},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=2, help="re-plans of the adaptive remedy")
    ap.add_argument("--robust-iter", type=int, default=400,
                    help="Gauss-Newton evaluations of the robust plan at most (it runs to its convergence test)")
    ap.add_argument("--mc", type=int, default=40, help="Monte Carlo plants")
    ap.add_argument("--tf", type=float, nargs="+", default=[5.0, 3.0])
    ap.add_argument("--replan-torque-weight", type=float, default=0.0,
                    help="re-plan on J~ = J + w (1/t_f) int sum (u/u_max)^2, u_max = (20, 2) N m (0: on J, to 1e-6 J_quintic)")
    ap.add_argument("--skip-robust", action="store_true", help="the adaptive remedy only")
    ap.add_argument("--collocation", action="store_true", help="also the multi-scenario collocation at t_f = 3 s")
    ap.add_argument("--collocation-nfe", type=int, default=30, help="its finite elements on the motion")
    ap.add_argument("--collocation-case", choices=tuple(COLLOCATION_CASES), default="study",
                    help="study: robust.toml's problem (5 plants, m = 5, the 1.4x torque bound; Ipopt does not "
                         "finish); agreement: 2 plants EI x {0.9, 1.0}, m = 2, no torque bound")
    ap.add_argument("--collocation-only", action="store_true", help="only the collocation section (then its JSON)")
    args = ap.parse_args()
    if args.collocation_only:
        res = collocation_section(MODEL, 3.0, args.collocation_nfe, SimulationOptions(),
                                  **COLLOCATION_CASES[args.collocation_case]())
        print(json.dumps({"collocation": {"case": args.collocation_case, **res}}))
        return
    model = MODEL
    opts = SimulationOptions()
    Ts = opts.sample_period
    bound = zoh_velocity_gain_limit(model, Ts, np.asarray(TH0))
    print(f"sampled-loop velocity-gain bound at Ts = {Ts * 1e3:g} ms: Kd < {np.round(bound, 3).tolist()} N m s/rad "
          f"(paper's Kd = {PAPER.Kd.tolist()}, remedy's Kd = {STIFF.Kd.tolist()})")
    mc = mc_plants(args.mc)
    MC[:] = mc
    w = float(args.replan_torque_weight)

    def adaptive_replanner(tf):
        """The adaptive remedy's re-planner: Eq. (16) on J (to 1e-6 J_quintic), or on J~ with the torque term."""
        if w > 0:
            return optimal_replanner(TH0, THF, tf, target_ratio=None, torque_weight=w, u_max=[20.0, 2.0],
                                     maxiter=60)
        return optimal_replanner(TH0, THF, tf)

    def p90(loop):
        return float(np.percentile([residual(loop, model, p)[0] for p in mc], 90)) if mc else None

    out: dict = {k: {} for k in ("params_only_residual_mm", "disturbed_residual_mm", "nominal_residual_mm",
                                 "disturbed_residual_paper_gains_mm", "method_disturbed_residual_mm",
                                 "method_nominal_residual_mm", "method_disturbed_kd04_residual_mm", "method_params_only_residual_mm",
                                 "robust_disturbed_residual_mm", "robust_nominal_residual_mm",
                                 "robust_params_only_residual_mm", "robust_mc_p90_mm", "method_mc_p90_mm",
                                 "adaptive_after_1_mm", "adaptive_peak_u_ratio", "adaptive_nominal_peak_u_ratio", "robust_peak_u_ratio",
                                 "spectral_radius_remedy", "spectral_radius_paper",
                                 "robust_variants", "robust_feedforward", "robust_gains",
                                 "robust_disturbed_end_joint_error_rad", "method_designed_gains")}
    rel_errs = []
    robust_plan_s = {}
    robust_cpu_s = {}
    for tf in args.tf:
        key = f"{tf:g}"
        replan = optimal_replanner(TH0, THF, tf)
        # ------------------------------------------------------------ the method (baseline)
        t0 = time.perf_counter()
        plan = replan(model)
        loop_m = ClosedLoop(plan.recursion, STIFF, opts)
        loop_p = ClosedLoop(plan.recursion, PAPER, opts)
        _, _, rho_s = residual(loop_m, model, Perturbation())
        nom_m, u_m, rho_p = residual(loop_p, model, Perturbation())  # the method: the paper's gains
        out["method_nominal_residual_mm"][key] = nom_m
        out["method_params_only_residual_mm"][key] = residual(loop_p, model, PARAMS)[0]
        out["method_disturbed_residual_mm"][key] = residual(loop_p, model, Perturbation.paper())[0]
        out["method_disturbed_kd04_residual_mm"][key] = residual(loop_m, model, Perturbation.paper())[0]
        out["method_mc_p90_mm"][key] = p90(loop_p)
        out["spectral_radius_remedy"][key] = rho_s
        out["spectral_radius_paper"][key] = rho_p
        print(f"\n== t_f = {tf:g} s: the method (nominal optimal plan, paper's gains): nominal {nom_m:.3f} mm, params only "
              f"{out['method_params_only_residual_mm'][key]:.2f} mm, disturbed {out['method_disturbed_residual_mm'][key]:.2f}"
              f" mm (Kd 0.4: {out['method_disturbed_kd04_residual_mm'][key]:.2f} mm), MC p90 {out['method_mc_p90_mm'][key] or float('nan'):.2f} mm; peak u {np.round(u_m, 2).tolist()} N m "
              f"(planned in {time.perf_counter() - t0:.1f} s); sampled-loop radius with Kd 0.4 {rho_s:.4f} (paper's "
              f"gains {rho_p:.4f})", flush=True)
        # ------------------------------------------------------------ adaptive
        runs = {}
        for label, plant, gain in (("params_only", PARAMS, PAPER), ("disturbed", Perturbation.paper(), STIFF),
                                   ("disturbed_paper_gains", Perturbation.paper(), PAPER),
                                   ("nominal", Perturbation(), STIFF)):
            t0 = time.perf_counter()
            res = adapt(model, plant, gain, opts, adaptive_replanner(tf), iterations=args.iterations,
                        nominal_check=False)
            runs[label] = res
            tab = res.table()
            cols = [c for c in ("iteration", "residual_mm", "m_tip_scale", "m_tip_scale_ci95", "EI_scale",
                                "EI_scale_ci95", "id_reduced_chi2", "peak_u1", "peak_u2") if c in tab]
            print(f"-- adaptive, {label} (Kd {gain.Kd[0]:g}), {time.perf_counter() - t0:.0f} s:")
            print(tab[cols].to_string(index=False, float_format=lambda v: f"{v:.6g}"), flush=True)
        out["params_only_residual_mm"][key] = runs["params_only"].final.residual_mm
        out["disturbed_residual_mm"][key] = runs["disturbed"].final.residual_mm
        out["disturbed_residual_paper_gains_mm"][key] = runs["disturbed_paper_gains"].final.residual_mm
        out["nominal_residual_mm"][key] = runs["nominal"].final.residual_mm
        out["adaptive_after_1_mm"][key] = runs["disturbed"].iterations[1].residual_mm if args.iterations >= 1 else None
        out["adaptive_peak_u_ratio"][key] = float(np.max(runs["disturbed"].final.peak_u / u_m))
        out["adaptive_nominal_peak_u_ratio"][key] = float(np.max(runs["nominal"].final.peak_u / u_m))
        rel_errs.append(runs["disturbed"].identified_rel_err)
        rel_errs.append(runs["disturbed_paper_gains"].identified_rel_err)
        if args.skip_robust:
            continue
        # ------------------------------------------------------------ robustness-aware PD design (on the method's plan)
        ens = Ensemble.from_ranges({"m_tip_scale": [1.0, 1.2], "EI_scale": [0.8, 1.0]}, "corners")
        t0 = time.perf_counter()
        design = design_gains(model, plan.recursion, ens, opts, base=PAPER)
        dg = design.gain
        row = evaluate(plan.recursion, dg, u_m)
        out["method_designed_gains"][key] = {"Kp": dg.Kp.tolist(), "Kd": dg.Kd.tolist(), "status": design.status,
                                             "seconds": design.seconds, **row}
        print(f"-- PD design on the method's plan ({len(design.candidates)} candidates x {ens.size} plants, "
              f"{design.seconds:.1f} s, {design.status}): Kp {np.round(dg.Kp, 3).tolist()}, Kd "
              f"{np.round(dg.Kd, 3).tolist()} (bound {np.round(design.kd_bound, 3).tolist()}); {fmt(row)}", flush=True)
        for c in design.candidates:
            print(f"     Kp {np.round(c.Kp, 3).tolist()} Kd {np.round(c.Kd, 3).tolist()}: ensemble mean peak "
                  f"{c.residual_mm:.2f} mm (worst {c.worst_residual_mm:.2f}), joints settle to "
                  f"{c.end_joint_error:.4f} rad, rho {c.spectral_radius:.6f}, feasible {c.feasible}")
        # ------------------------------------------------------------ robust plans
        variants = (("kd04", STIFF, None, 0.0, ("nominal",)),
                    ("designed", PAPER, {}, JOINT_WEIGHT, ("nominal", "mean")))
        for vname, gain, gdesign, jw, ffs in variants:
            for ff in ffs:
                t0, c0 = time.perf_counter(), time.process_time()
                prob = RobustPlanProblem(model, TH0, THF, tf, 5, ens, gain, replace(opts, t_after=2.0),
                                         statistic="mean", feedforward=ff, stride=5, u_limit_ratio=1.4,
                                         limit_weight=1e5, joint_weight=jw, gain_design=gdesign)
                rp = prob.solve(maxiter=args.robust_iter, refresh=3)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                g = prob.gain
                row = {"variant": vname, "ff": ff, "wall": wall, "cpu": cpu, "J": rp.J_robust, "status": rp.status,
                       "Kp": np.asarray(g.Kp).tolist(), "Kd": np.asarray(g.Kd).tolist(),
                       **evaluate(rp.recursion, g, u_m)}
                print(f"-- robust [{vname}], feedforward on the {ff} model (mean over {ens.size} plants, joint weight "
                      f"{jw:g}, {rp.n_closed_loops} closed loops, {rp.n_fd_jacobians} difference Jacobians + "
                      f"{rp.n_secant_updates} secant updates, {rp.status}): planned in {wall:.1f} s wall, {cpu:.1f} s "
                      f"CPU; gains Kp {np.round(g.Kp, 3).tolist()} Kd {np.round(g.Kd, 3).tolist()}; objective "
                      f"{rp.J_robust_start:.3g} -> {rp.J_robust:.3g}; per-plant RMS tip "
                      f"{np.round(rp.per_plant_start_mm, 2).tolist()} -> {np.round(rp.per_plant_mm, 2).tolist()} mm; "
                      f"{fmt(row)}", flush=True)
                out["robust_variants"].setdefault(key, []).append(row)
                if (vname, ff) != REMEDY:
                    continue
                best = row  # the remedy is declared up front (the variants' objectives use different gains)
            if vname != REMEDY[0]:
                continue
            out["robust_feedforward"][key] = best["ff"]
            out["robust_gains"][key] = {"Kp": best["Kp"], "Kd": best["Kd"]}
            out["robust_nominal_residual_mm"][key] = best["nominal"]
            out["robust_params_only_residual_mm"][key] = best["params"]
            out["robust_disturbed_residual_mm"][key] = best["disturbed"]
            out["robust_disturbed_end_joint_error_rad"][key] = best["disturbed_end_joint_error_rad"]
            out["robust_mc_p90_mm"][key] = best["p90"]
            out["robust_peak_u_ratio"][key] = best["u_ratio"]
            robust_plan_s[key] = best["wall"]
            robust_cpu_s[key] = best["cpu"]
    if args.collocation:
        # (the shooting variants above use a 2 s window: their objectives are not this 1 s one)
        out["collocation"] = {"case": args.collocation_case,
                              **collocation_section(model, 3.0, args.collocation_nfe, opts,
                                                    **COLLOCATION_CASES[args.collocation_case]())}
    out["identified_rel_err"] = float(np.max(rel_errs))
    out["robust_plan_s"] = robust_plan_s.get("3", max(robust_plan_s.values(), default=None))
    out["robust_plan_cpu_s"] = robust_cpu_s.get("3", max(robust_cpu_s.values(), default=None))
    out["replan_torque_weight"] = w
    out["kd_bound"] = [float(v) for v in bound]
    out["targets"] = TARGETS
    out["mc_plants"] = args.mc
    print("\n(absolute times on a shared, loaded machine)")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
