"""Clamped shape functions of one flexible link (assumed-modes basis).

Each link is a uniform Euler–Bernoulli beam ``EI w'''' + rho w_tt = 0`` on
``[0, L]``, clamped to its hub at ``x = 0`` (``w = w' = 0``) and carrying a rigid
tip body (mass ``M_t``, rotary inertia ``J_t`` about the tip) at ``x = L``.
From the variational form (``T = 1/2 ∫rho w_t^2 + 1/2 M_t w_t(L)^2 +
1/2 J_t w_t'(L)^2``, ``V = 1/2 ∫EI w''^2``) the natural boundary conditions are

    EI w''(L)  = -J_t w_tt'(L)        (moment)
    EI w'''(L) =  M_t w_tt(L)         (shear)

With ``w = phi(x) sin(omega t)``, ``beta^4 = rho omega^2 / EI``, ``lambda = beta L``,
``mu = M_t/(rho L)``, ``nu = J_t/(rho L^3)`` and
``phi = A (cosh bx - cos bx) + B (sinh bx - sin bx)``, the 2×2 determinant gives
(up to a factor 2) the characteristic equation

    1 + cos λ cosh λ + μλ (cos λ sinh λ - sin λ cosh λ)
      - νλ³ (sin λ cosh λ + cos λ sinh λ) + μνλ⁴ (1 - cos λ cosh λ) = 0,

which :func:`characteristic` evaluates divided by ``cosh λ`` (no overflow).
For ``μ = ν = 0`` it is ``1 + cosh λ cos λ = 0`` (1.8751, 4.6941, 7.8548, ...).
Roots are bracketed on a fine grid (geometric near 0, where heavy tip loads push
the tip-body modes, then linear with step 2e-3) and polished with ``brentq``.

Numerical stability: for large λ the coefficients satisfy ``A + B = O(e^-λ)``;
the shapes are therefore computed and evaluated in the scaled basis

    u1(y) = e^(y-λ) - e^-λ (cos y + sin y),   u2(y) = e^-y - cos y + sin y,

(``y = βx``), both O(1) on ``[0, λ]`` and both satisfying the clamped conditions,
``phi = P u1 + Q u2``; equivalently ``A = Q + P e^-λ``, ``B = -Q + P e^-λ``
(stored in ``coef``).  Shapes are accurate to machine precision for at least
8 modes.

Normalisation: unit generalized mass *including the tip load*,

    ∫ rho phi_j^2 dx + M_t phi_j(L)^2 + J_t phi_j'(L)^2 = 1,

with the sign fixed so that ``phi_j(L) > 0`` (or ``phi_j'(L) > 0`` if
``phi_j(L) = 0``).  The modes are then orthonormal in the tip-inclusive inner
product, ``mass + M_t tip tip^T + J_t tip_slope tip_slope^T = I``, and
``EI ∫ phi_j'' phi_k'' dx = omega_j^2 δ_jk``.  Note that :attr:`ModeShapes.mass`
is the beam-only part ``∫ rho phi_j phi_k dx``.  The modal integrals use
200-point Gauss–Legendre quadrature (integrands are entire functions).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from ..numerics.roots import brentq

if TYPE_CHECKING:  # pragma: no cover
    from flexopt.model.links import Link

__all__ = ["ModeShapes", "characteristic", "clamped_modes", "modes_for_link", "modal_damping"]

_N_QUAD = 200


@lru_cache(maxsize=None)
def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [-1, 1] (computed once: ``leggauss(200)`` costs ~10 ms)."""
    x, w = np.polynomial.legendre.leggauss(n)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def characteristic(lam, mu: float, nu: float):
    """Dimensionless characteristic function of the clamped–tip-loaded beam, divided by cosh λ.

    ``[1 + cos λ cosh λ + μλ(cos λ sinh λ - sin λ cosh λ) - νλ³(sin λ cosh λ + cos λ sinh λ)
    + μνλ⁴(1 - cos λ cosh λ)] / cosh λ``.  Accepts scalars or arrays ``lam``.
    """
    lam = np.asarray(lam, dtype=float)
    c, s = np.cos(lam), np.sin(lam)
    t = np.tanh(lam)
    sech = 1.0 / np.cosh(np.minimum(lam, 700.0))
    out = (sech + c
           + mu * lam * (c * t - s)
           - nu * lam**3 * (s + c * t)
           + mu * nu * lam**4 * (sech - c))
    return float(out) if out.ndim == 0 else out


