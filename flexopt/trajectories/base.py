"""Joint trajectories on scipy piecewise polynomials (paper Eq. (6), (8), (9)).

A :class:`JointTrajectory` wraps a :class:`scipy.interpolate.PPoly` whose
coefficient array has shape ``(k, n_intervals, n_joints)`` (highest power
first, each interval in its *local* variable ``t - x[i]``, exactly scipy's
storage).  Outside ``[t0, tf]`` the trajectory is at rest: held at its end
values with zero derivatives (Eq. (7): rest before ``t0`` and after ``tf``).

:func:`eval_ppoly` is the numba twin of :meth:`JointTrajectory.evaluate` for
compiled integrators (backward recursion, Eq. (11)-(12)); feed it
``traj.breakpoints`` and ``traj.coefficients``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PPoly

from ..numerics.jitcache import njit

__all__ = ["TrajectorySample", "JointTrajectory", "eval_ppoly"]


@dataclass(frozen=True)
class TrajectorySample:
    """Eq. (9): joint positions and their first two time derivatives.

    Each array has shape ``(n,)`` for a scalar time, ``(len(t), n)`` for an
    array of times.
    """

    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray


@dataclass(frozen=True)
class JointTrajectory:
    """Eq. (9): desired joint trajectory Theta_d(t) as a scipy PPoly, at rest outside [t0, tf]."""

    ppoly: PPoly
    name: str = "trajectory"
    _x: np.ndarray = field(init=False, repr=False, compare=False)
    _c: np.ndarray = field(init=False, repr=False, compare=False)
    _d1: PPoly = field(init=False, repr=False, compare=False)
    _d2: PPoly = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        pp = self.ppoly
        if not isinstance(pp, PPoly):
            raise TypeError(f"ppoly must be a scipy.interpolate.PPoly, got {type(pp).__name__}")
        c = np.asarray(pp.c)
        if c.ndim == 2:  # single joint given without the trailing axis
            c = c[:, :, None]
        if c.ndim != 3:
            raise ValueError(f"ppoly.c must have shape (k, n_intervals, n_joints), got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("ppoly coefficients must be finite")
        x = np.ascontiguousarray(pp.x, dtype=np.float64)
        c = np.ascontiguousarray(c, dtype=np.float64)
        if x.shape[0] < 2 or not np.all(np.diff(x) > 0):
            raise ValueError("ppoly breakpoints must be strictly increasing (at least one interval)")
        pp = PPoly(c, x, extrapolate=True)
        object.__setattr__(self, "ppoly", pp)
        object.__setattr__(self, "_x", x)
        object.__setattr__(self, "_c", c)
        object.__setattr__(self, "_d1", pp.derivative(1))
        object.__setattr__(self, "_d2", pp.derivative(2))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_coefficients(cls, x, c, name: str = "trajectory") -> "JointTrajectory":
        """Build from breakpoints ``x`` (n_int+1,) and ``c`` (k, n_int, n), scipy layout."""
        return cls(PPoly(np.asarray(c, dtype=float), np.asarray(x, dtype=float)), name=name)

    # ------------------------------------------------------------------ properties
    @property
    def t0(self) -> float:
        """Start of the motion (s)."""
        return float(self._x[0])

    @property
    def tf(self) -> float:
        """End of the motion (s)."""
        return float(self._x[-1])

    @property
    def duration(self) -> float:
        """t_f - t_0 (s)."""
        return self.tf - self.t0

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self._c.shape[2])

    @property
    def degree(self) -> int:
        """Polynomial degree of the pieces."""
        return int(self._c.shape[0]) - 1

    @property
    def n_intervals(self) -> int:
        """Number of polynomial pieces."""
        return int(self._c.shape[1])

    @property
    def breakpoints(self) -> np.ndarray:
        """Contiguous float64 breakpoints ``x`` of shape (n_int+1,) (for numba code)."""
        return self._x

    @property
    def coefficients(self) -> np.ndarray:
        """Contiguous float64 ``c`` of shape (k, n_int, n): highest power first, local variable t - x[i]."""
        return self._c

    # ------------------------------------------------------------------ evaluation
    def _eval(self, t, pps):
        t_arr = np.asarray(t, dtype=float)
        scalar = t_arr.ndim == 0
        tt = np.atleast_1d(t_arr).ravel()
        tc = np.clip(tt, self._x[0], self._x[-1])
        outside = (tt < self._x[0]) | (tt > self._x[-1])
        res = []
        for order, pp in enumerate(pps):
            v = np.asarray(pp(tc), dtype=float).reshape(tt.shape[0], self.n)
            if order > 0:
                v[outside] = 0.0
            res.append(v[0].copy() if scalar else v)
        return res

    def evaluate(self, t) -> TrajectorySample:
        """Theta_d, Theta_d', Theta_d'' at ``t``; rest (end values, zero derivatives) outside [t0, tf]."""
        th, d1, d2 = self._eval(t, (self.ppoly, self._d1, self._d2))
        return TrajectorySample(theta=th, dtheta=d1, ddtheta=d2)

    def __call__(self, t) -> np.ndarray:
        """Theta_d(t), held at the end values outside [t0, tf]."""
        return self._eval(t, (self.ppoly,))[0]

    def jerk(self, t) -> np.ndarray:
        """Third time derivative Theta_d'''(t) (zero outside [t0, tf])."""
        if self.degree < 3:
            t_arr = np.asarray(t, dtype=float)
            return np.zeros((self.n,) if t_arr.ndim == 0 else (t_arr.size, self.n))
        return self._eval(t, (self.ppoly, self.ppoly.derivative(3)))[1]

    def __repr__(self) -> str:
        return (f"JointTrajectory(name={self.name!r}, n={self.n}, t0={self.t0:g}, tf={self.tf:g}, "
                f"intervals={self.n_intervals}, degree={self.degree})")


@njit
def eval_ppoly(x, c, t, out_theta, out_dtheta, out_ddtheta):
    """Eq. (9) in compiled code: theta, theta', theta'' of a scipy-layout PPoly at scalar ``t``.

    ``x`` (n_int+1,) breakpoints, ``c`` (k, n_int, n) coefficients (highest power
    first, local variable ``t - x[i]``).  Outside ``[x[0], x[-1]]`` the value is
    held at the end value and the derivatives are zero (rest), exactly as
    :meth:`JointTrajectory.evaluate`.  Results are written to the three ``(n,)``
    output arrays.  Binary search on the interval, Horner for all three.
    """
    nint = x.shape[0] - 1
    k = c.shape[0]
    n = c.shape[2]
    inside = True
    if t <= x[0]:
        i = 0
        dt = 0.0
        inside = t == x[0]
    elif t >= x[nint]:
        i = nint - 1
        dt = x[nint] - x[nint - 1]
        inside = t == x[nint]
    else:
        lo = 0
        hi = nint  # invariant: x[lo] <= t < x[hi]
        while hi - lo > 1:
            mid = (lo + hi) >> 1
            if x[mid] <= t:
                lo = mid
            else:
                hi = mid
        i = lo
        dt = t - x[i]
    for j in range(n):
        p = c[0, i, j]
        dp = 0.0
        ddp = 0.0
        for r in range(1, k):
            ddp = ddp * dt + dp
            dp = dp * dt + p
            p = p * dt + c[r, i, j]
        out_theta[j] = p
        if inside:
            out_dtheta[j] = dp
            out_ddtheta[j] = 2.0 * ddp
        else:
            out_dtheta[j] = 0.0
            out_ddtheta[j] = 0.0
