"""Benchmark: the lab round trip (issue 23) on a simulated lab.

studies/lab.toml (the Table-1 arm, two modes per link, Theta (0, 0) -> (pi/2, pi/2), the optimal m = 5 plan by
least squares, the paper's gains Kp = (13, 10), Kd = (0.2, 0.2) at 2 ms, t_after = 2 s), at t_f = 5 s and 3 s:

1. ``flexopt run``: plan on the nominal model; export the plan as a rosbag2 (500 Hz, the controller's rate);
2. the lab: the bag's reference run through the ideal sampled loop on the paper's disturbed plant (m_tip +10 %,
   EI -20 %, delta theta(t0) = 1e-2, delta q_i1(t0) = 1e-3, noise 1.6e-5) with viscous joint friction
   VISCOUS N m s/rad that the nominal model does not have; the sensors written as a rosbag2 (JointState with
   +-0.1 Ts header jitter and one dropped message, strain gauges +-0.1 mm, the reference's sha256);
3. ``flexopt identify`` (studies.identify.identify_recorded): tip-mass and EI scales and the viscous friction
   from the recorded bag;
4. re-plan: ``flexopt run`` on the study with ``[arm] from = "identified.toml"``; export; run it on the lab
   plant again.  Both exports use ``--allow-invalid`` (the nominal 3 s plan is flagged not valid, as in the
   paper; the re-planned plans may be): the flags are reported as ``planned_valid`` and ``replanned_valid``.

Compared with ``[adapt]`` (flexopt.planners.adaptive.adapt, one re-plan) on the same plant in simulation, its
model knowing the friction (it identifies only m_tip and EI): ``adapt_residual_mm``.

``read_s``: reading and resampling a 10 s record at 1 kHz with 8 signals (2 joints x position, velocity,
effort, and 2 strain gauges) from a sqlite3 bag, against the baseline of deserialising the same messages with
``rosbags`` alone (``read_baseline_s``, in the same process): ``read_ratio``.

Targets: identified_rel_err <= 0.02, friction_rel_err <= 0.10, residual_after_round_trip_mm <= 1.2 x
adapt_residual_mm at each t_f, read_s <= 1.  The last line is one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
VISCOUS = 0.05
TFS = (5.0, 3.0)


def _round_trip(work: Path, text: str, tf: float) -> dict:
    from flexopt.model.dynamics import ArmModel
    from flexopt.model.links import Actuator
    from flexopt.planners.adaptive import adapt, optimal_replanner
    from flexopt.simulation import Perturbation
    from flexopt.studies import SerialBackend, load_study, run_study
    from flexopt.studies.export import export_run
    from flexopt.studies.exports import read_export
    from flexopt.studies.identify import identify_recorded, write_fragment
    from flexopt.studies.lab import LabNoise, run_reference, write_recorded_bag

    d = work / f"tf{tf:g}"
    d.mkdir()
    one = text.replace("tf = [5.0, 3.0]", f"tf = {tf!r}")
    (d / "lab.toml").write_text(one)
    t_start = time.perf_counter()
    loaded = load_study(d / "lab.toml")
    study = loaded.study
    assert run_study(loaded, d / "r0", backend=SerialBackend(), parts=("runs",)).ok
    sel = f"planner=optimal,tf={tf:g}"
    res0 = export_run(d / "r0", sel, fmt="rosbag2", out=d / "plan0.bag", allow_invalid=True)
    ref0 = read_export(res0.path)
    model = study.arm.model()
    plant = ArmModel(model.arm.with_actuators(Actuator(viscous=VISCOUS)))
    Ts = 1.0 / ref0.rate
    gain = study.controller_named("paper").build(model, None, Ts)
    opts = study.simulation.build(Ts)
    pert = Perturbation.paper()
    lab0 = run_reference(ref0, plant, gain, opts, pert)
    write_recorded_bag(d / "rec0.bag", lab0, ref0, LabNoise(jitter=0.1, drop=(int(0.4 * lab0.t.size),), seed=7),
                       study.record)
    t_id = time.perf_counter()
    ident = identify_recorded(loaded, d / "rec0.bag", d / "plan0.bag")
    id_s = time.perf_counter() - t_id
    write_fragment(ident, d / "identified.toml")
    est = {e.name: e for e in ident.estimates}
    truth = {"m_tip_scale": 1.1, "EI_scale": 0.8, "viscous": VISCOUS}
    rel = {k: abs(est[k].value - v) / v for k, v in truth.items()}
    (d / "lab2.toml").write_text(one.replace('[arm]\npreset = "table1"\nmodes = 2\n',
                                             '[arm]\nfrom = "identified.toml"\n'))
    loaded2 = load_study(d / "lab2.toml")
    assert run_study(loaded2, d / "r1", backend=SerialBackend(), parts=("runs",)).ok
    res1 = export_run(d / "r1", sel, fmt="rosbag2_mcap", out=d / "plan1.bag", allow_invalid=True)
    ref1 = read_export(res1.path)
    after = run_reference(ref1, plant, gain, opts, pert).metrics.residual_peak * 1e3
    rt_s = time.perf_counter() - t_start
    t_ad = time.perf_counter()
    replan = optimal_replanner(study.motion.theta0, study.motion.thetaf, tf, m=5, method="least-squares",
                               target_ratio=1e-6, rtol=study.simulation.rtol, atol=study.simulation.atol)
    ad = adapt(plant, pert, lambda m, src: study.controller_named("paper").build(m, src, Ts), opts, replan,
               iterations=1, nominal_check=False)
    ad_s = time.perf_counter() - t_ad
    out = {"tf": tf, "before_mm": lab0.metrics.residual_peak * 1e3, "after_mm": after,
           "adapt_mm": ad.final.residual_mm, "adapt_first_mm": ad.iterations[0].residual_mm,
           "rel": rel, "estimates": {k: [e.value, e.ci95] for k, e in est.items()},
           "chi2": float(ident.result.reduced_chi2), "fit": ident.result.status,
           "planned_valid": bool(res0.reference.metadata["checks"]["valid"]),
           "replanned_valid": bool(res1.reference.metadata["checks"]["valid"]),
           "identify_s": id_s, "round_trip_s": rt_s, "adapt_s": ad_s}
    print(f"t_f = {tf:g} s: residual {out['before_mm']:.3f} mm -> {after:.3f} mm after one round trip; [adapt] "
          f"{out['adapt_first_mm']:.3f} -> {out['adapt_mm']:.3f} mm (ratio {after / out['adapt_mm']:.3f}); "
          f"identified m_tip {est['m_tip_scale'].value:.5f} +- {est['m_tip_scale'].ci95:.2g}, EI "
          f"{est['EI_scale'].value:.5f} +- {est['EI_scale'].ci95:.2g}, viscous {est['viscous'].value:.5f} +- "
          f"{est['viscous'].ci95:.2g} (rel. errors {', '.join(f'{k} {v:.2e}' for k, v in rel.items())}); chi2 "
          f"{out['chi2']:.3f}; plan valid: {out['planned_valid']}, re-planned: {out['replanned_valid']}; identify {id_s:.1f} s, "
          f"round trip {rt_s:.1f} s, adapt {ad_s:.1f} s")
    return out


def _read_bench(work: Path) -> tuple[float, float, int]:
    """(read_s, baseline_s, samples) for a 10 s record at 1 kHz, 8 signals."""
    from rosbags.rosbag2 import Reader

    from flexopt.studies.exports import ExportedReference
    from flexopt.studies.exports.rosbag2 import typestore
    from flexopt.studies.lab import LabNoise, write_recorded_bag
    from flexopt.studies.recorded import read_record
    from flexopt.studies.specs import RecordSpec

    rate, tf, t_after = 1000.0, 8.0, 2.0
    t = np.arange(int((tf + t_after) * rate) + 1) / rate
    s = np.clip(t / tf, 0, 1)
    q = np.column_stack([1.5 * (10 * s**3 - 15 * s**4 + 6 * s**5)] * 2)
    z = np.zeros_like(q)
    ref = ExportedReference({"rate_hz": rate, "t0_s": 0.0, "tf_s": tf}, ("j1", "j2"), t[: int(tf * rate) + 1],
                            q[: int(tf * rate) + 1], z[: int(tf * rate) + 1], z[: int(tf * rate) + 1],
                            z[: int(tf * rate) + 1])
    run = SimpleNamespace(t=t, theta=q, dtheta=z, theta_meas=q, dtheta_meas=z, u=0.1 * q, tip=1e-3 * q)
    bag = write_recorded_bag(work / "long.bag", run, ref, LabNoise(jitter=0.1, drop=(5000,), seed=1))
    start = time.perf_counter()
    rec = read_record(bag, RecordSpec(), ref, t_after)
    read_s = time.perf_counter() - start
    ts = typestore()
    start = time.perf_counter()
    with Reader(bag) as r:
        msgs = [ts.deserialize_cdr(raw, c.msgtype) for c, _, raw in r.messages()]
    base_s = time.perf_counter() - start
    assert len(msgs) == 2 * t.size and rec.record.n_samples == t.size
    return read_s, base_s, int(t.size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tf", default=",".join(f"{v:g}" for v in TFS), help="comma-separated t_f (s)")
    args = ap.parse_args()
    tfs = [float(v) for v in args.tf.split(",")]
    text = (ROOT / "studies" / "lab.toml").read_text()
    work = Path(tempfile.mkdtemp(prefix="round-trip-"))
    try:
        read_s, base_s, k = _read_bench(work)
        print(f"read + resample a 10 s record at 1 kHz (8 signals, {k} samples, 2 topics): {read_s:.3f} s; "
              f"rosbags deserialisation alone {base_s:.3f} s (ratio {read_s / base_s:.2f})")
        rows = [_round_trip(work, text, tf) for tf in tfs]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    key = {r["tf"]: f"{r['tf']:g}" for r in rows}
    res = {
        "identified_rel_err": {key[r["tf"]]: max(r["rel"]["m_tip_scale"], r["rel"]["EI_scale"]) for r in rows},
        "friction_rel_err": {key[r["tf"]]: r["rel"]["viscous"] for r in rows},
        "residual_after_round_trip_mm": {key[r["tf"]]: r["after_mm"] for r in rows},
        "adapt_residual_mm": {key[r["tf"]]: r["adapt_mm"] for r in rows},
        "round_trip_over_adapt": {key[r["tf"]]: r["after_mm"] / r["adapt_mm"] for r in rows},
        "residual_before_mm": {key[r["tf"]]: r["before_mm"] for r in rows},
        "planned_valid": {key[r["tf"]]: r["planned_valid"] for r in rows},
        "replanned_valid": {key[r["tf"]]: r["replanned_valid"] for r in rows},
        "reduced_chi2": {key[r["tf"]]: r["chi2"] for r in rows},
        "read_s": read_s, "read_baseline_s": base_s, "read_ratio": read_s / base_s,
        "targets_met": bool(all(max(r["rel"]["m_tip_scale"], r["rel"]["EI_scale"]) <= 0.02
                                and r["rel"]["viscous"] <= 0.10 and r["after_mm"] <= 1.2 * r["adapt_mm"]
                                for r in rows) and read_s <= 1.0),
    }
    print(json.dumps(res, sort_keys=True))


if __name__ == "__main__":
    main()
