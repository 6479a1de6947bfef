"""Take a stored plan to a real arm: its reference and feedforward sampled at the controller's rate.

``flexopt export RESULTS_DIR --run SELECTOR --rate HZ --format csv|json|ros2`` calls
:func:`export_run`: select one closed-loop run of a results directory, sample
it at t_k = t0 + k / rate (k = 0..K, K = ceil((t_f - t0) rate); a last sample
after t_f is the rest state), check the samples, and write one file
(:mod:`~flexopt.studies.export_formats`) atomically, or nothing.

What is sampled
---------------
* Theta_d, Theta_d', Theta_d'' (and Theta_d''' for the jerk check) from the
  run's joint trajectory (PPoly data, exact);
* u_ff (Eq. 10) and the desired tip deflections w_i(L_i) from the run's stored
  :class:`~flexopt.control.reference.ReferenceFit` (degree-5 splines through
  the recursion's values, accurate to 1e-6 of each channel's peak);
* the gains Kp, Kd of the run's controller (constant, or the scheduled k(t)
  stored with the run).

All of it is in the run's point (``export`` record of
:func:`~flexopt.studies.tasks.run_task`): nothing is integrated again.  With
``recompute=True`` the backward recursion and the gains are recomputed from
the stored trajectory with this flexopt, and u_ff and Q_d are evaluated at
every sample.

Run selector
------------
A run name of ``summary.csv`` (``optimal-tf003.0000-nominal``), or
``key=value`` pairs separated by commas with the keys ``planner``, ``tf``,
``scenario``, ``controller``, ``kind`` (``planner=optimal,tf=3``).  No match
or several matches is an :class:`ExportError` listing the candidates.

Checks, before anything is written (:class:`ExportCheckError`)
--------------------------------------------------------------
1. the stored closed loop of the run succeeded (not unstable, not failed),
   and its stored reference is accurate to :data:`REFERENCE_ACCEPT` (1e-4) of
   each channel's peak (its measured error; else use ``recompute``);
2. the limits of the study's ``[limits]`` (torque on u_ff, velocity,
   acceleration, jerk), sample by sample
   (:func:`~flexopt.control.limits.first_limit_violation`);
3. continuity: for positions (against the velocities), velocities
   (accelerations), accelerations (jerk), u_ff, tip deflections and gains
   (their time derivatives), |x_{k+1} - x_k| <= (1 + margin) Ts max_k|x'_k| +
   1e-6 max_k|x_k| (:func:`~flexopt.control.limits.first_jump`; ``margin``:
   ``[export] continuity_margin``, 0.05).

The error names the first sample that fails: time, joint, value, limit.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..control.limits import LIMIT_UNITS, first_jump, first_limit_violation
from ..control.reference import ReferenceFit, fit_reference
from .errors import did_you_mean
from .export_formats import EXPORT_FORMATS, ExportedReference
from .records import RunRecord, to_jsonable
from .results import METADATA, STUDY_COPY, SUMMARY, ResultStore, RunInfo, atomic_write_text
from .schema import LoadedStudy, StudyError, parse_study
from .controllers import gain_from_data, gain_rates
from .tasks import trajectory_from_data

__all__ = ["export_run", "sample_run", "check_reference", "select_run", "ExportError", "ExportCheckError",
           "ExportResult", "SELECTOR_KEYS", "EXPORT_VERSION", "MAX_SAMPLES", "REFERENCE_ACCEPT", "sample_times"]

EXPORT_VERSION = 1
MAX_SAMPLES = 2_000_000
REFERENCE_ACCEPT = 1e-4
"""Largest measured relative error of a stored ReferenceFit that the export accepts (the fit aims at 1e-6)."""
SELECTOR_KEYS = {"planner": "planner", "tf": "tf_s", "scenario": "scenario", "controller": "controller",
                 "kind": "kind"}
"""Selector keys and the summary.csv column each matches."""
_RUN_GROUP = "points/run"


class ExportError(Exception):
    """Bad input to the export (results directory, selector, rate, format): ``summary`` and ``details`` lines.

    ``exit_code`` is the CLI's: 2.
    """

    exit_code = 2

    def __init__(self, summary: str, details: list[str] | tuple[str, ...] = ()):
        super().__init__(summary)
        self.summary = summary
        self.details = tuple(details)


class ExportCheckError(ExportError):
    """A check failed (``check``: "status", "reference", "limits" or "continuity"); nothing written.  CLI exit 3.

    ``violation`` is the :class:`~flexopt.control.limits.LimitViolation` or
    :class:`~flexopt.control.limits.Jump` (None for the status check).
    """

    exit_code = 3

    def __init__(self, check: str, summary: str, details=(), violation=None):
        super().__init__(summary, details)
        self.check = check
        self.violation = violation


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_run` wrote: ``path``, ``format``, the samples (``reference``) and any ``notes``."""

    path: Path
    format: str
    reference: ExportedReference
    notes: tuple[str, ...] = ()


