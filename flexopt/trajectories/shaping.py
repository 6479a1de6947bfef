"""Input shapers (Singer–Seering ZV / ZVD, Singhose's EI) for the baseline comparison, and their sensitivity.

A shaped command is the convolution of a base joint trajectory with an
impulse sequence, theta(t) = sum_i A_i theta_base(t - t_i).  To finish within
the same fixed time t_f (rest-to-rest in [t0, tf], Eq. (7)), the base motion
is shortened by the shaper duration.  The result is represented exactly as a
PPoly with breakpoints at t0 + t_i and at base-end + t_i.

Shapers (:data:`SHAPERS`, one registration each):

* ``zv``: zero vibration at the design mode;
* ``zvd``: zero vibration and zero derivative (flat at the design frequency);
* ``ei``: extra-insensitive (Singhose, Seering & Singer, 1994): the vibration
  at the design frequency is limited to ``v_tol`` (default 5 %) instead of
  zero, which places two zeros either side of it and widens the band of
  tolerated frequency errors; same duration as ZVD (one damped period).

Sensitivity on one linear mode (the input-shaping literature's curves):
:meth:`Shaper.residual_vibration` is the Singer–Seering percentage residual
vibration V(omega / omega_design, zeta) (a fraction, 0.05 = 5 %), and
:func:`insensitivity_band` / :func:`insensitivity_width` the continuous
band of frequency ratios around 1 where V <= a tolerance.  Undamped 5 %
widths: ZV 0.064 (+-3.2 %), ZVD 0.287, EI 0.40.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb
from typing import Callable

import numpy as np
from scipy.interpolate import PPoly
from scipy.optimize import fsolve

from ..numerics.bands import Band, tolerance_band

from .base import JointTrajectory
from .kinds import SHAPER_KINDS
from .polynomial import quintic

__all__ = ["Shaper", "SHAPERS", "zv_shaper", "zvd_shaper", "ei_shaper", "design_shaper", "insensitivity_band",
           "insensitivity_width", "shape_trajectory", "shaped", "shaped_quintic"]


@dataclass(frozen=True)
class Shaper:
    """Impulse sequence: amplitudes A_i (sum 1) at times t_i (0 = t_0 <= t_1 <= ...).

    ``omega`` and ``zeta`` record the mode the shaper was designed for (rad/s,
    damping ratio; ``omega`` None for a hand-made sequence); they define the
    frequency ratio of :meth:`residual_vibration`.
    """

    amplitudes: np.ndarray
    times: np.ndarray
    name: str = "shaper"
    omega: float | None = None
    zeta: float = 0.0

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
        if self.omega is not None:
            _KTd(self.omega, self.zeta)  # validates the design mode
            object.__setattr__(self, "omega", float(self.omega))
        object.__setattr__(self, "zeta", float(self.zeta))
        A.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "amplitudes", A)
        object.__setattr__(self, "times", t)

    @property
    def duration(self) -> float:
        """Time of the last impulse (the delay the shaper adds)."""
        return float(self.times[-1])

    def transfer(self, omega, zeta: float = 0.0) -> np.ndarray | float:
        """|sum_i A_i exp((zeta*omega - i*omega_d) t_i)| normalised residual factor at (omega, zeta)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        wd = w * np.sqrt(1.0 - zeta**2)
        e = np.exp(zeta * w[:, None] * self.times[None, :])
        C = (self.amplitudes * e * np.cos(wd[:, None] * self.times)).sum(axis=1)
        S = (self.amplitudes * e * np.sin(wd[:, None] * self.times)).sum(axis=1)
        V = np.hypot(C, S) * np.exp(-zeta * w * self.duration)
        return V if np.ndim(omega) else float(V[0])

    def residual_vibration(self, ratio, zeta: float | None = None):
        """Singer–Seering percentage residual vibration V(omega / omega_design, zeta), as a fraction.

        ``V = exp(-zeta w t_n) sqrt(C^2 + S^2)``, ``C, S = sum_i A_i exp(zeta w t_i)
        (cos, sin)(w_d t_i)`` at the mode w = ratio * omega_design,
        w_d = w sqrt(1 - zeta^2): the residual vibration amplitude of the shaped
        command relative to that of one unit impulse (1 = unshaped, 0.05 = 5 %).
        ``zeta`` is the mode's damping (default: the design value).
        """
        if self.omega is None:
            raise ValueError(f"{self.name} shaper has no design frequency: residual_vibration needs Shaper.omega")
        z = self.zeta if zeta is None else float(zeta)
        if not (0.0 <= z < 1.0):
            raise ValueError(f"zeta must satisfy 0 <= zeta < 1, got {z}")
        r = np.asarray(ratio, dtype=float)
        if np.any(~np.isfinite(r)) or np.any(r < 0):
            raise ValueError("frequency ratios must be finite and >= 0")
        return self.transfer(r * self.omega, z)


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
    return Shaper(np.array([1.0, K]) / (1.0 + K), np.array([0.0, 0.5 * Td]), name="ZV", omega=omega, zeta=zeta)


