"""The assumed-modes arm model ``M(q) q'' + h(q, q') + D q' + K q = W u`` (paper Eq. 2-5).

:class:`ArmModel` turns an :class:`~flexopt.model.links.Arm` into numbers:
clamped mode shapes per link, the parameter vector of the generated
equations, the stiffness ``K`` and the optional modal damping ``D``
(Remark 2).  Evaluation goes through the code generated from
:mod:`flexopt.model.symbolic`: numba-compiled for integrators
(:attr:`ArmModel.kernels`), or on algebraic objects such as Pyomo variables
(:meth:`ArmModel.algebraic_terms`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import cached_property
from types import SimpleNamespace

import numba
import numpy as np
import scipy.linalg

from ..numerics.linalg import cholesky_solve
from . import codegen
from .links import Arm
from .modes import ModeShapes, modes_for_link


@dataclass(frozen=True)
class Partition:
    """Rigid/elastic blocks of Eq. (3): M = [[M_rr, M_re], [M_re^T, M_ee]], h = (h_r, h_e)."""

    M_rr: np.ndarray
    M_re: np.ndarray
    M_ee: np.ndarray
    h_r: np.ndarray
    h_e: np.ndarray
    K_ee: np.ndarray
    D_ee: np.ndarray


@dataclass(frozen=True)
class Energy:
    """Mechanical energy of the arm (J)."""

    kinetic: float
    elastic: float
    gravity: float

    @property
    def potential(self) -> float:
        return self.elastic + self.gravity

    @property
    def total(self) -> float:
        return self.kinetic + self.elastic + self.gravity


_PLANT_LOCK = threading.Lock()
_PLANT: dict[str, SimpleNamespace] = {}


def _compile_plant(kern: SimpleNamespace, n: int, N: int) -> SimpleNamespace:
    """Forward dynamics and the first-order plant right-hand side, compiled for one structure."""
    mass_matrix = kern.mass_matrix
    bias = kern.bias

    @numba.njit
    def forward_dynamics(q, qd, u, p, K, D, out):
        M = np.empty((N, N))
        h = np.empty(N)
        r = np.empty(N)
        mass_matrix(q, p, M)
        bias(q, qd, p, h)
        for i in range(N):
            s = -h[i]
            for j in range(N):
                s -= K[i, j] * q[j] + D[i, j] * qd[j]
            if i < n:
                s += u[i]
            r[i] = s
        return cholesky_solve(M, r, out)

    @numba.njit
    def plant_rhs(t, y, args, out):
        u, p, K, D = args
        for i in range(N):
            out[i] = y[N + i]
        if not forward_dynamics(y[:N], y[N:], u, p, K, D, out[N:]):
            for i in range(N, 2 * N):
                out[i] = np.nan  # M not positive definite: let the integrator stop on non-finite values

    return SimpleNamespace(forward_dynamics=forward_dynamics, plant_rhs=plant_rhs)


def _boundary_loads(arm: Arm, i: int) -> tuple[float, float]:
    """Tip mass and rotary inertia entering link i's clamped-mass boundary conditions."""
    link = arm.links[i]
    if arm.boundary_loads == "own":
        return link.m_tip, link.J_tip
    m, J, d = link.m_tip, link.J_tip, 0.0
    for other in arm.links[i + 1:]:
        L = other.length
        m += other.mass + other.m_tip
        J += other.J_hub + other.rho * ((d + L) ** 3 - d**3) / 3 + other.m_tip * (d + L) ** 2 + other.J_tip
        d += L
    return m, J