# ----------------------------------------------------------------------------- selection
def _candidates(df: pd.DataFrame, limit: int = 40) -> list[str]:
    lines = []
    for r in df.head(limit).itertuples():
        lines.append(f"  {r.run}  (planner={r.planner}, tf={float(r.tf_s):g}, scenario={r.scenario}, "
                     f"controller={r.controller})")
    if len(df) > limit:
        lines.append(f"  ... and {len(df) - limit} more")
    return lines


def select_run(summary: pd.DataFrame, selector: str) -> pd.Series:
    """The one summary row a selector names (a run name, or ``key=value,...``); ExportError otherwise."""
    sel = selector.strip()
    if not sel:
        raise ExportError("--run: empty selector", ["  expected a run name of summary.csv or key=value pairs"])
    if "=" not in sel:
        hit = summary[summary["run"] == sel]
        if len(hit) == 1:
            return hit.iloc[0]
        hint = did_you_mean(sel, summary["run"].tolist())
        raise ExportError(f"--run {sel!r}: no run of this name" + (f"; did you mean {hint!r}?" if hint else ""),
                          ["  runs:", *_candidates(summary)])
    mask = np.ones(len(summary), bool)
    for part in sel.split(","):
        key, eq, value = (x.strip() for x in part.partition("="))
        if not eq or not key or not value:
            raise ExportError(f"--run {sel!r}: {part.strip()!r} is not key=value",
                              [f"  keys: {', '.join(SELECTOR_KEYS)}"])
        if key not in SELECTOR_KEYS:
            hint = did_you_mean(key, SELECTOR_KEYS)
            raise ExportError(f"--run {sel!r}: unknown key {key!r}" + (f"; did you mean {hint!r}?" if hint else ""),
                              [f"  keys: {', '.join(SELECTOR_KEYS)}"])
        col = summary[SELECTOR_KEYS[key]]
        if key == "tf":
            try:
                v = float(value)
            except ValueError:
                raise ExportError(f"--run {sel!r}: tf={value!r} is not a number of seconds") from None
            mask &= np.isclose(col.to_numpy(float), v, rtol=0, atol=1e-9)
        else:
            mask &= (col.astype(str) == value).to_numpy()
    hit = summary[mask]
    if len(hit) == 1:
        return hit.iloc[0]
    if hit.empty:
        raise ExportError(f"--run {sel!r}: no run matches", ["  runs:", *_candidates(summary)])
    raise ExportError(f"--run {sel!r}: {len(hit)} runs match; add keys (or give a run name) to pick one",
                      ["  matching runs:", *_candidates(hit)])


# ----------------------------------------------------------------------------- loading
#: the summary columns a run's export reads (an older summary.csv may lack the optional ones: None)
_ROW_COLUMNS = ("run", "planner", "kind", "role", "scenario", "controller", "controller_kind", "sample_period_s",
                "point_key", "residual_peak_m")


def _row(row: pd.Series) -> dict:
    """A summary row with every column of :data:`_ROW_COLUMNS` (None where summary.csv has none)."""
    return {**dict.fromkeys(_ROW_COLUMNS), **row.to_dict()}


def _load(results_dir: Path) -> tuple[dict, pd.DataFrame, LoadedStudy]:
    root = Path(results_dir)
    if not (root / METADATA).is_file():
        raise ExportError(f"{root}: not a flexopt results directory (no {METADATA}); run `flexopt run STUDY` first")
    try:
        meta = json.loads((root / METADATA).read_text("utf-8"))
        summary = pd.read_csv(root / SUMMARY)
    except (OSError, ValueError) as exc:
        raise ExportError(f"{root}: cannot read the results ({exc})") from None
    if summary.empty or "run" not in summary.columns:
        raise ExportError(f"{root}: {SUMMARY} lists no closed-loop run")
    try:
        text = (root / STUDY_COPY).read_text("utf-8")
        loaded = parse_study(text, str(root / STUDY_COPY))
    except OSError as exc:
        raise ExportError(f"{root}: cannot read the study copy {STUDY_COPY} ({exc})") from None
    except StudyError as exc:
        raise ExportError(f"the study copy of these results cannot be read by this flexopt: {exc.summary}",
                          exc.detail_lines()) from None
    return meta, summary, loaded


