"""Benchmark: the same numbers on every machine (issue 20).

The headline figures that used to depend on the last bits of the arithmetic, computed twice in two
processes that differ only in their arithmetic, and compared:

* host: this machine as it is (numba for the host CPU, numpy's SIMD dispatch, OpenBLAS's own kernel);
* varied: ``NUMBA_CPU_NAME=generic`` (numba without the host's vector extensions), OpenBLAS on another
  kernel (``OPENBLAS_CORETYPE``, unless the environment already sets it: then it is left alone) and, on a
  CPU with AVX-512, numpy without its AVX-512 paths (``NPY_DISABLE_CPU_FEATURES``).

Figures (the Table-1 arm, Theta (0, 0) -> (pi/2, pi/2)):

* the robust plan (``flexopt.planners.robust``, the remedy of ``bench/robust_bench.py``: designed gains,
  feedforward on the nominal model, mean over the corners and centre of m_tip x [1, 1.2], EI x [0.8, 1],
  joint weight 1, feedforward softly bounded by 1.4x the start plan's peaks, 2 s window, 2 ms hold,
  a difference Jacobian every 3rd iterate),
  started from the minimum-norm Gauss-Newton plan and run to convergence: its residual tip (peak over the
  2 s after t_f) on the nominal and on the paper's disturbed plant, at t_f = 5 and 3 s;
* t_f,min of ``studies/min_time.toml``'s collocation entry (free t_f within the 10 % validity limit and the
  motor limits; fixed-t_f start at 3.5 s, bounds [1, 8] s, 40 -> 80 elements) from every start of
  :func:`flexopt.planners.min_time.multistart_min_time`, with its free-trajectory lower bound.

Every plan's status is listed (``statuses``): a figure from a plan cut at an iteration budget would be
``max_iterations``, and the spread is only meaningful between converged plans.  Absolute times depend on
the machine's load; the figures do not.  The last line is one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

TH0, THF = [0.0, 0.0], [math.pi / 2, math.pi / 2]
TARGETS = {"robust_rel_spread": 0.05, "tf_min_rel_spread": 0.01}


def arithmetic() -> dict:
    """What this process computes with: numba's CPU, numpy's SIMD extensions in use, OpenBLAS's kernel."""
    import numba  # noqa: F401  (numba.config reads NUMBA_CPU_NAME)
    from numba.core import config

    info = {"numba_cpu": config.CPU_NAME or "host", "openblas": None}
    info["numpy_simd"] = numpy_avx512_targets()
    try:
        import threadpoolctl

        blas = [i for i in threadpoolctl.threadpool_info() if i.get("internal_api") == "openblas"]
        info["openblas"] = blas[0].get("architecture") if blas else None
    except ImportError:  # pragma: no cover
        pass
    return info


def numpy_avx512_targets() -> list[str]:
    """numpy's AVX-512 dispatch targets that this process uses (after NPY_DISABLE_CPU_FEATURES)."""
    from numpy._core import _multiarray_umath as m

    return [t for t in m.__cpu_dispatch__ if t.startswith(("X86_V4", "AVX512")) and m.__cpu_features__.get(t)]


def varied_env() -> dict:
    """The environment of the varied-arithmetic process."""
    env = dict(os.environ, NUMBA_CPU_NAME="generic")
    host = arithmetic()
    if "OPENBLAS_CORETYPE" not in os.environ:  # set by the machine on some CPUs: then left as it is
        env["OPENBLAS_CORETYPE"] = "Sandybridge" if host.get("openblas") == "Haswell" else "Haswell"
    if host["numpy_simd"]:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(host["numpy_simd"])
    return env