def zvd_shaper(omega: float, zeta: float = 0.0) -> Shaper:
    """Zero-vibration-derivative shaper: A = [1, 2K, K^2]/(1+K)^2 at t = [0, T_d/2, T_d]."""
    K, Td = _KTd(omega, zeta)
    return Shaper(np.array([1.0, 2.0 * K, K * K]) / (1.0 + K) ** 2, np.array([0.0, 0.5 * Td, Td]), name="ZVD",
                  omega=omega, zeta=zeta)


def _ei_conditions(x: np.ndarray, zeta: float, v_tol: float) -> np.ndarray:
    """EI design equations in (A1, A3, tau2, tau3, r_a, r_b), times in damped periods, frequencies / omega.

    V(1) = v_tol, dV/dr(1) = 0 (the design frequency is the hump between the
    zeros), Z(r_a) = Z(r_b) = 0 (real and imaginary parts), with
    Z(r) = sum_i A_i exp(2 pi r tau_i (zeta' + i)), zeta' = zeta / sqrt(1 - zeta^2),
    V(r) = |Z(r)| exp(-2 pi r tau3 zeta').
    """
    a1, a3, tau2, tau3, ra, rb = x
    A = np.array([a1, 1.0 - a1 - a3, a3])
    tau = np.array([0.0, tau2, tau3])
    c = zeta / np.sqrt(1.0 - zeta * zeta)
    lam = 2.0 * np.pi * tau * (c + 1j)

    def Z(r):
        return np.sum(A * np.exp(r * lam))

    z1 = Z(1.0)
    dz1 = np.sum(A * lam * np.exp(lam))
    k = 2.0 * np.pi * tau3 * c
    mag = abs(z1)
    V1 = mag * np.exp(-k)
    dV1 = np.exp(-k) * ((z1.conjugate() * dz1).real / mag - k * mag)
    za, zb = Z(ra), Z(rb)
    return np.array([V1 - v_tol, dV1, za.real, za.imag, zb.real, zb.imag])


def ei_shaper(omega: float, zeta: float = 0.0, v_tol: float = 0.05) -> Shaper:
    """Extra-insensitive shaper (Singhose, Seering & Singer 1994): V = v_tol at the design mode, 0 either side.

    Three impulses over one damped period T_d.  Undamped (exact):
    A = [(1 + V), 2 (1 - V), (1 + V)] / 4 at t = [0, T_d/2, T_d], V = v_tol, with
    zeros of V at omega (1 -+ arccos((1 - V)/(1 + V)) / pi).  Damped: the same
    four conditions (V = v_tol and dV/domega = 0 at omega, V = 0 at two
    frequencies) solved by :func:`scipy.optimize.fsolve`, continued in zeta
    from the undamped solution.  These are the EI conditions solved exactly;
    Singhose's polynomial curve fits approximate them (they differ by up to
    1.5e-3 in the amplitudes and 1.1e-2 in the times, relative to T_d, at
    zeta = 0.2).  ``v_tol`` in (0, 1): the vibration accepted at the design
    frequency (0.05 = 5 %); v_tol -> 0 tends to ZVD.
    """
    K, Td = _KTd(omega, zeta)
    v = float(v_tol)
    if not (np.isfinite(v) and 0.0 < v < 1.0):
        raise ValueError(f"v_tol must be in (0, 1) (a fraction: 0.05 = 5 %), got {v_tol!r}")
    a = 0.25 * (1.0 + v)
    if zeta == 0.0:
        return Shaper(np.array([a, 0.5 * (1.0 - v), a]), np.array([0.0, 0.5 * Td, Td]), name="EI",
                      omega=omega, zeta=zeta)
    d = np.arccos((1.0 - v) / (1.0 + v)) / np.pi
    x = np.array([a, a, 0.5, 1.0, 1.0 - d, 1.0 + d])
    steps = int(np.ceil(zeta / 0.05))
    for k in range(1, steps + 1):  # continuation in zeta from the undamped solution
        x, _, ier, msg = fsolve(_ei_conditions, x, args=(zeta * k / steps, v), xtol=1e-13, full_output=True)
    res = _ei_conditions(x, float(zeta), v)
    A = np.array([x[0], 1.0 - x[0] - x[1], x[1]])
    tau = np.array([0.0, x[2], x[3]])
    if ier != 1 or np.max(np.abs(res)) > 1e-10 or np.any(A <= 0) or not (0.0 < tau[1] < tau[2]):
        raise ValueError(f"no EI shaper for zeta = {zeta!r}, v_tol = {v!r}: {msg}")
    return Shaper(A, tau * Td, name="EI", omega=omega, zeta=zeta)