def _run_point(root: Path, row: dict) -> tuple[RunRecord, Path]:
    store = ResultStore(root)
    key = row["point_key"]
    if isinstance(key, str) and key:
        path = store.point_file(_RUN_GROUP, row["run"], key)
        files = [path] if path.is_file() else []
    else:  # results written before summary.csv had point_key
        probe = store.point_file(_RUN_GROUP, row["run"], "KEY")
        files = sorted(probe.parent.glob(probe.name.replace("KEY", "*")))
    if len(files) != 1:
        raise ExportError(f"run {row['run']!r}: its stored point is "
                          + ("missing" if not files else f"ambiguous ({len(files)} files)"),
                          [f"  under {store.path(_RUN_GROUP)}; run the study again (`flexopt run STUDY --out {root}`)"])
    try:
        return RunRecord.from_data(json.loads(files[0].read_text("utf-8"))), files[0]
    except (OSError, ValueError, TypeError) as exc:
        raise ExportError(f"{files[0]}: cannot read the run's point ({exc})") from None


def sample_times(t0: float, tf: float, rate: float) -> np.ndarray:
    """t0 + k / rate, k = 0..K with K = ceil((tf - t0) rate) (the last sample at or just after tf)."""
    k = math.ceil((tf - t0) * rate - 1e-9)
    return t0 + np.arange(k + 1) / rate


def _check_rate(rate, t0: float, tf: float) -> float:
    try:
        r = float(rate)
    except (TypeError, ValueError):
        raise ExportError(f"--rate {rate!r}: expected a rate in Hz") from None
    if not (math.isfinite(r) and r > 0):
        raise ExportError(f"--rate {rate!r}: expected a positive rate in Hz")
    k = math.ceil((tf - t0) * r - 1e-9) + 1
    if k > MAX_SAMPLES:
        raise ExportError(f"--rate {r:g}: {k} samples over the {tf - t0:g} s motion (at most {MAX_SAMPLES})")
    return r


def _recomputed(loaded: LoadedStudy, row: pd.Series, traj, t: np.ndarray):
    """(u, w, du, dw, gain, max_rel_error) from the backward recursion and the controller, recomputed."""
    study = loaded.study
    model = study.arm.model()
    spec = study.planner(row["planner"])
    source = spec.desired_source(model, traj, study.simulation.rtol, study.simulation.atol)
    if not source.ok:
        raise ExportError(f"run {row['run']!r}: the recomputed desired source is {source.status!r}: "
                          f"{source.message}")
    d = source.desired(t)
    u, w = np.asarray(d.u_ff, float), model.tip_deflection(d.Q)
    du, dw = fit_reference(source, model.tip_deflection).derivative(t)
    sp = row["sample_period_s"]
    Ts = None if sp is None or (isinstance(sp, float) and math.isnan(sp)) else float(sp)
    ctrl = study.controller_named(row["controller"])
    sim = study.simulation if ctrl.loop is None else study.simulation.on_loop(ctrl.loop)
    gain = ctrl.build_law(model, source, sim.build("continuous" if Ts is None else Ts))
    return u, w, du, dw, gain, 0.0


