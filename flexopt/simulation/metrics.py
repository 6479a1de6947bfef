"""Figures of merit of one closed-loop run (paper Sec. 4.2) and the tidy comparison table.

Every length is in metres, every angle in radians, every torque in N m.
The residual window is ``[t_f, t_f + t_after]``: the paper's claim is that
the tip vibration there is negligible with the backward-recursion
feedforward (Figs. 7-8) and appears, small, on the disturbed plant
(Figs. 13-14).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pandas is imported by the functions that build tables
    import pandas as pd

from ..diagnostics import (DEFLECTION_DESIRED, DEFLECTION_SIMULATED, STOPPED_BEFORE_END, STOPPED_BEFORE_TF,
                           WarningRecord, join_codes, join_text)

__all__ = ["Metrics", "compute_metrics", "metrics_table"]


@dataclass(frozen=True)
class Metrics:
    """Scalar results of one closed-loop simulation.

    Attributes
    ----------
    tf, t_after : float
        End of the planned motion and length of the residual window (s).
    final_joint_error : float
        ``|Theta(t_f) - Theta_f|`` (rad, Euclidean norm over joints).
    final_joint_error_per_joint : ndarray (n,)
        ``|theta_i(t_f) - theta_f,i|`` (rad).
    end_joint_error : float
        ``|Theta(t_f + t_after) - Theta_f|`` (rad): where the joints settle.
    residual_peak_tip, residual_rms_tip : ndarray (n,)
        Peak and RMS of the tip deflection ``w_i(L_i)`` of each link over the
        residual window (m).
    peak_u : ndarray (n,)
        Peak applied joint torque over the whole run (N m).
    e2 : float or None
        ``|Q_d(t0)|^2 + |Q_d'(t0)|^2`` of the desired source (Fig. 3);
        None when the source has no elastic plan (rigid baselines).
    peak_deflection_ratio_desired, peak_deflection_ratio_sim : float
        Max over time and links of ``|w_i(L_i)| / L_i`` along the desired and
        along the simulated motion (small-deflection model validity).
    valid : bool
        Both ratios below the validity threshold and the run succeeded.
    warnings : tuple of WarningRecord
        What is doubtful, as records (code, value, threshold, text) of
        :mod:`flexopt.diagnostics`.
    n_steps, n_rhs : int
        Integrator work (accepted steps, right-hand-side evaluations).
    seconds : float
        Wall time of the simulation.
    zoh_gain_ratio : float or None
        Largest velocity gain over the zero-order-hold bound ``2 J / Ts``
        (:func:`~flexopt.simulation.closed_loop.zoh_velocity_gain_limit`);
        >= 1 means the sampled loop is expected to be unstable (a necessary
        condition for the exact velocity and for the raw backward difference;
        the filtered estimate is judged by ``sampled_spectral_radius``).  None
        for continuous control.
    sampled_spectral_radius : float or None
        Largest spectral radius of the linearised sampled closed loop (plant
        at theta_d(t), Q = 0, with the controller's velocity estimate) over 5
        points of the motion (:func:`~flexopt.simulation.stability.check_sampled_loop`);
        >= 1: unstable.  None for continuous control.
    """

    tf: float
    t_after: float
    final_joint_error: float
    final_joint_error_per_joint: np.ndarray
    end_joint_error: float
    residual_peak_tip: np.ndarray
    residual_rms_tip: np.ndarray
    peak_u: np.ndarray
    e2: float | None
    peak_deflection_ratio_desired: float
    peak_deflection_ratio_sim: float
    valid: bool
    warnings: tuple[WarningRecord, ...] = field(default_factory=tuple)
    n_steps: int = 0
    n_rhs: int = 0
    seconds: float = 0.0
    zoh_gain_ratio: float | None = None
    sampled_spectral_radius: float | None = None

    @property
    def residual_peak(self) -> float:
        """Largest residual tip deflection over the links (m)."""
        return float(np.max(self.residual_peak_tip)) if self.residual_peak_tip.size else float("nan")

    def as_row(self) -> dict:
        """Flat dict with units in the column names (one table row)."""
        row: dict = {
            "tf_s": self.tf,
            "t_after_s": self.t_after,
            "final_error_rad": self.final_joint_error,
        }
        for i, v in enumerate(self.final_joint_error_per_joint, 1):
            row[f"final_error_joint{i}_rad"] = float(v)
        row["end_error_rad"] = self.end_joint_error
        for i, v in enumerate(self.residual_peak_tip, 1):
            row[f"residual_peak_tip{i}_m"] = float(v)
        for i, v in enumerate(self.residual_rms_tip, 1):
            row[f"residual_rms_tip{i}_m"] = float(v)
        row["residual_peak_m"] = self.residual_peak
        for i, v in enumerate(self.peak_u, 1):
            row[f"peak_u{i}_Nm"] = float(v)
        row["e2"] = self.e2
        row["peak_deflection_ratio_desired"] = self.peak_deflection_ratio_desired
        row["peak_deflection_ratio_sim"] = self.peak_deflection_ratio_sim
        row["zoh_gain_ratio"] = self.zoh_gain_ratio
        row["sampled_spectral_radius"] = self.sampled_spectral_radius
        row["valid"] = self.valid
        row["n_steps"] = self.n_steps
        row["n_rhs"] = self.n_rhs
        row["seconds"] = self.seconds
        row["warning_codes"] = join_codes(self.warnings)
        row["warnings"] = join_text(self.warnings)
        return row


#: largest |w_i(L_i)| / L_i for which the small-deflection model is trusted (the validity flag, 10 %)
VALIDITY_THRESHOLD = 0.10


def _nan(n: int) -> np.ndarray:
    return np.full(n, np.nan)


def compute_metrics(t, theta, u, tip, tip_d, theta_f, lengths, *, tf, t_after, e2=None,
                    peak_ratio_desired=None, threshold=VALIDITY_THRESHOLD, ok=True, n_steps=0, n_rhs=0,
                    seconds=0.0, extra_warnings=(), tip_rest=None) -> Metrics:
    """Metrics from sampled arrays: t (k,), theta (k, n), u (k, n), tip and tip_d (k, n) in metres.

    ``theta_f`` (n,) is the goal, ``lengths`` (n,) the link lengths (m).  The
    value "at t_f" is the first sample at or after ``tf``.  Quantities over a
    window that the run did not reach are NaN (and the run is flagged invalid).
    ``extra_warnings`` (WarningRecord) come first in ``Metrics.warnings``.
    ``tip_rest`` (n,): the tip deflection of the plant at rest at Theta_f (its
    static sag under gravity; default 0): the residual vibration is measured
    from it, the validity of the small-deflection model on the whole deflection.
    """
    t = np.asarray(t, float).reshape(-1)
    n = np.asarray(theta_f).size
    theta = np.asarray(theta, float).reshape(t.size, n)
    u = np.asarray(u, float).reshape(-1, n)
    tip = np.asarray(tip, float).reshape(t.size, n)
    tip_d = np.asarray(tip_d, float).reshape(-1, n)
    lengths = np.asarray(lengths, float)
    theta_f = np.asarray(theta_f, float)
    warnings = list(extra_warnings)
    eps = 1e-9 * max(1.0, abs(tf))
    i_f = int(np.searchsorted(t, tf - eps)) if t.size else 0
    t_end = tf + t_after
    reached_tf = t.size > 0 and i_f < t.size
    reached_end = t.size > 0 and t[-1] >= t_end - eps
    if reached_tf:
        err_j = np.abs(theta[i_f] - theta_f)
        err = float(np.linalg.norm(theta[i_f] - theta_f))
        win = slice(i_f, None)
        vib = tip[win] if tip_rest is None else tip[win] - np.asarray(tip_rest, float).reshape(1, n)
        res_peak = np.max(np.abs(vib), axis=0)
        res_rms = np.sqrt(np.mean(vib ** 2, axis=0))
    else:
        err_j, err, res_peak, res_rms = _nan(n), float("nan"), _nan(n), _nan(n)
        warnings.append(WarningRecord(STOPPED_BEFORE_TF, t[-1] if t.size else None, tf, "the run stopped before t_f"))
    if reached_end:
        end_err = float(np.linalg.norm(theta[-1] - theta_f))
    else:
        end_err = float("nan")
        if reached_tf:
            warnings.append(WarningRecord(STOPPED_BEFORE_END, t[-1], t_end, "the run stopped before t_f + t_after"))
    peak_u = np.max(np.abs(u), axis=0) if u.size else _nan(n)
    ratio_sim = float(np.max(np.abs(tip) / lengths)) if tip.size else float("nan")
    if peak_ratio_desired is None:
        peak_ratio_desired = float(np.max(np.abs(tip_d) / lengths)) if tip_d.size else 0.0
    peak_ratio_desired = float(peak_ratio_desired)
    if e2 is not None:
        e2 = float(e2)
        if not np.isfinite(e2):
            e2 = None
    if peak_ratio_desired >= threshold:
        warnings.append(WarningRecord(DEFLECTION_DESIRED, peak_ratio_desired, threshold,
                                      f"desired tip deflection reaches {peak_ratio_desired:.3g} of the link length "
                                      f"(validity threshold {threshold:g})"))
    if not np.isfinite(ratio_sim) or ratio_sim >= threshold:
        warnings.append(WarningRecord(DEFLECTION_SIMULATED, ratio_sim, threshold,
                                      f"simulated tip deflection reaches {ratio_sim:.3g} of the link length "
                                      f"(validity threshold {threshold:g})"))
    valid = bool(ok and reached_end and peak_ratio_desired < threshold and np.isfinite(ratio_sim)
                 and ratio_sim < threshold)
    return Metrics(
        tf=float(tf), t_after=float(t_after), final_joint_error=err, final_joint_error_per_joint=err_j,
        end_joint_error=end_err, residual_peak_tip=res_peak, residual_rms_tip=res_rms, peak_u=peak_u,
        e2=e2, peak_deflection_ratio_desired=peak_ratio_desired, peak_deflection_ratio_sim=ratio_sim,
        valid=valid, warnings=tuple(warnings), n_steps=int(n_steps), n_rhs=int(n_rhs),
        seconds=float(seconds),
    )


def _label_dict(labels) -> dict:
    if isinstance(labels, dict):
        return dict(labels)
    if isinstance(labels, (tuple, list)):
        return {f"label{i}": v for i, v in enumerate(labels)}
    return {"run": labels}


def metrics_table(results) -> pd.DataFrame:
    """One row per run: label columns, ``status``, then :meth:`Metrics.as_row` (units in names).

    ``results``: a dict ``{name: SimulationResult}`` (label column ``run``), or
    a list of ``(labels, SimulationResult)`` where ``labels`` is a dict of
    label columns (e.g. ``{"planner": "method", "plant": "disturbed"}``), a
    tuple (columns ``label0, label1, ...``) or a scalar (column ``run``).
    """
    import pandas as pd

    items = list(results.items()) if isinstance(results, dict) else list(results)
    rows = []
    for labels, res in items:
        row = _label_dict(labels)
        row["status"] = res.status
        row.update(res.metrics.as_row())
        rows.append(row)
    return pd.DataFrame(rows)
