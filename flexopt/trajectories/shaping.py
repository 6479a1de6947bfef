"""Input shapers (Singer–Seering ZV / ZVD) for the baseline comparison.

A shaped command is the convolution of a base joint trajectory with an
impulse sequence, theta(t) = sum_i A_i theta_base(t - t_i).  To finish within
the same fixed time t_f (rest-to-rest in [t0, tf], Eq. (7)), the base motion
is shortened by the shaper duration.  The result is represented exactly as a
PPoly with breakpoints at t0 + t_i and at base-end + t_i.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb
from typing import Callable

import numpy as np
from scipy.interpolate import PPoly

from .base import JointTrajectory
from .polynomial import quintic

__all__ = ["Shaper", "zv_shaper", "zvd_shaper", "shape_trajectory", "shaped", "shaped_quintic"]


@dataclass(frozen=True)
class Shaper:
    """Impulse sequence: amplitudes A_i (sum 1) at times t_i (0 = t_0 <= t_1 <= ...)."""

    amplitudes: np.ndarray
    times: np.ndarray
    name: str = "shaper"

    def __post_init__(self) -> None:
        A = np.atleast_1d(np.asarray(self.amplitudes, dtype=float)).copy()
        t = np.atleast_1d(np.asarray(self.times, dtype=float)).copy()
        if A.ndim != 1 or A.shape != t.shape or A.size == 0:
            raise ValueError(f"amplitudes {A.shape} and times {t.shape} must be equal-length 1-D arrays")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(t))):
            raise ValueError("shaper amplitudes and times must be finite")
        if t[0] != 0.0 or np.any(np.diff(t) < 0):
            raise ValueError("shaper times must start at 0 and be non-decreasing")
        if abs(A.sum() - 1.0) > 1e-12:
            raise ValueError(f"shaper amplitudes must sum to 1 (rest-to-rest), got {A.sum()!r}")
        A.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "amplitudes", A)
        object.__setattr__(self, "times", t)

    @property
    def duration(self) -> float:
        """Time of the last impulse (the delay the shaper adds)."""
        return float(self.times[-1])

    def transfer(self, omega, zeta: float = 0.0) -> np.ndarray:
        """|sum_i A_i exp((zeta*omega - i*omega_d) t_i)| normalised residual factor at (omega, zeta)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        wd = w * np.sqrt(1.0 - zeta**2)
        e = np.exp(zeta * w[:, None] * self.times[None, :])
        C = (self.amplitudes * e * np.cos(wd[:, None] * self.times)).sum(axis=1)
        S = (self.amplitudes * e * np.sin(wd[:, None] * self.times)).sum(axis=1)
        V = np.hypot(C, S) * np.exp(-zeta * w * self.duration)
        return V if np.ndim(omega) else float(V[0])


def _KTd(omega: float, zeta: float) -> tuple[float, float]:
    omega = float(omega)
    zeta = float(zeta)
    if not (np.isfinite(omega) and omega > 0):
        raise ValueError(f"omega must be a positive natural frequency (rad/s), got {omega}")
    if not (0.0 <= zeta < 1.0):
        raise ValueError(f"zeta must satisfy 0 <= zeta < 1, got {zeta}")
    r = np.sqrt(1.0 - zeta**2)
    K = float(np.exp(-zeta * np.pi / r))
    Td = float(2.0 * np.pi / (omega * r))
    return K, Td


def zv_shaper(omega: float, zeta: float = 0.0) -> Shaper:
    """Zero-vibration shaper: A = [1, K]/(1+K) at t = [0, T_d/2]."""
    K, Td = _KTd(omega, zeta)
    return Shaper(np.array([1.0, K]) / (1.0 + K), np.array([0.0, 0.5 * Td]), name="ZV")


def zvd_shaper(omega: float, zeta: float = 0.0) -> Shaper:
    """Zero-vibration-derivative shaper: A = [1, 2K, K^2]/(1+K)^2 at t = [0, T_d/2, T_d]."""
    K, Td = _KTd(omega, zeta)
    return Shaper(np.array([1.0, 2.0 * K, K * K]) / (1.0 + K) ** 2, np.array([0.0, 0.5 * Td, Td]), name="ZVD")