def sample_run(results_dir, run: str, rate: float | None = None, *, recompute: bool = False
               ) -> tuple[ExportedReference, dict]:
    """The samples of one stored run at ``rate`` (Hz; default ``[export] rate``), unchecked.

    Returns
    -------
    (ExportedReference, context)
        ``context``: ``row`` (its summary row), ``point`` (the stored point),
        ``study`` (the LoadedStudy of the results' copy), ``notes``.

    Raises
    ------
    ExportError
        Bad directory, selector or rate, or a point without an export record.
    ExportCheckError
        When the stored closed loop did not succeed (check 1).
    """
    root = Path(results_dir)
    meta, summary, loaded = _load(root)
    row = _row(select_run(summary, run))
    point, point_path = _run_point(root, row)
    name = row["run"]
    if point.status != "success":
        why = point.message or point.sim_message or ""
        raise ExportCheckError("status", f"run {name!r}: its stored closed loop is {point.status!r}; "
                               "a plan that did not run safely in simulation is not exported (nothing written)",
                               [f"  {why}"] if why else [])
    rec = point.export
    if rec is None or not rec.usable:
        why = rec.error if rec is not None else "written by an older flexopt"
        raise ExportError(f"run {name!r}: its point holds no export record ({why})",
                          [f"  run the study again: flexopt run STUDY --out {root}"])
    study = loaded.study
    traj = trajectory_from_data(rec.trajectory)
    fit = ReferenceFit.from_data(rec.reference)
    if not recompute and not fit.max_rel_error <= REFERENCE_ACCEPT:
        raise ExportCheckError("reference", f"run {name!r}: its stored reference is accurate to only "
                               f"{fit.max_rel_error:.3g} of its peak (accepted: {REFERENCE_ACCEPT:g}; the node budget "
                               "ran out, or u_ff jumps inside a trajectory interval); nothing written",
                               ["  export with --recompute (u_ff and Q_d evaluated at every sample)"])
    r = _check_rate(study.export.rate if rate is None else rate, traj.t0, traj.tf)
    t = sample_times(traj.t0, traj.tf, r)
    s = traj.evaluate(t)
    n = traj.n
    if recompute:
        u, w, du, dw, gain, err = _recomputed(loaded, row, traj, t)
    else:
        u, w = fit.evaluate(t)
        du, dw = fit.derivative(t)
        gain, err = gain_from_data(rec.gain), fit.max_rel_error
    g = gain.sample(t)
    Kp = np.array(np.broadcast_to(g.Kp, (t.size, n)), float)
    Kd = np.array(np.broadcast_to(g.Kd, (t.size, n)), float)
    dKp, dKd = gain_rates(gain, t, n)
    names = tuple(study.export.names(n))
    sp = row["sample_period_s"]
    run_Ts = None if sp is None or (isinstance(sp, float) and math.isnan(sp)) else float(sp)
    notes = []
    if run_Ts is not None and not math.isclose(run_Ts * r, 1.0, rel_tol=1e-9):
        notes.append(f"the run was simulated with a {run_Ts:g} s controller period; this export is at {r:g} Hz "
                     f"({1.0 / r:g} s)")
    lim = study.limits.build()
    info = RunInfo.from_data(meta)
    md = to_jsonable({
        "format": f"flexopt-export/{EXPORT_VERSION}",
        "study": info.study_name if info.study_name is not None else loaded.name,
        "study_sha256": info.study_sha256 if info.study_sha256 is not None else loaded.sha256,
        "flexopt_version": __version__, "results_flexopt_version": info.flexopt_version, "run": name,
        "planner": row["planner"], "kind": row["kind"], "role": row["role"], "scenario": row["scenario"],
        "controller": row["controller"], "controller_kind": row["controller_kind"],
        "t0_s": traj.t0, "tf_s": traj.tf, "rate_hz": r, "sample_period_s": 1.0 / r, "n_samples": int(t.size),
        "run_sample_period_s": run_Ts, "source": "recomputed" if recompute else "stored",
        "reference_max_rel_error": err, "joint_names": list(names), "frame_id": study.export.frame_id,
        "units": {"t": "s", "positions": "rad", "velocities": "rad/s", "accelerations": "rad/s^2",
                  "effort": "N m (Eq. 10 feedforward)", "tip_deflection": "m", "Kp": "N m/rad", "Kd": "N m s/rad"},
        "limits": {k: getattr(lim, k) for k in LIMIT_UNITS}, "continuity_margin": study.export.continuity_margin,
        "stored_residual_peak_m": row["residual_peak_m"],
        "point": str(point_path.relative_to(root)),
    })
    ref = ExportedReference(md, names, t, s.theta, s.dtheta, s.ddtheta, np.asarray(u, float), np.asarray(w, float),
                            Kp, Kd, rates={"jerk": traj.jerk(t), "effort": du, "tip_deflection": dw, "Kp": dKp,
                                           "Kd": dKd})
    return ref, {"row": row, "point": point, "study": loaded, "notes": tuple(notes)}