class ArmModel:
    """Numeric model of an arm: modes, parameters, K, D and compiled equations (Eq. 2)."""

    def __init__(self, arm: Arm):
        self.arm = arm
        self.n = arm.n
        self.modes = arm.modes
        self.ne = arm.n_elastic
        self.N = self.n + self.ne
        shapes = []
        for i, link in enumerate(arm.links):
            m_bc, J_bc = _boundary_loads(arm, i)
            shapes.append(modes_for_link(link, m_tip=m_bc, J_tip=J_bc))
        self.mode_shapes: tuple[ModeShapes, ...] = tuple(shapes)
        self.elastic_slices = []
        start = self.n
        for m in self.modes:
            self.elastic_slices.append(slice(start, start + m))
            start += m
        self.params = self._parameter_vector()
        self.K = np.zeros((self.N, self.N))
        self.D = np.zeros((self.N, self.N))
        for link, ms, sl in zip(arm.links, self.mode_shapes, self.elastic_slices):
            self.K[sl, sl] = ms.stiffness
            self.D[sl, sl] = np.diag(2.0 * link.damping_ratio * ms.omega)
        self.W = np.vstack([np.eye(self.n), np.zeros((self.ne, self.n))])

    # -- parameters -------------------------------------------------------
    def _parameter_vector(self) -> np.ndarray:
        vals: list[float] = []
        for link, ms in zip(self.arm.links, self.mode_shapes):
            L, rho = link.length, link.rho
            vals += [L, rho * L, rho * L**2 / 2, rho * L**3 / 3, link.m_tip, link.J_tip, link.J_hub]
            vals += list(ms.int_phi) + list(ms.int_x_phi) + list(ms.tip) + list(ms.tip_slope)
            m = ms.n_modes
            vals += [ms.mass[j, k] for j in range(m) for k in range(j, m)]
        vals.append(self.arm.gravity)
        return np.asarray(vals, dtype=float)

    @property
    def gravity_on(self) -> bool:
        return self.arm.gravity > 0

    # -- compiled kernels -------------------------------------------------
    @cached_property
    def kernels(self) -> SimpleNamespace:
        """numba kernels: the generated ``mass_matrix``, ``bias``, ``elastic_rows``, ...
        plus ``forward_dynamics(q, qd, u, p, K, D, out)`` and ``plant_rhs(t, y, (u, p, K, D), out)``."""
        gen = codegen.load_numeric(self.n, self.modes, self.gravity_on)
        if gen.n_params != self.params.size:
            raise RuntimeError(f"parameter vector has {self.params.size} entries, "
                               f"generated code {gen.path} expects {gen.n_params}")
        with _PLANT_LOCK:
            if gen.key not in _PLANT:
                _PLANT[gen.key] = _compile_plant(gen, self.n, self.N)
        plant = _PLANT[gen.key]
        return SimpleNamespace(**vars(gen), **vars(plant))

    # -- numeric evaluation -----------------------------------------------
    def mass_matrix(self, q) -> np.ndarray:
        """M(q) of Eq. (2)."""
        out = np.empty((self.N, self.N))
        self.kernels.mass_matrix(np.asarray(q, float), self.params, out)
        return out

    def bias(self, q, qd) -> np.ndarray:
        """h(q, q') of Eq. (2): Coriolis, centrifugal and gravity terms (no K q, no D q')."""
        out = np.empty(self.N)
        self.kernels.bias(np.asarray(q, float), np.asarray(qd, float), self.params, out)
        return out

    def forward_dynamics(self, q, qd, u) -> np.ndarray:
        """q'' = M^{-1} (W u - h - D q' - K q)."""
        out = np.empty(self.N)
        ok = self.kernels.forward_dynamics(np.asarray(q, float), np.asarray(qd, float),
                                           np.asarray(u, float), self.params, self.K, self.D, out)
        if not ok:
            raise FloatingPointError("mass matrix is not positive definite at this configuration")
        return out

    def rhs(self, t, x, u) -> np.ndarray:
        """First-order plant x' = (q', q'') for the state x = (q, q')."""
        out = np.empty(2 * self.N)
        self.kernels.plant_rhs(float(t), np.asarray(x, float), (np.asarray(u, float), self.params, self.K, self.D), out)
        return out

    def partition(self, q, qd=None) -> Partition:
        """The rigid/elastic blocks of Eq. (3)-(5) at (q, q')."""
        n = self.n
        M = self.mass_matrix(q)
        h = self.bias(q, np.zeros(self.N) if qd is None else qd)
        return Partition(M[:n, :n], M[:n, n:], M[n:, n:], h[:n], h[n:], self.K[n:, n:], self.D[n:, n:])

    def energy(self, q, qd) -> Energy:
        """Kinetic, elastic and gravity energy at (q, q')."""
        q = np.asarray(q, float)
        qd = np.asarray(qd, float)
        T = 0.5 * qd @ self.mass_matrix(q) @ qd
        Ve = 0.5 * q @ self.K @ q
        Vg = float(self.kernels.gravity_potential(q, self.params)) if self.gravity_on else 0.0
        return Energy(float(T), float(Ve), Vg)

    @cached_property
    def tip_matrix(self) -> np.ndarray:
        """(n, ne) matrix T with w(L) = T Q: row i holds phi_ij(L_i) in link i's elastic columns (Eq. 1 at x = L_i)."""
        T = np.zeros((self.n, self.ne))
        for i, (sl, ms) in enumerate(zip(self.elastic_slices, self.mode_shapes)):
            T[i, sl.start - self.n: sl.stop - self.n] = ms.tip
        T.setflags(write=False)
        return T

    def tip_deflection(self, Q) -> np.ndarray:
        """w_i(L_i) of every link (m) for elastic coordinates Q (..., ne): ``Q @ tip_matrix.T``."""
        return np.asarray(Q, float) @ self.tip_matrix.T

    @property
    def link_lengths(self) -> np.ndarray:
        """L_i of every link (m), shape (n,)."""
        return np.array([link.length for link in self.arm.links])

    def tip_positions(self, q) -> np.ndarray:
        """Positions (n, 2) of each link tip in the base frame (m)."""
        out = np.empty((self.n, 2))
        self.kernels.tip_positions(np.asarray(q, float), self.params, out)
        return out

    def locked_frequencies(self, theta) -> np.ndarray:
        """Natural frequencies (rad/s) of the arm linearised at (theta, Q=0) with the joints locked."""
        q = np.concatenate([np.asarray(theta, float), np.zeros(self.ne)])
        M_ee = self.mass_matrix(q)[self.n:, self.n:]
        lam = scipy.linalg.eigvalsh(self.K[self.n:, self.n:], M_ee)
        return np.sqrt(np.maximum(lam, 0.0))

    # -- algebraic evaluation (Pyomo) -------------------------------------
    def algebraic_terms(self, q, qd, sin, cos) -> tuple[np.ndarray, np.ndarray]:
        """M(q) and h(q, q') built from arbitrary objects (e.g. Pyomo expressions).

        Runs the same generated source as the numeric kernels, with the
        caller's ``sin`` and ``cos``.  Returns object arrays (N, N) and (N,).
        """
        alg = codegen.load_algebraic(self.n, self.modes, self.gravity_on, sin, cos)
        p = [float(v) for v in self.params]
        M = np.empty((self.N, self.N), dtype=object)
        h = np.empty(self.N, dtype=object)
        alg.mass_matrix(list(q), p, M)
        alg.bias(list(q), list(qd), p, h)
        return M, h

    def algebraic_elastic_rows(self, q, qd, sin, cos) -> tuple[np.ndarray, np.ndarray]:
        """Rows n: of M and h (the elastic equations, Eq. 5/11) on arbitrary objects."""
        alg = codegen.load_algebraic(self.n, self.modes, self.gravity_on, sin, cos)
        p = [float(v) for v in self.params]
        M_e = np.empty((self.ne, self.N), dtype=object)
        h_e = np.empty(self.ne, dtype=object)
        alg.elastic_rows(list(q), list(qd), p, M_e, h_e)
        return M_e, h_e

    def describe(self) -> dict:
        """Link data, mode roots, tip values and the locked frequencies at theta = 0, as plain data."""
        return {
            "name": self.arm.name,
            "n_links": self.n,
            "modes": list(self.modes),
            "gravity": self.arm.gravity,
            "boundary_loads": self.arm.boundary_loads,
            "links": [
                {
                    "length": l.length, "rho": l.rho, "EI": l.EI, "m_tip": l.m_tip, "J_tip": l.J_tip,
                    "J_hub": l.J_hub, "n_modes": l.n_modes, "damping_ratio": l.damping_ratio,
                    "lambda": ms.lam.tolist(), "omega_clamped": ms.omega.tolist(),
                    "phi_tip": ms.tip.tolist(), "phi_tip_slope": ms.tip_slope.tolist(),
                }
                for l, ms in zip(self.arm.links, self.mode_shapes)
            ],
        }
