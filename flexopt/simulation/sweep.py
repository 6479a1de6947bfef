"""Sweeps over the motion time t_f (paper Sec. 4.2, Fig. 3).

* :func:`tf_sweep`: the initial elastic error ``|e|^2 = |Q_d(t0)|^2 + |Q_d'(t0)|^2``
  of the backward recursion along the quintic, for each t_f (Fig. 3), and a
  criterion naming the "critical" t_f below which motions count as fast.
* :func:`closed_loop_sweep`: per t_f and planner, the closed-loop residual
  vibration (one tidy row per run).

Each grid point is an independent call (:func:`tf_sweep_point`,
:func:`closed_loop_point`) taking only picklable arguments (an
:class:`~flexopt.model.links.Arm` is accepted wherever a model is), so a
higher layer can farm points out to processes; the sweeps themselves run
sequentially and report progress through ``on_point(i, total)``.

Critical t_f
------------
|e|^2(t_f) is not monotone: it dips where t_f fits whole periods of an
elastic mode.  The criterion therefore works on the **upper envelope taken
from the right**, ``E(t_f) = max_{s >= t_f} e2(s)`` (the running maximum as
t_f decreases from the slowest motion), which is non-increasing in t_f.  The
critical t_f is the largest grid value with ``E(t_f) >= threshold``: every
slower motion on the grid has |e|^2 below the threshold, and at t_f itself or
somewhat faster the threshold is reached.  ``threshold`` is an absolute |e|^2
level, or, with ``relative=True`` (default), a factor on the slow-motion
level ``E(t_f,max)`` (default 100, i.e. two decades above it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

if TYPE_CHECKING:  # pandas is imported by the functions that build tables
    import pandas as pd

from ..control.feedback import ConstantGain, schedule_gain
from ..control.recursion import backward_recursion
from ..model.dynamics import ArmModel
from ..model.links import Arm
from ..trajectories import quintic
from .baselines import PLANNERS
from .closed_loop import SimulationOptions, simulate
from .perturbation import Perturbation

__all__ = [
    "DEFAULT_TF_GRID",
    "SweepPoint",
    "SweepResult",
    "tf_sweep_point",
    "tf_sweep",
    "critical_tf",
    "upper_envelope",
    "closed_loop_point",
    "closed_loop_sweep",
    "paper_gain",
    "scheduled_gain",
]

#: Fig. 3 grid: 1.0 to 8.0 s in steps of 0.05 s (fine enough to show the dips)
DEFAULT_TF_GRID = np.round(np.arange(1.0, 8.0 + 1e-9, 0.05), 10)


def _as_model(model_or_arm) -> ArmModel:
    if isinstance(model_or_arm, ArmModel):
        return model_or_arm
    if isinstance(model_or_arm, Arm):
        return ArmModel(model_or_arm)
    raise TypeError(f"expected an ArmModel or an Arm, got {type(model_or_arm).__name__}")


def _tf_grid(tf_grid) -> np.ndarray:
    g = np.atleast_1d(np.asarray(DEFAULT_TF_GRID if tf_grid is None else tf_grid, float)).ravel()
    if g.size < 1 or not np.all(np.isfinite(g)) or np.any(g <= 0):
        raise ValueError("tf_grid must hold finite motion times > 0")
    if g.size > 1 and np.any(np.diff(g) <= 0):
        raise ValueError("tf_grid must be strictly increasing")
    return g


# ---------------------------------------------------------------------------- Fig. 3
@dataclass(frozen=True)
class SweepPoint:
    """|e|^2 of the backward recursion along the quintic for one t_f (s)."""

    tf: float
    e2: float
    status: str
    peak_deflection_ratio: float
    seconds: float


def tf_sweep_point(model, theta0, thetaf, tf: float, rtol: float = 1e-8, atol: float = 1e-10) -> SweepPoint:
    """One point of Fig. 3: backward recursion (Eq. 11-12) along the quintic of duration ``tf``."""
    m = _as_model(model)
    rec = backward_recursion(m, quintic(theta0, thetaf, float(tf)), rtol=rtol, atol=atol)
    e2 = float(rec.e2) if rec.ok else float("nan")
    return SweepPoint(float(tf), e2, rec.status, float(rec.peak_deflection_ratio), float(rec.seconds))


def upper_envelope(e2) -> np.ndarray:
    """E_i = max_{j >= i} e2_j (running maximum from the right); NaN entries are skipped."""
    a = np.asarray(e2, float)
    a = np.where(np.isfinite(a), a, -np.inf)
    env = np.maximum.accumulate(a[::-1])[::-1]
    return np.where(np.isfinite(env), env, np.nan)


def critical_tf(tf, e2, threshold: float = 100.0, relative: bool = True) -> float | None:
    """Largest t_f whose right envelope of |e|^2 reaches the threshold (see module docstring).

    ``relative=True``: the level is ``threshold * E(t_f,max)``.  Returns None when
    no grid point reaches it.
    """
    if not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a finite number > 0, got {threshold!r}")
    tf = np.asarray(tf, float)
    env = upper_envelope(e2)
    level = threshold * env[-1] if relative else threshold
    hit = np.flatnonzero(np.isfinite(env) & (env >= level))
    return float(tf[hit[-1]]) if hit.size else None


@dataclass(frozen=True)
class SweepResult:
    """Fig. 3 data: |e|^2 against t_f, its right envelope and the critical t_f.

    Attributes
    ----------
    tf, e2, envelope, peak_deflection_ratio : ndarray
        Grid (s), |e|^2 (NaN where the recursion failed), right envelope, and the
        peak desired tip deflection / link length.
    status : tuple of str
        Recursion status per point.
    critical_tf : float or None
        See :func:`critical_tf`.
    threshold, relative, level : float, bool, float
        The criterion's parameters and the absolute |e|^2 level it used.
    seconds : float
        Wall time of the sweep.
    """

    tf: np.ndarray
    e2: np.ndarray
    envelope: np.ndarray
    peak_deflection_ratio: np.ndarray
    status: tuple[str, ...]
    critical_tf: float | None
    threshold: float
    relative: bool
    level: float
    seconds: float

    def e2_at(self, tf: float) -> float:
        """|e|^2 at the grid point nearest to ``tf``."""
        return float(self.e2[int(np.argmin(np.abs(self.tf - tf)))])

    def to_frame(self) -> pd.DataFrame:
        """One row per t_f: ``tf_s, e2, envelope, peak_deflection_ratio, status``."""
        import pandas as pd

        return pd.DataFrame({"tf_s": self.tf, "e2": self.e2, "envelope": self.envelope,
                             "peak_deflection_ratio": self.peak_deflection_ratio, "status": list(self.status)})


def tf_sweep(model, theta0, thetaf, tf_grid=None, rtol: float = 1e-8, atol: float = 1e-10,
             threshold: float = 100.0, relative: bool = True,
             on_point: Callable[[int, int], None] | None = None) -> SweepResult:
    """Fig. 3: |e|^2(t_f) of the quintic Theta0 -> Theta_f for each t_f of the grid, and the critical t_f.

    Parameters
    ----------
    model : ArmModel or Arm
        Planning model.
    theta0, thetaf : array_like (n,)
        End positions (rad).
    tf_grid : array_like, optional
        Increasing motion times (s); default :data:`DEFAULT_TF_GRID`.
    rtol, atol : float
        Recursion tolerances.
    threshold, relative : float, bool
        Criterion of :func:`critical_tf`.
    on_point : callable, optional
        Called as ``on_point(i, total)`` after point i (1-based).
    """
    m = _as_model(model)
    grid = _tf_grid(tf_grid)
    start = time.perf_counter()
    pts = []
    for i, tf in enumerate(grid, 1):
        pts.append(tf_sweep_point(m, theta0, thetaf, tf, rtol=rtol, atol=atol))
        if on_point is not None:
            on_point(i, grid.size)
    e2 = np.array([p.e2 for p in pts])
    env = upper_envelope(e2)
    crit = critical_tf(grid, e2, threshold, relative)
    level = float(threshold * env[-1] if relative else threshold)
    return SweepResult(grid, e2, env, np.array([p.peak_deflection_ratio for p in pts]),
                       tuple(p.status for p in pts), crit, float(threshold), bool(relative), level,
                       time.perf_counter() - start)


# ---------------------------------------------------------------------------- closed-loop sweep
def paper_gain(model, desired):
    """Gain factory: the experiment's constant gains (Sec. 4.3), whatever the desired source."""
    return ConstantGain.paper()