# ----------------------------------------------------------------------------- checks
def check_reference(ref: ExportedReference, limits, margin: float) -> None:
    """Checks 2 and 3 of the module docstring; raise :class:`ExportCheckError` naming the first bad sample."""
    rates = {**dict.fromkeys(("jerk", "effort", "tip_deflection", "Kp", "Kd")), **(ref.rates or {})}
    names = ref.joint_names
    run = ref.metadata["run"] if "run" in ref.metadata else None
    v = first_limit_violation(ref.t, {"torque": ref.effort, "velocity": ref.velocities,
                                      "acceleration": ref.accelerations, "jerk": rates["jerk"]}, limits)
    if v is not None:
        raise ExportCheckError("limits", f"run {run!r} at {ref.rate:g} Hz violates limits.{v.kind} "
                               "(nothing written)",
                               [f"  first violating sample: {v.text(names)}",
                                f"  {v.n_samples} of {v.total} samples violate a limit; declared: limits.{v.kind} = "
                                f"{_fmt_limit(getattr(limits, v.kind))} {v.unit}"], v)
    channels = {"position": (ref.positions, ref.velocities, "velocity", "rad", "rad/s"),
                "velocity": (ref.velocities, ref.accelerations, "acceleration", "rad/s", "rad/s^2"),
                "acceleration": (ref.accelerations, rates["jerk"], "jerk", "rad/s^2", "rad/s^3"),
                "effort": (ref.effort, rates["effort"], "du_ff/dt", "N m", "N m/s"),
                "tip deflection": (ref.tip_deflection, rates["tip_deflection"], "dw/dt", "m", "m/s"),
                "Kp": (ref.Kp, rates["Kp"], "dKp/dt", "N m/rad", "N m/(rad s)"),
                "Kd": (ref.Kd, rates["Kd"], "dKd/dt", "N m s/rad", "N m/rad")}
    channels = {k: c for k, c in channels.items() if c[0] is not None and c[1] is not None}
    jump = first_jump(ref.t, channels, margin=margin)
    if jump is not None:
        raise ExportCheckError("continuity", f"run {run!r} at {ref.rate:g} Hz is not continuous: {jump.channel} "
                               "jumps between two samples (nothing written)",
                               [f"  first jump: {jump.text(names)}",
                                "  rule: |x[k+1] - x[k]| <= (1 + margin) Ts max|x'| + 1e-6 max|x| "
                                f"(margin = [export] continuity_margin = {margin:g})"], jump)


def _fmt_limit(v) -> str:
    return "[" + ", ".join(f"{x:g}" for x in v) + "]" if isinstance(v, tuple) else f"{v:g}"


# ----------------------------------------------------------------------------- entry point
def export_run(results_dir, run: str, *, rate: float | None = None, fmt: str = "csv", out=None,
               recompute: bool = False) -> ExportResult:
    """Sample, check and write one run's reference (the ``flexopt export`` command).

    Parameters
    ----------
    results_dir : path
        A results directory written by ``flexopt run``.
    run : str
        Run selector (module docstring).
    rate : float, optional
        Controller rate (Hz); default the study's ``[export] rate`` (1000).
    fmt : str
        A name of :data:`~flexopt.studies.export_formats.EXPORT_FORMATS` (csv, json, ros2).
    out : path, optional
        Output file (default ``RESULTS_DIR/exports/<run>-<rate>hz<suffix>``).
    recompute : bool
        Recompute the backward recursion and the gains instead of using the stored reference.

    Returns
    -------
    ExportResult

    Raises
    ------
    ExportError
        Bad input (exit code 2); :class:`ExportCheckError` when a check fails (exit code 3).
        Nothing is written in either case.
    """
    if fmt not in EXPORT_FORMATS:
        hint = did_you_mean(fmt, EXPORT_FORMATS)
        raise ExportError(f"--format {fmt!r}: no such format" + (f"; did you mean {hint!r}?" if hint else ""),
                          [f"  expected one of: {', '.join(EXPORT_FORMATS)}"])
    form = EXPORT_FORMATS[fmt]
    root = Path(results_dir)
    ref, ctx = sample_run(root, run, rate, recompute=recompute)
    study = ctx["study"].study
    check_reference(ref, study.limits.build(), study.export.continuity_margin)
    path = Path(out) if out is not None else root / "exports" / f"{ref.metadata['run']}-{ref.rate:g}hz{form.suffix}"
    if path.exists() and path.is_dir():
        raise ExportError(f"--out {path}: is a directory")
    ref = replace(ref, metadata={**ref.metadata, "checks": {"status": "success", "limits": list(
        study.limits.build().kinds), "continuity": True}})
    atomic_write_text(path, form.write(ref))
    return ExportResult(path, fmt, ref, ctx["notes"])