def _characteristic_scalar(lam: float, mu: float, nu: float) -> float:
    """:func:`characteristic` at one float ``lam`` (the root polish calls it a few dozen times per root)."""
    c, s = math.cos(lam), math.sin(lam)
    t = math.tanh(lam)
    sech = 1.0 / math.cosh(min(lam, 700.0))
    return (sech + c + mu * lam * (c * t - s) - nu * lam**3 * (s + c * t) + mu * nu * lam**4 * (sech - c))


@lru_cache(maxsize=None)
def _bracket_grid(start: float, upper: float) -> tuple[np.ndarray, ...]:
    """The bracketing grid from ``start`` to ``upper`` (geometric below 1, 2e-3 apart above) and the pieces of
    :func:`characteristic` that do not depend on (mu, nu) on it, built once: (grid, sech + cos, lam, cos tanh -
    sin, lam^3, sin + cos tanh, lam^4, sech - cos).  :func:`_characteristic_on_grid` combines them in
    :func:`characteristic`'s order (the same bits)."""
    if start == 0.0:
        grid = np.geomspace(1e-6, 1.0, 2001)
    else:
        grid = np.arange(start, upper + 1e-12, 2e-3)
        if grid[-1] < upper:
            grid = np.append(grid, upper)
    c, s = np.cos(grid), np.sin(grid)
    t = np.tanh(grid)
    sech = 1.0 / np.cosh(np.minimum(grid, 700.0))
    parts = (grid, sech + c, grid, c * t - s, grid**3, s + c * t, grid**4, sech - c)
    for a in parts:
        a.setflags(write=False)
    return parts


def _characteristic_on_grid(parts: tuple[np.ndarray, ...], mu: float, nu: float) -> np.ndarray:
    """:func:`characteristic` on a :func:`_bracket_grid` grid (its (mu, nu)-free pieces precomputed)."""
    _, sech_c, lam, cts, lam3, sct, lam4, sech_mc = parts
    return sech_c + mu * lam * cts - nu * lam3 * sct + mu * nu * lam4 * sech_mc


def _find_roots(n: int, mu: float, nu: float) -> np.ndarray:
    """First ``n`` positive roots of :func:`characteristic` (grid bracketing + brentq)."""
    f = lambda x: _characteristic_scalar(x, mu, nu)  # noqa: E731
    # f(0+) = 2 > 0.  Heavy tip loads push up to two roots (tip-body modes)
    # towards 0 like (mu or nu)^(-1/4): use a geometric grid there.
    upper = (n + 1.0) * np.pi
    start = 1.0
    parts = _bracket_grid(0.0, 1.0)
    roots: list[float] = []
    while True:
        grid = parts[0]
        vals = _characteristic_on_grid(parts, mu, nu)
        sgn = np.sign(vals)
        for i in np.nonzero(sgn[:-1] * sgn[1:] <= 0)[0]:
            a, b = grid[i], grid[i + 1]
            if vals[i] == 0.0:
                r = a
            elif vals[i + 1] == 0.0:
                continue  # picked up as the left end of the next interval
            else:
                r = brentq(f, a, b, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200)
            if not roots or r > roots[-1] * (1 + 1e-12):
                roots.append(r)
        if len(roots) >= n:
            return np.array(roots[:n])
        parts = _bracket_grid(start, upper)
        start, upper = upper, upper + (n + 1.0) * np.pi