def scheduled_gain(model, desired):
    """Gain factory: :func:`~flexopt.control.feedback.schedule_gain` along the desired source."""
    return schedule_gain(model, desired)


def closed_loop_point(model, plant, theta0, thetaf, tf: float, planners=None, gain_factory=paper_gain,
                      options: SimulationOptions = SimulationOptions(),
                      perturbation: Perturbation | None = None) -> list[dict]:
    """One t_f of :func:`closed_loop_sweep`: a metrics row per planner.

    ``planners``: ``{name: planner(model, theta0, thetaf, tf) -> desired source}``
    (default :data:`flexopt.simulation.baselines.PLANNERS`).  ``gain_factory(model,
    desired) -> gain``.  A planner that raises ``ValueError`` (e.g. a shaper longer
    than the motion) gives a row with status ``"skipped"`` and the reason in ``message``.
    """
    m = _as_model(model)
    p = _as_model(plant)
    planners = PLANNERS if planners is None else planners
    rows = []
    for name, planner in planners.items():
        row = {"tf_s": float(tf), "planner": name}
        try:
            src = planner(m, theta0, thetaf, float(tf))
        except ValueError as exc:
            row.update(status="skipped", message=str(exc), valid=False)
            rows.append(row)
            continue
        res = simulate(p, src, gain_factory(m, src), options, perturbation)
        row["status"] = res.status
        row["message"] = res.message
        row.update(res.metrics.as_row())
        row["tf_s"] = float(tf)
        rows.append(row)
    return rows


def closed_loop_sweep(model, plant, theta0, thetaf, tf_grid, planners=None, gain_factory=paper_gain,
                      options: SimulationOptions = SimulationOptions(), perturbation: Perturbation | None = None,
                      on_point: Callable[[int, int], None] | None = None) -> pd.DataFrame:
    """Residual vibration of each planner for each t_f on the (nominal or perturbed) plant.

    Returns a tidy DataFrame, one row per (t_f, planner), columns as
    :func:`~flexopt.simulation.metrics.metrics_table` (units in the names) plus
    ``tf_s`` and ``planner``.  See :func:`closed_loop_point` for the arguments.
    """
    import pandas as pd

    m = _as_model(model)
    p = _as_model(plant)
    grid = _tf_grid(tf_grid)
    rows: list[dict] = []
    for i, tf in enumerate(grid, 1):
        rows += closed_loop_point(m, p, theta0, thetaf, tf, planners, gain_factory, options, perturbation)
        if on_point is not None:
            on_point(i, grid.size)
    return pd.DataFrame(rows)
