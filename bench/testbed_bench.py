"""Benchmark: remedies on the loop the arm really has (issue 22) -- the ``testbed`` loop against the ideal one.

The paper's Table-1 arm, Theta (0, 0) -> (pi/2, pi/2), t_f = 5 s and 3 s, the method's plan (Eq. 16, m = 5,
least squares to J <= 1e-6 J_quintic, :func:`~flexopt.planners.adaptive.optimal_replanner`).  Loops:

* ``testbed`` (:meth:`SimulationOptions.testbed`): 2 ms hold, encoders of 14400 / 2000 counts, the velocity
  from a 50 Hz-filtered backward difference, strain gauges on both tips with +-0.1 mm uniform noise, one sample
  of computation delay, the testbed's joint friction (:data:`~flexopt.simulation.loop.TESTBED_FRICTION`);
* ``ideal``: exact velocity, no delay, no friction (the paper's simulations), with the same gauges (the LQG and
  the identification read them).

Plants: nominal; the paper's disturbed plant (``Perturbation.paper()``: m_tip +10 %, EI -20 %, initial errors,
noise); Monte Carlo of MC plants (EI x U(0.8, 1.2), tip masses x U(0.9, 1.2), joint errors U(-0.01, 0.01), the
paper's dq0 and noise, one seed each).  The residual tip is the peak over the 2 s after t_f (largest link).

Rows (each on the testbed loop, the method's plan unless said): the paper's gains; the ``designed`` gains of
the ideal loop (:func:`~flexopt.planners.robust.design_gains`); strain-rate feedback on soft joint PD (Ks chosen
on the ensemble among the stable candidates); the tracking LQG (``kind = "lqg"``, scheduled along the plan,
from the encoders and the gauges); the robust plan (shooting on the 4 corners + centre of m_tip x [1.0, 1.2],
EI x [0.8, 1.0]) under the LQG; and the remedy: run-to-run adaptation under the LQG (run, identify the tip-mass
and EI scales from what the sensors saw, re-plan on the identified model, run again), on every plant of the
Monte Carlo too.  The speed section times the LQG on the testbed loop against the paper's gains on the ideal
loop (CPU time per closed-loop run, this process).

The last line is one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from flexopt.control import ConstantGain  # noqa: E402
from flexopt.control.linear import first_order_coefficient  # noqa: E402
from flexopt.model.dynamics import ArmModel  # noqa: E402
from flexopt.model.links import table1  # noqa: E402
from flexopt.planners.adaptive import adapt, optimal_replanner  # noqa: E402
from flexopt.planners.robust import Ensemble, RobustPlanProblem, design_gains  # noqa: E402
from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions  # noqa: E402
from flexopt.simulation.loop import StrainGauges  # noqa: E402
from flexopt.studies.controllers.lqg import LQGController  # noqa: E402
from flexopt.studies.controllers.strain_rate import StrainRateController  # noqa: E402

TH0, THF = [0.0, 0.0], [math.pi / 2, math.pi / 2]
PAPER = ConstantGain(np.array([13.0, 10.0]), np.array([0.2, 0.2]))
MODEL = ArmModel(table1(2))
TESTBED = SimulationOptions.testbed()
IDEAL = SimulationOptions.ideal(gauges=StrainGauges(noise=1e-4))
LQG = LQGController(kind="lqg", name="lqg", q_joint=1e8)
SR = StrainRateController(kind="strain_rate", name="strain-rate", design=True, Kd=[0.4, 0.03])
ENSEMBLE = Ensemble.from_ranges({"m_tip_scale": [1.0, 1.2], "EI_scale": [0.8, 1.0]}, "corners")
TARGETS = {"testbed_disturbed_mm": 2.0, "testbed_nominal_mm": 0.5, "testbed_mc_p90_mm": 3.0,
           "joint_error_rad": 0.01, "peak_u_ratio": 1.5, "ideal_disturbed_mm": 1.0, "speed_ratio": 1.5}


def mc_plants(n: int, seed: int = 11) -> list[Perturbation]:
    rng = np.random.default_rng(seed)
    return [Perturbation(m_tip_scale=float(rng.uniform(0.9, 1.2)), EI_scale=float(rng.uniform(0.8, 1.2)),
                         dtheta0=tuple(rng.uniform(-0.01, 0.01, 2)), dq0=1e-3, noise_theta=1.6e-5,
                         noise_dtheta=1.6e-5, seed=100 + i) for i in range(n)]


def lqg_builder(opts):
    return lambda m, src: LQG.build_law(m, src, opts)


def evaluate(source, law, opts, u_method, mc=()) -> dict:
    """Nominal and disturbed residual (mm), MC p90, the disturbed joint error at t_f + 2 s, peak torque ratio."""
    loop = ClosedLoop(source, law, opts)
    nom = loop.summary(MODEL, Perturbation()).metrics
    dis = loop.summary(MODEL, Perturbation.paper()).metrics
    res = [float(loop.summary(MODEL, p, stability=False).metrics.residual_peak) * 1e3 for p in mc]
    return {"nominal_mm": float(nom.residual_peak) * 1e3, "disturbed_mm": float(dis.residual_peak) * 1e3,
            "mc_p90_mm": float(np.percentile(res, 90)) if res else None,
            "joint_error_rad": float(dis.end_joint_error), "peak_u_ratio": float(np.max(nom.peak_u / u_method)),
            "spectral_radius": dis.sampled_spectral_radius}


def adapt_one(args) -> dict:
    """One plant's adaptation under a fixed law (top level: a pool's task)."""
    pert, tf, loop_name, max_nfev, law = args
    opts = TESTBED if loop_name == "testbed" else IDEAL
    res = adapt(MODEL, pert, law, opts, optimal_replanner(TH0, THF, tf), iterations=1, nominal_check=False,
                max_nfev=max_nfev)
    first, last = res.iterations[0], res.iterations[-1]
    vals = first.identified.values if first.identified is not None else None
    return {"before_mm": float(first.residual_mm), "after_mm": float(last.residual_mm),
            "peak_u": [float(v) for v in last.peak_u], "identified": None if vals is None else vals.tolist(),
            "joint_error_rad": last.end_joint_error, "status": last.run_status}


def fmt(row: dict) -> str:
    p90 = "n/a" if row.get("mc_p90_mm") is None else f"{row['mc_p90_mm']:.2f}"
    return (f"nominal {row['nominal_mm']:.3f} mm, disturbed {row['disturbed_mm']:.2f} mm, MC p90 {p90} mm, "
            f"joints {row['joint_error_rad']:.2e} rad, peak u x{row['peak_u_ratio']:.2f}")


def timing(source, law, opts, runs: int) -> float:
    loop = ClosedLoop(source, law, opts)
    loop.summary(MODEL, Perturbation.paper(), stability=False)  # compiled, warm
    c0 = time.process_time()
    for i in range(runs):
        loop.summary(MODEL, Perturbation.paper().with_seed(i), stability=False)
    return (time.process_time() - c0) / runs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tf", type=float, nargs="+", default=[5.0, 3.0])
    ap.add_argument("--mc", type=int, default=200, help="Monte Carlo plants")
    ap.add_argument("--workers", type=int, default=2, help="processes for the adaptive Monte Carlo")
    ap.add_argument("--mc-adapt", type=int, default=200, help="Monte Carlo plants each adapted (the remedy's p90)")
    ap.add_argument("--max-nfev", type=int, default=8, help="identification evaluations per adaptation")
    ap.add_argument("--robust-iter", type=int, default=60)
    ap.add_argument("--timing-runs", type=int, default=20)
    ap.add_argument("--skip-robust", action="store_true")
    args = ap.parse_args()
    mc = mc_plants(args.mc)
    out: dict = {k: {} for k in ("testbed_disturbed_mm", "testbed_nominal_mm", "testbed_mc_p90_mm",
                                 "ideal_disturbed_mm", "joint_error_rad", "peak_u_ratio", "rows", "remedy_gains")}
    timings = {}
    for tf in args.tf:
        key = f"{tf:g}"
        plan = optimal_replanner(TH0, THF, tf)(MODEL)
        src = plan.recursion
        u_method = np.max(np.abs(src.desired(np.linspace(src.t0, src.tf, 2001)).u_ff), axis=0)
        rows: dict = {}
        print(f"\n== t_f = {tf:g} s: the method's plan, peak u_ff {np.round(u_method, 3).tolist()} N m", flush=True)
        rows["paper_gains"] = evaluate(src, PAPER, TESTBED, u_method)
        rows["paper_gains_ideal"] = evaluate(src, PAPER, SimulationOptions.ideal(), u_method)
        t0 = time.perf_counter()
        dg = design_gains(MODEL, src, ENSEMBLE, SimulationOptions.ideal(), base=PAPER).gain
        rows["designed_gains"] = {**evaluate(src, dg, TESTBED, u_method), "Kp": dg.Kp.tolist(), "Kd": dg.Kd.tolist()}
        rows["designed_gains_ideal"] = evaluate(src, dg, SimulationOptions.ideal(), u_method)
        print(f"   designed on the ideal loop in {time.perf_counter() - t0:.1f} s: Kp {np.round(dg.Kp, 3).tolist()}, "
              f"Kd {np.round(dg.Kd, 3).tolist()}", flush=True)
        t0 = time.perf_counter()
        sr = SR.build_law(MODEL, src, TESTBED)
        sr_gains = {"Kp": sr.gain.Kp.tolist(), "Kd": sr.gain.Kd.tolist(),
                    "Ks": (np.diag(sr.linear.D[:, 2:]) * TESTBED.sample_period
                           / (1.0 - first_order_coefficient(TESTBED.sample_period, SR.filter_hz))).tolist()}
        print(f"   strain-rate designed on the testbed loop in {time.perf_counter() - t0:.1f} s: {sr_gains}", flush=True)
        rows["strain_rate"] = {**evaluate(src, sr, TESTBED, u_method, mc), **sr_gains}
        rows["strain_rate_ideal"] = evaluate(src, sr, IDEAL, u_method)
        lqg = LQG.build_law(MODEL, src, TESTBED)
        rows["lqg"] = evaluate(src, lqg, TESTBED, u_method, mc)
        rows["lqg_ideal"] = evaluate(src, LQG.build_law(MODEL, src, IDEAL), IDEAL, u_method)
        if not args.skip_robust:
            t0 = time.perf_counter()
            prob = RobustPlanProblem(MODEL, TH0, THF, tf, 5, ENSEMBLE, lqg, replace(TESTBED, t_after=2.0),
                                     statistic="mean", stride=5, u_limit_ratio=1.4, limit_weight=1e5,
                                     joint_weight=1.0)
            rp = prob.solve(maxiter=args.robust_iter, refresh=3)
            rsrc = rp.recursion
            rows["robust_lqg"] = {**evaluate(rsrc, LQG.build_law(MODEL, rsrc, TESTBED), TESTBED, u_method, mc),
                                  "status": rp.status, "plan_s": time.perf_counter() - t0}
            t0 = time.perf_counter()
            prob = RobustPlanProblem(MODEL, TH0, THF, tf, 5, ENSEMBLE, sr, replace(TESTBED, t_after=2.0),
                                     statistic="mean", stride=5, u_limit_ratio=1.4, limit_weight=1e5,
                                     joint_weight=1.0)
            rp = prob.solve(maxiter=args.robust_iter, refresh=3)
            rows["robust_strain_rate"] = {**evaluate(rp.recursion, sr, TESTBED, u_method, mc), "status": rp.status,
                                          "plan_s": time.perf_counter() - t0}
        for name, row in rows.items():
            print(f"   {name:22s} {fmt(row)}", flush=True)
        # ------------------------------------------------ the remedy: adaptation under the designed strain-rate law
        t0 = time.perf_counter()
        dis = adapt_one((Perturbation.paper(), tf, "testbed", args.max_nfev, sr))
        nom = adapt_one((Perturbation(), tf, "testbed", args.max_nfev, sr))
        ide = adapt_one((Perturbation.paper(), tf, "ideal", args.max_nfev, sr))
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            mc_rows = list(pool.map(adapt_one, [(p, tf, "testbed", args.max_nfev, sr) for p in mc[:args.mc_adapt]],
                                    chunksize=4))
        after = [r["after_mm"] for r in mc_rows]
        out["testbed_disturbed_mm"][key] = dis["after_mm"]
        out["testbed_nominal_mm"][key] = nom["after_mm"]
        out["testbed_mc_p90_mm"][key] = float(np.percentile(after, 90)) if after else None
        out["ideal_disturbed_mm"][key] = ide["after_mm"]
        out["joint_error_rad"][key] = dis["joint_error_rad"]
        out["peak_u_ratio"][key] = float(np.max(np.asarray(nom["peak_u"]) / u_method))
        rows["adaptive_strain_rate"] = {"disturbed": dis, "nominal": nom, "ideal_disturbed": ide,
                                "mc_before_p90_mm": float(np.percentile([r["before_mm"] for r in mc_rows], 90)),
                                "mc_joint_error_p90_rad": float(np.percentile([r["joint_error_rad"] for r in mc_rows],
                                                                              90)),
                                "mc_after_p90_mm": out["testbed_mc_p90_mm"][key],
                                "mc_failed": sum(r["status"] != "success" for r in mc_rows),
                                "seconds": time.perf_counter() - t0}
        print(f"   adaptive + strain-rate (remedy): disturbed {dis['before_mm']:.2f} -> {dis['after_mm']:.3f} mm (identified "
              f"{np.round(dis['identified'], 4).tolist()}), nominal {nom['after_mm']:.3f} mm, ideal loop disturbed "
              f"{ide['after_mm']:.3f} mm, MC p90 {rows['adaptive_strain_rate']['mc_before_p90_mm']:.2f} -> "
              f"{out['testbed_mc_p90_mm'][key]:.2f} mm over {len(mc_rows)} plants (the MC rows are each re-planned), joints "
              f"{dis['joint_error_rad']:.2e} rad, peak u x{out['peak_u_ratio'][key]:.2f} on the nominal plant "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        out["rows"][key] = rows
        out["remedy_gains"][key] = sr_gains
        if not timings:
            ideal_s = timing(src, PAPER, SimulationOptions.ideal(), args.timing_runs)
            tb_s = timing(src, sr, TESTBED, args.timing_runs)
            tb_paper_s = timing(src, PAPER, TESTBED, args.timing_runs)
            tb_lqg_s = timing(src, lqg, TESTBED, args.timing_runs)
            timings = {"ideal_paper_gains_s": ideal_s, "testbed_remedy_s": tb_s, "testbed_paper_gains_s": tb_paper_s,
                       "testbed_lqg_s": tb_lqg_s}
            print(f"\n-- speed (CPU per run, this process): ideal loop, paper's gains {ideal_s * 1e3:.1f} ms; testbed "
                  f"loop, the remedy's strain-rate law {tb_s * 1e3:.1f} ms (x{tb_s / ideal_s:.2f}); LQG "
                  f"{tb_lqg_s * 1e3:.1f} ms (x{tb_lqg_s / ideal_s:.2f}); paper's gains {tb_paper_s * 1e3:.1f} ms "
                  f"(x{tb_paper_s / ideal_s:.2f})", flush=True)
    out["runs_per_s_per_core"] = {"ideal": 1.0 / timings["ideal_paper_gains_s"],
                                  "testbed": 1.0 / timings["testbed_remedy_s"],
                                  "testbed_lqg": 1.0 / timings["testbed_lqg_s"]}
    out["speed_ratio"] = timings["testbed_remedy_s"] / timings["ideal_paper_gains_s"]
    out["remedy"] = {"controller": "strain_rate, designed on the ensemble under the testbed loop for the method's plan",
                     "plan": "run-to-run adaptation: one re-plan (Eq. 16, m = 5) on the m_tip, EI scales identified "
                             "from the first run (the loop's declared friction in the replay)"}
    out["mc_adapt_plants"] = min(args.mc_adapt, args.mc)
    out["loops"] = {"testbed": repr(TESTBED), "ideal": repr(IDEAL)}
    out["mc_plants"] = args.mc
    out["targets"] = TARGETS
    print(json.dumps(out, default=float))


if __name__ == "__main__":
    main()