# ----------------------------------------------------------------------------- the figures (one process)
def robust_figures(tf: float, maxiter: int, refresh: int = 3) -> dict:
    """The robust remedy at ``tf``: status, residual tip (mm) on the nominal and the disturbed plant."""
    from flexopt.control import ConstantGain
    from flexopt.model.dynamics import ArmModel
    from flexopt.model.links import table1
    from flexopt.planners.robust import Ensemble, RobustPlanProblem
    from flexopt.simulation import ClosedLoop, Perturbation, SimulationOptions

    model = ArmModel(table1(2))
    paper = ConstantGain(np.array([13.0, 10.0]), np.array([0.2, 0.2]))
    ens = Ensemble.from_ranges({"m_tip_scale": [1.0, 1.2], "EI_scale": [0.8, 1.0]}, "corners")
    opts = SimulationOptions()
    t0 = time.perf_counter()
    prob = RobustPlanProblem(model, TH0, THF, tf, 5, ens, paper, replace(opts, t_after=2.0), statistic="mean",
                             feedforward="nominal", stride=5, u_limit_ratio=1.4, limit_weight=1e5,
                             joint_weight=1.0, gain_design={})
    rp = prob.solve(maxiter=maxiter, refresh=refresh)
    loop = ClosedLoop(rp.recursion, prob.gain, opts)
    return {"status": rp.status, "start_status": rp.start_status, "message": rp.message,
            "J_robust": rp.J_robust, "evaluations": rp.iterations, "Kp": np.asarray(prob.gain.Kp).tolist(),
            "Kd": np.asarray(prob.gain.Kd).tolist(),
            "nominal_mm": 1e3 * float(loop.summary(model, Perturbation()).metrics.residual_peak),
            "disturbed_mm": 1e3 * float(loop.summary(model, Perturbation.paper()).metrics.residual_peak),
            "seconds": time.perf_counter() - t0}


def min_time_figures(lower_bound: bool = True) -> dict:
    """t_f,min of studies/min_time.toml's collocation entry by multi-start, with the lower bound."""
    from flexopt.model.dynamics import ArmModel
    from flexopt.model.links import table1
    from flexopt.planners import PathConstraints
    from flexopt.planners.min_time import MinTimeProblem, multistart_min_time

    model = ArmModel(table1(2))
    limits = PathConstraints(u_max=(22.0, 1.8), du_max=(70.0, 6.5), deflection_ratio=0.10)

    def make(nfe):
        return MinTimeProblem(model, np.array(TH0), np.array(THF), limits, tf_bounds=(1.0, 8.0), tf_guess=3.5,
                              nfe=nfe)

    t0 = time.perf_counter()
    ref = multistart_min_time(make, nfe=40, max_nfe=80, lower_bound=lower_bound,
                              on_start=lambda s: print(f"   start {s.label}: t_f {s.tf:.4f} s, {s.status}, verified "
                                                       f"{s.verified}, mesh {s.mesh}, {s.seconds:.0f} s",
                                                       file=sys.stderr, flush=True))
    r = ref.result
    lb = r.lower_bound
    return {"tf_min_s": r.tf, "verified": bool(r.verified), "status": r.status, "mesh": ref.mesh,
            "regularisation": r.regularisation, "objective": r.objective,
            "starts": [{"label": s.label, "tf": s.tf, "status": s.status, "verified": s.verified, "mesh": s.mesh,
                        "objective": s.objective} for s in r.starts],
            "start_spread": r.start_spread,
            "lower_bound_s": r.tf_min_lower_bound,
            "lower_bound": None if lb is None else {"tf": lb.tf, "bounded": lb.bounded, "shorter_found": lb.shorter_found,
                                                   "tried": [list(t) for t in lb.tried], "seconds": lb.seconds},
            "seconds": time.perf_counter() - t0}


def worker(args) -> dict:
    out = {"arithmetic": arithmetic(), "robust": {}}
    for tf in args.tf:
        print(f"  [{out['arithmetic']['numba_cpu']}] robust plan at t_f = {tf:g} s ...", file=sys.stderr, flush=True)
        out["robust"][f"{tf:g}"] = robust_figures(tf, args.maxiter, args.refresh)
    if not args.skip_min_time:
        print(f"  [{out['arithmetic']['numba_cpu']}] minimum time ...", file=sys.stderr, flush=True)
        out["min_time"] = min_time_figures(lower_bound=not args.skip_lower_bound)
    return out