def _scaled_basis(y: np.ndarray, lam: float, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k-th y-derivatives of the O(1) basis u1, u2 (see module docstring)."""
    c, s = np.cos(y), np.sin(y)
    # d^k (cos + sin) and d^k (cos - sin), k mod 4
    cps = [c + s, c - s, -c - s, s - c][k % 4]
    cms = [c - s, -s - c, s - c, s + c][k % 4]
    el = np.exp(-lam)
    u1 = np.exp(y - lam) - el * cps
    u2 = (-1.0) ** k * np.exp(-y) - cms
    return u1, u2


def _null_vector(lam: float, mu: float, nu: float) -> np.ndarray:
    """(P, Q) spanning the null space of the tip boundary conditions at a root."""
    d = [_scaled_basis(np.array(lam), lam, k) for k in range(4)]
    row1 = np.array([d[2][0] - nu * lam**3 * d[1][0], d[2][1] - nu * lam**3 * d[1][1]])
    row2 = np.array([d[3][0] + mu * lam * d[0][0], d[3][1] + mu * lam * d[0][1]])
    r1, r2 = row1 / (np.linalg.norm(row1) or 1.0), row2 / (np.linalg.norm(row2) or 1.0)
    _, _, vt = np.linalg.svd(np.vstack([r1, r2]))
    return vt[-1]


@dataclass(frozen=True, eq=False)
class ModeShapes:
    """Normalised clamped shape functions of one link and their modal integrals.

    See the module docstring for the boundary-value problem and the normalisation.
    """

    length: float
    rho: float
    EI: float
    m_tip: float
    J_tip: float
    lam: np.ndarray        #: dimensionless roots beta_j L, (m,)
    beta: np.ndarray       #: beta_j (1/m), (m,)
    omega: np.ndarray      #: clamped-mass beam natural frequencies (rad/s), (m,)
    coef: np.ndarray       #: (m, 2) normalised A_j, B_j
    tip: np.ndarray        #: phi_j(L), (m,)
    tip_slope: np.ndarray  #: phi_j'(L), (m,)
    int_phi: np.ndarray    #: ∫ rho phi_j dx, (m,)
    int_x_phi: np.ndarray  #: ∫ rho x phi_j dx, (m,)
    mass: np.ndarray       #: ∫ rho phi_j phi_k dx (beam only), (m, m)
    stiffness: np.ndarray  #: EI ∫ phi_j'' phi_k'' dx, (m, m)
    pq: np.ndarray | None = None  #: (m, 2) normalised coefficients in the scaled basis (u1, u2)

    @property
    def n_modes(self) -> int:
        """Number of modes m."""
        return int(self.lam.shape[0])

    def shape(self, x, derivative: int = 0) -> np.ndarray:
        """d^k phi_j / dx^k at the points ``x`` (m), shape ``(len(x), m)``, k = 0..4."""
        if derivative not in (0, 1, 2, 3, 4):
            raise ValueError(f"derivative must be 0..4, got {derivative!r}")
        x = np.atleast_1d(np.asarray(x, dtype=float))
        return _eval(x, self.lam, self.beta, self.pq, derivative)


def _eval(x, lam, beta, pq, k) -> np.ndarray:
    return _combine(_basis(x, lam, beta, k), beta, pq, k)


def _basis(x, lam, beta, k) -> list[tuple[np.ndarray, np.ndarray]]:
    """The scaled basis (u1, u2) of each mode at the points x, k-th derivative (what the shapes combine)."""
    return [_scaled_basis(beta[j] * x, lam[j], k) for j in range(lam.shape[0])]


def _combine(basis, beta, pq, k) -> np.ndarray:
    """d^k phi_j / dx^k from the modes' basis values (:func:`_basis`), shape ``(len(x), m)``."""
    out = np.empty((basis[0][0].shape[0], len(basis)))
    for j, (u1, u2) in enumerate(basis):
        out[:, j] = beta[j] ** k * (pq[j, 0] * u1 + pq[j, 1] * u2)
    return out


def clamped_modes(length: float, rho: float, EI: float, m_tip: float = 0.0,
                  J_tip: float = 0.0, n_modes: int = 2) -> ModeShapes:
    """The first ``n_modes`` clamped–tip-loaded beam modes, normalised (module docstring)."""
    for name, v in (("length", length), ("rho", rho), ("EI", EI)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number, got {v!r}")
    for name, v in (("m_tip", m_tip), ("J_tip", J_tip)):
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be >= 0, got {v!r}")
    if not (isinstance(n_modes, (int, np.integer)) and n_modes >= 1):
        raise ValueError(f"n_modes must be an integer >= 1, got {n_modes!r}")
    L, rho, EI, Mt, Jt = float(length), float(rho), float(EI), float(m_tip), float(J_tip)
    mu, nu = Mt / (rho * L), Jt / (rho * L**3)

    lam = _find_roots(int(n_modes), mu, nu)
    beta = lam / L
    omega = beta**2 * np.sqrt(EI / rho)
    pq = np.array([_null_vector(l, mu, nu) for l in lam])

    xg, wg = _gauss_legendre(_N_QUAD)
    xq, wq = 0.5 * L * (xg + 1.0), 0.5 * L * wg
    xL = np.array([L])

    bq0, bL0, bL1 = _basis(xq, lam, beta, 0), _basis(xL, lam, beta, 0), _basis(xL, lam, beta, 1)
    phi = _combine(bq0, beta, pq, 0)
    tip, slope = _combine(bL0, beta, pq, 0)[0], _combine(bL1, beta, pq, 1)[0]
    gmass = rho * np.einsum("q,qj,qj->j", wq, phi, phi) + Mt * tip**2 + Jt * slope**2
    sign = np.where(np.abs(tip) > 1e-14 * np.abs(slope) * L, np.sign(tip), np.sign(slope))
    pq = pq * (sign / np.sqrt(gmass))[:, None]

    phi = _combine(bq0, beta, pq, 0)
    d2 = _eval(xq, lam, beta, pq, 2)
    tip, slope = _combine(bL0, beta, pq, 0)[0], _combine(bL1, beta, pq, 1)[0]
    el = np.exp(-lam)
    coef = np.column_stack([pq[:, 1] + pq[:, 0] * el, -pq[:, 1] + pq[:, 0] * el])

    def ro(a):
        a = np.ascontiguousarray(a)
        a.setflags(write=False)
        return a

    return ModeShapes(
        length=L, rho=rho, EI=EI, m_tip=Mt, J_tip=Jt,
        lam=ro(lam), beta=ro(beta), omega=ro(omega), coef=ro(coef),
        tip=ro(tip), tip_slope=ro(slope),
        int_phi=ro(rho * wq @ phi),
        int_x_phi=ro(rho * (wq * xq) @ phi),
        mass=ro(rho * (phi * wq[:, None]).T @ phi),
        stiffness=ro(EI * (d2 * wq[:, None]).T @ d2),
        pq=ro(pq),
    )


def modes_for_link(link: "Link", m_tip: float | None = None, J_tip: float | None = None) -> ModeShapes:
    """Modes of ``link`` with ``link.n_modes``; ``m_tip``/``J_tip`` override the link's tip load
    (used for ``boundary_loads='distal'``)."""
    return clamped_modes(
        link.length, link.rho, link.EI,
        link.m_tip if m_tip is None else m_tip,
        link.J_tip if J_tip is None else J_tip,
        int(link.n_modes),
    )


def modal_damping(ms: ModeShapes, zeta: float) -> np.ndarray:
    """Remark 2: linear modal damping matrix diag(2 zeta omega_j), (m, m)."""
    if not (np.isfinite(zeta) and zeta >= 0):
        raise ValueError(f"zeta must be >= 0, got {zeta!r}")
    return np.diag(2.0 * float(zeta) * ms.omega)
