"""Polynomial joint trajectories: the Sec. 3.2 quintic and the Eq. (15) family.

Normalised time ``s = (t - t0) / T`` with ``T = tf - t0`` (the paper takes
``t0 = 0`` so ``s = t / t_f``).  All polynomial coefficients here are in
powers of ``s`` and in radians; time derivatives carry the chain-rule factors
``1/T`` and ``1/T**2``.

Eq. (15) and its coefficient count
----------------------------------
Eq. (15) writes, per joint k,

    theta_k(s) = sum_{i=0..6} a_i s^i + sum_{j=1..m} b_j s^(j+6),

and says the a_i follow from the boundary conditions Eq. (6) and (8) --
position, velocity and acceleration at both ends, i.e. **six** conditions --
but there are **seven** a_i.  One more coefficient is left than the
conditions fix.  Resolution used here (default): **a_6 = 0**, so that
``B = 0`` gives back exactly the paper's quintic, and a_0..a_5 are fixed by
the six conditions (a_0 = theta0, a_1 = a_2 = 0, a_3..a_5 from the s = 1
conditions).  With ``free_a6=True`` a_6 is instead treated as one more free
coefficient, *prepended* to B ("b_0"): each joint's free vector becomes
``(a_6, b_1, ..., b_m)``.

Linear (null-space) form
------------------------
Every admissible trajectory is

    theta_k(s) = theta0_k + D_k (10 s^3 - 15 s^4 + 6 s^5) + sum_j B[k, j] psi_j(s),

with ``D_k = thetaf_k - theta0_k`` and ``psi_j(s) = s^p - q_p(s)`` (p = j + 6,
or p = 6 for the free a_6), where the quintic correction
``q_p(s) = alpha s^3 + beta s^4 + gamma s^5`` matches s^p in value, first and
second derivative at s = 1:

    alpha = (p-4)(p-5)/2,   beta = -(p-3)(p-5),   gamma = (p-3)(p-4)/2.

psi_j and psi_j', psi_j'' vanish at s = 0 (p >= 3, q_p has no terms below
s^3) and at s = 1 by construction; indeed psi_j(s) = s^3 (1-s)^3 R_j(s).
The map B -> coefficients is affine and exact (integer corrections).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PPoly

from .base import JointTrajectory

__all__ = [
    "quintic",
    "quintic_coefficients",
    "quintic_correction",
    "PolynomialFamily",
    "optimal_polynomial",
]


def _as_vec(v, name: str) -> np.ndarray:
    a = np.atleast_1d(np.asarray(v, dtype=float))
    if a.ndim != 1:
        raise ValueError(f"{name} must be a scalar or a 1-D array of joint angles, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def _check_times(t0: float, tf: float) -> float:
    t0 = float(t0)
    tf = float(tf)
    if not (np.isfinite(t0) and np.isfinite(tf)) or tf <= t0:
        raise ValueError(f"need finite t0 < tf, got t0={t0}, tf={tf}")
    return tf - t0


def quintic_correction(p: int) -> tuple[int, int, int]:
    """(alpha, beta, gamma) such that s^p - (alpha s^3 + beta s^4 + gamma s^5) has zero value,
    first and second derivative at s = 1 (and, for p >= 3, at s = 0)."""
    p = int(p)
    return ((p - 4) * (p - 5) // 2, -(p - 3) * (p - 5), (p - 3) * (p - 4) // 2)


def quintic_coefficients(theta0, thetaf, degree: int = 5) -> np.ndarray:
    """Sec. 3.2 quintic in powers of s: (n, degree+1) array, theta0 + D (10 s^3 - 15 s^4 + 6 s^5)."""
    th0 = _as_vec(theta0, "theta0")
    thf = _as_vec(thetaf, "thetaf")
    if th0.shape != thf.shape:
        raise ValueError(f"theta0 {th0.shape} and thetaf {thf.shape} must have the same shape")
    if degree < 5:
        raise ValueError("degree must be >= 5")
    D = thf - th0
    c = np.zeros((th0.size, degree + 1))
    c[:, 0] = th0
    c[:, 3] = 10.0 * D
    c[:, 4] = -15.0 * D
    c[:, 5] = 6.0 * D
    return c


def _ppoly_from_s_coeffs(coef_s: np.ndarray, t0: float, tf: float, name: str) -> JointTrajectory:
    """One-interval PPoly on [t0, tf] from (n, K) ascending coefficients in s = (t-t0)/T."""
    T = tf - t0
    n, K = coef_s.shape
    scale = T ** (-np.arange(K, dtype=float))  # coefficient of (t - t0)^p is c_p / T^p
    local = coef_s * scale[None, :]
    c = np.ascontiguousarray(local.T[::-1, None, :])  # (K, 1, n), highest power first
    return JointTrajectory(PPoly(c, np.array([t0, tf], dtype=float)), name=name)


def quintic(theta0, thetaf, tf: float, t0: float = 0.0) -> JointTrajectory:
    """Sec. 3.2: theta = theta0 + (thetaf - theta0)(10 s^3 - 15 s^4 + 6 s^5), s = (t - t0)/(tf - t0)."""
    _check_times(t0, tf)
    return _ppoly_from_s_coeffs(quintic_coefficients(theta0, thetaf), float(t0), float(tf), "quintic")


def _mono_derivs(coeffs, s):
    """Value, d/ds, d2/ds2 of sum_p coeffs[p] s^p using only +, *, ** (int powers); zeros skipped."""
    v = 0.0
    d1 = 0.0
    d2 = 0.0
    for p, cp in enumerate(coeffs):
        if cp == 0:
            continue
        cp = float(cp)
        v = v + cp * (s ** p if p > 0 else 1.0)
        if p >= 1:
            d1 = d1 + (cp * p) * (s ** (p - 1) if p > 1 else 1.0)
        if p >= 2:
            d2 = d2 + (cp * p * (p - 1)) * (s ** (p - 2) if p > 2 else 1.0)
    return v, d1, d2


@dataclass(frozen=True)
class PolynomialFamily:
    """Eq. (15): theta_k(s) = sum_{i<=6} a_i s^i + sum_{j=1..m} b_j s^(j+6), BCs Eq. (6), (8).

    Resolution of the 7-coefficient / 6-condition count: a_6 = 0 by default
    (B = 0 is exactly the Sec. 3.2 quintic); ``free_a6=True`` prepends a_6 to
    each joint's free vector, ``(a_6, b_1..b_m)``.  B has shape
    ``(n, n_basis)`` with ``n_basis = m (+1 if free_a6)``, or is given flat
    row-major of length ``n_free = n * n_basis``.  Coefficients are in powers
    of ``s = (t - t0)/(tf - t0)``, radians.
    """

    theta0: np.ndarray
    thetaf: np.ndarray
    tf: float
    m: int
    t0: float = 0.0
    free_a6: bool = False
    _null: np.ndarray = field(init=False, repr=False, compare=False)
    _base: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        th0 = _as_vec(self.theta0, "theta0")
        thf = _as_vec(self.thetaf, "thetaf")
        if th0.shape != thf.shape:
            raise ValueError(f"theta0 {th0.shape} and thetaf {thf.shape} must have the same shape")
        if int(self.m) != self.m or self.m < 0:
            raise ValueError(f"m must be a non-negative integer, got {self.m}")
        m = int(self.m)
        _check_times(self.t0, self.tf)
        object.__setattr__(self, "theta0", th0)
        object.__setattr__(self, "thetaf", thf)
        object.__setattr__(self, "m", m)
        object.__setattr__(self, "tf", float(self.tf))
        object.__setattr__(self, "t0", float(self.t0))
        powers = self.free_powers
        null = np.zeros((len(powers), 7 + m))
        for r, p in enumerate(powers):
            a, b, g = quintic_correction(p)
            null[r, 3] -= a
            null[r, 4] -= b
            null[r, 5] -= g
            null[r, p] += 1.0
        null.setflags(write=False)
        base = quintic_coefficients(th0, thf, degree=6 + m)
        base.setflags(write=False)
        object.__setattr__(self, "_null", null)
        object.__setattr__(self, "_base", base)

    # ------------------------------------------------------------------ sizes
    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.theta0.size)

    @property
    def T(self) -> float:
        """Motion duration t_f - t_0 (s)."""
        return self.tf - self.t0

    @property
    def free_powers(self) -> tuple[int, ...]:
        """Powers of s carried by the free coefficients: (6,)? + (7, ..., 6+m)."""
        return ((6,) if self.free_a6 else ()) + tuple(range(7, 7 + self.m))

    @property
    def n_basis(self) -> int:
        """Free coefficients per joint: m, or m + 1 with free_a6."""
        return self.m + (1 if self.free_a6 else 0)

    @property
    def n_free(self) -> int:
        """Total number of free coefficients, n * n_basis (= n*m by default)."""
        return self.n * self.n_basis

    @property
    def n_coefficients(self) -> int:
        """Power coefficients per joint: a_0..a_6, b_1..b_m -> 7 + m."""
        return 7 + self.m

    # ------------------------------------------------------------------ linear structure
    def null_basis(self) -> np.ndarray:
        """(n_basis, 7+m) power coefficients (s^0..s^(6+m)) of psi_j = s^p - q_p(s).

        psi_j, psi_j', psi_j'' vanish at s = 0 and s = 1; rows follow ``free_powers``.
        """
        return self._null.copy()

    @property
    def basis_matrix(self) -> np.ndarray:
        """Same as :meth:`null_basis`: coefficients(B) = base_coefficients() + B @ basis_matrix."""
        return self._null.copy()

    def base_coefficients(self) -> np.ndarray:
        """(n, 7+m) power coefficients of the quintic part (B = 0)."""
        return self._base.copy()

    @staticmethod
    def boundary_matrix(n_coefficients: int) -> np.ndarray:
        """(6, K) rows: value, d/ds, d2/ds2 at s = 0, then at s = 1, of sum_p c_p s^p (Eq. (6), (8))."""
        K = int(n_coefficients)
        p = np.arange(K, dtype=float)
        A = np.zeros((6, K))
        A[0, 0] = 1.0
        if K > 1:
            A[1, 1] = 1.0
        if K > 2:
            A[2, 2] = 2.0
        A[3] = 1.0
        A[4] = p
        A[5] = p * (p - 1.0)
        return A

    def boundary_values(self) -> np.ndarray:
        """(n, 6) right-hand side matching :meth:`boundary_matrix`: (theta0, 0, 0, thetaf, 0, 0)."""
        rhs = np.zeros((self.n, 6))
        rhs[:, 0] = self.theta0
        rhs[:, 3] = self.thetaf
        return rhs

    def _B(self, B) -> np.ndarray:
        Bv = np.asarray(B, dtype=float)
        nb = self.n_basis
        if Bv.ndim == 0 and self.n_free == 1:
            Bv = Bv.reshape(1, 1)
        if Bv.ndim == 1:
            if Bv.size != self.n_free:
                raise ValueError(f"flat B must have n*n_basis = {self.n_free} entries, got {Bv.size}")
            Bv = Bv.reshape(self.n, nb)
        if Bv.shape != (self.n, nb):
            raise ValueError(f"B must have shape ({self.n}, {nb}) or ({self.n_free},), got {Bv.shape}")
        if not np.all(np.isfinite(Bv)):
            raise ValueError("B must be finite")
        return Bv

    def coefficients(self, B=None) -> np.ndarray:
        """(n, 7+m) power coefficients a_0..a_6, b_1..b_m of Eq. (15) for the free vector B."""
        if B is None:
            return self.base_coefficients()
        return self._base + self._B(B) @ self._null

    def solve_coefficients(self, B=None) -> np.ndarray:
        """Same as :meth:`coefficients` but by solving the 6x6 BC system for a_0..a_5 directly.

        Independent cross-check of the closed form (a_6 and b_j given).
        """
        K = 7 + self.m
        full = np.zeros((self.n, K))
        if B is not None:
            Bv = self._B(B)
            for r, p in enumerate(self.free_powers):
                full[:, p] = Bv[:, r]
        A = self.boundary_matrix(K)
        rhs = self.boundary_values() - full @ A.T
        full[:, :6] = np.linalg.solve(A[:, :6], rhs.T).T
        return full

    def trajectory(self, B=None, name: str | None = None) -> JointTrajectory:
        """Eq. (15) trajectory on [t0, tf] as a one-interval PPoly (degree 6 + m)."""
        coef = self.coefficients(B)
        return _ppoly_from_s_coeffs(coef, self.t0, self.tf, name or f"eq15(m={self.m})")

    def s_of(self, t):
        """Normalised time s = (t - t0)/(tf - t0)."""
        return (t - self.t0) * (1.0 / self.T)

    def theta_expr(self, s, B):
        """theta, dtheta/dt, d2theta/dt2 per joint as lists of n expressions in s and B.

        Uses only ``+``, ``*`` and integer ``**``, so ``s`` and the entries of ``B``
        may be floats, numpy arrays or Pyomo variables/expressions.  ``B`` is
        indexed ``B[k, j]`` (numpy arrays, Pyomo 2-index vars, dicts) or
        ``B[k][j]`` (nested lists/tuples), k = 0..n-1, j = 0..n_basis-1 in the
        order of ``free_powers``.  A flat numpy vector of length ``n_free`` is
        reshaped row-major.
        """
        if isinstance(B, np.ndarray) and B.ndim == 1:
            B = B.reshape(self.n, self.n_basis)
        nested = isinstance(B, (list, tuple))

        def get(k, j):
            return B[k][j] if nested else B[k, j]

        quint = [0.0, 0.0, 0.0, 10.0, -15.0, 6.0]
        q_v, q_d1, q_d2 = _mono_derivs(quint, s)
        psi = [_mono_derivs(self._null[r], s) for r in range(self.n_basis)]
        invT = 1.0 / self.T
        invT2 = invT * invT
        th, dth, ddth = [], [], []
        for k in range(self.n):
            D = float(self.thetaf[k] - self.theta0[k])
            v = float(self.theta0[k]) + D * q_v
            d1 = D * q_d1
            d2 = D * q_d2
            for r in range(self.n_basis):
                b = get(k, r)
                pv, p1, p2 = psi[r]
                v = v + b * pv
                d1 = d1 + b * p1
                d2 = d2 + b * p2
            th.append(v)
            dth.append(invT * d1)
            ddth.append(invT2 * d2)
        return th, dth, ddth


def optimal_polynomial(theta0, thetaf, tf: float, B, t0: float = 0.0, free_a6: bool = False) -> JointTrajectory:
    """Eq. (15) trajectory for a given B ((n, n_basis) or flat row-major; m inferred)."""
    th0 = _as_vec(theta0, "theta0")
    n = th0.size
    Bv = np.asarray(B, dtype=float)
    if Bv.ndim == 2:
        if Bv.shape[0] != n:
            raise ValueError(f"B has {Bv.shape[0]} rows but there are {n} joints")
        nb = Bv.shape[1]
    elif Bv.ndim == 1:
        if Bv.size % n:
            raise ValueError(f"flat B of length {Bv.size} is not a multiple of n = {n}")
        nb = Bv.size // n
    else:
        raise ValueError(f"B must be 1-D or 2-D, got shape {Bv.shape}")
    m = nb - (1 if free_a6 else 0)
    if m < 0:
        raise ValueError("with free_a6=True, B needs at least one column (a_6)")
    fam = PolynomialFamily(th0, thetaf, tf, m, t0=t0, free_a6=free_a6)
    return fam.trajectory(Bv, name=f"optimal_polynomial(m={m})")