# ----------------------------------------------------------------------------- the comparison
def rel(a: float, b: float) -> float:
    return abs(a - b) / max(min(abs(a), abs(b)), 1e-300)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tf", type=float, nargs="+", default=[5.0, 3.0])
    ap.add_argument("--maxiter", type=int, default=400, help="residual evaluations of a robust plan at most")
    ap.add_argument("--refresh", type=int, default=3,
                    help="a difference Jacobian every REFRESH-th iterate (3: as studies/robust.toml and robust_bench)")
    ap.add_argument("--skip-min-time", action="store_true")
    ap.add_argument("--skip-lower-bound", action="store_true")
    ap.add_argument("--worker", metavar="OUT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        with open(args.worker, "w") as fh:
            json.dump(worker(args), fh)
        return
    fwd = [a for a in sys.argv[1:]]
    tmp = tempfile.mkdtemp(prefix="flexopt-repro-")
    runs = {"host": dict(os.environ), "varied": varied_env()}
    t0 = time.perf_counter()
    procs = {name: subprocess.Popen([sys.executable, __file__, *fwd, "--worker", os.path.join(tmp, f"{name}.json")],
                                    env=env) for name, env in runs.items()}
    for name, p in procs.items():
        if p.wait() != 0:
            raise SystemExit(f"the {name} process failed (exit {p.returncode})")
    res = {name: json.load(open(os.path.join(tmp, f"{name}.json"))) for name in runs}
    wall = time.perf_counter() - t0
    h, v = res["host"], res["varied"]
    print(f"host arithmetic:   {h['arithmetic']}")
    print(f"varied arithmetic: {v['arithmetic']} (env: "
          + ", ".join(f"{k}={runs['varied'][k]}" for k in ("NUMBA_CPU_NAME", "OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")
                      if k in runs["varied"] and runs["varied"].get(k) != os.environ.get(k)) + ")")
    spreads, statuses = [], []
    print(f"\n{'figure':<34}{'host':>12}{'varied':>12}{'rel. diff':>12}   status (host / varied)")
    for key in h["robust"]:
        a, b = h["robust"][key], v["robust"][key]
        for fig in ("nominal_mm", "disturbed_mm"):
            d = rel(a[fig], b[fig])
            spreads.append(d)
            print(f"{'robust t_f=' + key + ' s ' + fig:<34}{a[fig]:12.5f}{b[fig]:12.5f}{d:12.2e}   "
                  f"{a['status']} / {b['status']}")
        statuses += [{"plan": f"robust tf={key}", "arithmetic": n, "status": r["robust"][key]["status"],
                      "start_status": r["robust"][key]["start_status"],
                      "failure": r["robust"][key]["status"] != "converged"} for n, r in res.items()]
    out = {"robust_rel_spread": max(spreads) if spreads else None}
    if "min_time" in h:
        a, b = h["min_time"], v["min_time"]
        d = rel(a["tf_min_s"], b["tf_min_s"])
        print(f"{'t_f,min (s)':<34}{a['tf_min_s']:12.5f}{b['tf_min_s']:12.5f}{d:12.2e}   "
              f"{a['status']} / {b['status']} (verified {a['verified']} / {b['verified']})")
        for n, r in res.items():
            mt = r["min_time"]
            print(f"  {n}: starts " + "; ".join(f"{s['label']} {s['tf']:.4f} s ({s['status']}{', verified' if s['verified'] else ''})"
                                              for s in mt["starts"])
                  + f"; lower bound {mt['lower_bound_s']:.4f} s" + (f" (gap {100 * (mt['tf_min_s'] - mt['lower_bound_s']) / mt['tf_min_s']:.1f} %)"
                                                               if mt["lower_bound_s"] == mt["lower_bound_s"] else ""))
            statuses += [{"plan": f"min_time start {s['label']}", "arithmetic": n, "status": s["status"],
                          "failure": not s["verified"]} for s in mt["starts"]]
        out.update(tf_min_rel_spread=d, tf_min_s=a["tf_min_s"], tf_min_s_varied=b["tf_min_s"],
                   tf_min_lower_bound_s=a["lower_bound_s"], tf_min_lower_bound=a["lower_bound"],
                   tf_min_starts=a["starts"])
    else:
        out.update(tf_min_rel_spread=None, tf_min_s=None, tf_min_lower_bound_s=None)
    out["statuses"] = statuses
    out["max_iterations_reported_as_failure"] = all(s["failure"] for s in statuses if s["status"] == "max_iterations")
    out["figures"] = res
    out["targets"] = TARGETS
    out["meets"] = {k: (out[k] is not None and out[k] <= t) for k, t in TARGETS.items()}
    out["wall_s"] = wall
    print(f"\nrobust_rel_spread {out['robust_rel_spread']:.2e} (goal <= {TARGETS['robust_rel_spread']}); "
          + (f"tf_min_rel_spread {out['tf_min_rel_spread']:.2e} (goal <= {TARGETS['tf_min_rel_spread']}); "
             if out["tf_min_rel_spread"] is not None else "")
          + f"{wall:.0f} s wall for both processes (run side by side)")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