def _taylor_shift(a_desc: np.ndarray, delta: float) -> np.ndarray:
    """Coefficients (highest power first, shape (k, n)) of p(v + delta) given p(u) (same layout)."""
    k = a_desc.shape[0]
    a = a_desc[::-1]  # ascending
    b = np.zeros_like(a)
    for r in range(k):
        for q in range(r + 1):
            b[q] += a[r] * (comb(r, q) * delta ** (r - q))
    return b[::-1]


def _merge_breaks(pts: np.ndarray, tol: float) -> np.ndarray:
    pts = np.sort(pts)
    out = [pts[0]]
    for p in pts[1:]:
        if p - out[-1] > tol:
            out.append(p)
    return np.asarray(out)


def shape_trajectory(base: JointTrajectory, shaper: Shaper, name: str | None = None) -> JointTrajectory:
    """theta(t) = sum_i A_i theta_base(t - t_i), exact PPoly on [base.t0, base.tf + shaper.duration]."""
    xb = base.breakpoints
    cb = base.coefficients
    k, _, n = cb.shape
    start = base(base.t0)
    end = base(base.tf)
    t_start = base.t0
    t_end = base.tf + shaper.duration
    span = t_end - t_start
    tol = 1e-12 * span
    pts = np.concatenate([xb + ti for ti in shaper.times])
    X = _merge_breaks(pts, tol)
    X[0] = t_start
    X[-1] = t_end
    if X.size < 2:
        raise ValueError("degenerate shaped trajectory (zero length)")
    C = np.zeros((k, X.size - 1, n))
    for l in range(X.size - 1):
        mid = 0.5 * (X[l] + X[l + 1])
        for A, ti in zip(shaper.amplitudes, shaper.times):
            tau = mid - ti
            if tau <= xb[0]:
                C[-1, l, :] += A * start
            elif tau >= xb[-1]:
                C[-1, l, :] += A * end
            else:
                j = int(np.searchsorted(xb, tau, side="right") - 1)
                delta = X[l] - ti - xb[j]
                C[:, l, :] += A * _taylor_shift(cb[:, j, :], delta)
    return JointTrajectory(PPoly(C, X), name=name or f"{shaper.name}*{base.name}")


def shaped(base_factory: Callable[..., JointTrajectory], shaper: Shaper, theta0, thetaf, tf: float,
           t0: float = 0.0, name: str | None = None) -> JointTrajectory:
    """Shaped rest-to-rest command finishing at tf: base_factory(theta0, thetaf, tf - duration, t0)
    convolved with the shaper's impulses.  Raises ValueError if duration >= tf - t0."""
    t0 = float(t0)
    tf = float(tf)
    if not tf > t0:
        raise ValueError(f"need t0 < tf, got t0={t0}, tf={tf}")
    if shaper.duration >= tf - t0:
        raise ValueError(
            f"{shaper.name} shaper duration {shaper.duration:.6g} s leaves no time for the base motion "
            f"in tf - t0 = {tf - t0:.6g} s; lengthen tf or use a higher-frequency shaper")
    base = base_factory(theta0, thetaf, tf - shaper.duration, t0)
    out = shape_trajectory(base, shaper, name=name)
    if abs(out.tf - tf) > 1e-9 * max(1.0, abs(tf)):
        raise ValueError(f"base_factory returned a trajectory ending at {base.tf}, expected {tf - shaper.duration}")
    # pin the final breakpoint to exactly tf (floating-point of (tf - d) + d)
    x = out.breakpoints.copy()
    x[-1] = tf
    return JointTrajectory(PPoly(out.coefficients, x), name=out.name)


def shaped_quintic(theta0, thetaf, tf: float, shaper: Shaper, t0: float = 0.0) -> JointTrajectory:
    """Quintic over [t0, tf - shaper.duration] convolved with ``shaper``: ends at rest at exactly tf."""
    return shaped(quintic, shaper, theta0, thetaf, tf, t0=t0, name=f"{shaper.name}-shaped quintic")