#: the shaper kinds: name -> factory ``(omega, zeta=0.0, **options) -> Shaper`` (options: EI's ``v_tol``), in the
#: order of :data:`~flexopt.trajectories.kinds.SHAPER_KINDS`
SHAPERS: dict[str, Callable[..., Shaper]] = dict(zip(SHAPER_KINDS, (zv_shaper, zvd_shaper, ei_shaper), strict=True))
_SHAPER_OPTIONS = {"zv": (), "zvd": (), "ei": ("v_tol",)}


def design_shaper(kind: str, omega: float, zeta: float = 0.0, **options) -> Shaper:
    """The ``kind`` shaper (:data:`SHAPERS`) for the mode (omega, zeta), with its options (EI: ``v_tol``)."""
    key = str(kind).lower()
    if key not in SHAPERS:
        raise ValueError(f"shaper kind must be one of {sorted(SHAPERS)}, got {kind!r}")
    bad = sorted(set(options) - set(_SHAPER_OPTIONS[key]))
    if bad:
        allowed = ", ".join(_SHAPER_OPTIONS[key]) or "none"
        raise ValueError(f"shaper {key!r} has no option {bad[0]!r} (options: {allowed})")
    return SHAPERS[key](omega, zeta, **options)


def _scan(start: float, step: float, limit: float):
    """start + k step (k = 1, 2, ...) up to ``limit`` (included), in the direction of ``limit``."""
    direction = 1.0 if limit >= start else -1.0
    k = 1
    while True:
        x = start + direction * k * step
        if direction * (x - limit) >= 0:
            yield limit
            return
        yield x
        k += 1


def insensitivity_band(shaper: Shaper, tol: float = 0.05, zeta: float | None = None,
                       ratio_max: float = 3.0, step: float = 1e-3) -> tuple[float, float]:
    """The continuous band (low, high) of frequency ratios around 1 where V(ratio, zeta) <= tol.

    :func:`flexopt.numerics.bands.tolerance_band` (the one definition of a
    band, shared with the simulated sensitivity curves of
    :mod:`flexopt.simulation.robustness`) of V (:meth:`Shaper.residual_vibration`;
    ``zeta`` the mode's damping, default the design value), scanned outward
    from ratio 1 in ``step`` and refined at each edge by brentq.  ``V <= tol``
    is read to a relative 1e-9, so that a shaper designed to V = tol at ratio 1
    (EI at its own v_tol) keeps its band.  (nan, nan) when V(1) > tol; the
    upper edge is capped at ``ratio_max``.
    """
    tol = float(tol)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive fraction (0.05 = 5 %), got {tol!r}")
    band = tolerance_band(lambda r: shaper.residual_vibration(r, zeta), tol, 1.0, _scan(1.0, step, 0.0),
                          _scan(1.0, step, float(ratio_max)))
    return band.as_tuple()


def insensitivity_width(shaper: Shaper, tol: float = 0.05, zeta: float | None = None, **kw) -> float:
    """Width of :func:`insensitivity_band` (:attr:`flexopt.numerics.bands.Band.width`), in units of the design
    frequency (0 when V(1) > tol)."""
    lo, hi = insensitivity_band(shaper, tol, zeta, **kw)
    return Band(lo, hi).width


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
