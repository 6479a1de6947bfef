"""Replay a sampled reference: a desired source and Eq. (13) gains from samples at a controller's rate.

What a real controller receives is a table of samples at its rate (e.g. a
file written by ``flexopt export``): theta_d, theta_d', u_ff and the gains at
t_k = t0 + k / rate.  :class:`ReplaySource` and :class:`ReplayGain` hold each
sample over [t_k, t_{k+1}) (zero-order hold) and the last one after the end,
so that :func:`~flexopt.simulation.simulate` with ``sample_period = 1 / rate``
applies exactly those samples (the round trip of an export).

The replayed reference has no modal coordinates: ``desired(t).Q`` is zero
(``ne`` columns, so the plant's tip deflection is still computed), hence the
simulation's ``tip_d`` series is zero; give ``peak_deflection_ratio`` (from the
exported tip deflections) for the small-deflection validity flag.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from ..control.feedback import GainAt, GainSamples
from ..control.recursion import DesiredMotion

__all__ = ["ReplaySource", "ReplayGain"]


def _samples(a, name: str, k: int | None = None) -> np.ndarray:
    x = np.array(a, dtype=float, order="C")
    if x.ndim != 2 or x.shape[0] < 1 or (k is not None and x.shape[0] != k):
        want = "(k, n)" if k is None else f"({k}, n)"
        raise ValueError(f"{name} must be an array of shape {want}, got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite")
    x.setflags(write=False)
    return x


def _index(t, t0: float, rate: float, k: int) -> np.ndarray:
    """Sample held at t: floor((t - t0) rate) (a sample time maps to its own sample), clipped to [0, k - 1]."""
    i = np.floor((np.asarray(t, float) - t0) * rate + 1e-6).astype(np.int64)
    return np.clip(i, 0, k - 1)


@dataclass(frozen=True, eq=False)
class ReplaySource:
    """A desired source from samples at ``rate`` (Hz) from ``t0`` (zero-order hold; see the module docstring).

    Parameters
    ----------
    t0 : float
        Time of the first sample (s).
    tf : float
        End of the planned motion (s; the residual window starts there).
    rate : float
        Sample rate (Hz).
    theta, dtheta, u_ff : array_like (k, n)
        Desired joint angles (rad), velocities (rad/s), feedforward torque (N m).
    ne : int
        Elastic coordinates of the plant (the width of the zero ``Q``).
    ddtheta : array_like (k, n), optional
        Desired accelerations (rad/s^2; zero when not given).
    e2, peak_deflection_ratio : float, optional
        Reported in the metrics when given.
    """

    t0: float
    tf: float
    rate: float
    theta: np.ndarray
    dtheta: np.ndarray
    u_ff: np.ndarray
    ne: int
    ddtheta: np.ndarray | None = None
    e2: float | None = None
    peak_deflection_ratio: float | None = None

    status = "success"
    message = "replayed samples"
    ok = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"rate must be > 0 Hz, got {self.rate!r}")
        th = _samples(self.theta, "theta")
        object.__setattr__(self, "theta", th)
        object.__setattr__(self, "dtheta", _samples(self.dtheta, "dtheta", th.shape[0]))
        object.__setattr__(self, "u_ff", _samples(self.u_ff, "u_ff", th.shape[0]))
        dd = np.zeros_like(th) if self.ddtheta is None else _samples(self.ddtheta, "ddtheta", th.shape[0])
        object.__setattr__(self, "ddtheta", dd)
        for name in ("t0", "tf", "rate"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def desired(self, t) -> DesiredMotion:
        """The held samples at ``t`` (scalar or 1-D); Q = Q' = Q'' = 0."""
        t_arr = np.asarray(t, dtype=float)
        tt = np.atleast_1d(t_arr)
        i = _index(tt, self.t0, self.rate, self.theta.shape[0])
        z = np.zeros((tt.size, int(self.ne)))
        ddtheta = cast(np.ndarray, self.ddtheta)  # zeros when not given: set by __post_init__
        d = DesiredMotion(tt.copy(), self.theta[i], self.dtheta[i], ddtheta[i], z, z.copy(), z.copy(),
                          self.u_ff[i])
        if t_arr.ndim == 0:
            return DesiredMotion(t_arr.copy(), d.theta[0], d.dtheta[0], d.ddtheta[0], z[0], z[0], z[0], d.u_ff[0])
        return d


@dataclass(frozen=True, eq=False)
class ReplayGain:
    """Eq. (13) gains from samples ``Kp``, ``Kd`` (k, n) at ``rate`` (Hz) from ``t0`` (zero-order hold)."""

    t0: float
    rate: float
    Kp: np.ndarray
    Kd: np.ndarray

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"rate must be > 0 Hz, got {self.rate!r}")
        kp = _samples(self.Kp, "Kp")
        object.__setattr__(self, "Kp", kp)
        object.__setattr__(self, "Kd", _samples(self.Kd, "Kd", kp.shape[0]))
        object.__setattr__(self, "t0", float(self.t0))
        object.__setattr__(self, "rate", float(self.rate))

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.Kp.shape[1])

    def at(self, t: float) -> GainAt:
        """(Kp, Kd) held at time t, each (n,)."""
        i = int(_index(float(t), self.t0, self.rate, self.Kp.shape[0]))
        return GainAt(self.Kp[i].copy(), self.Kd[i].copy())

    def sample(self, t_grid) -> GainSamples:
        """Gains on a time grid (len, n)."""
        t = np.atleast_1d(np.asarray(t_grid, dtype=float)).ravel()
        i = _index(t, self.t0, self.rate, self.Kp.shape[0])
        return GainSamples(t, self.Kp[i], self.Kd[i])
