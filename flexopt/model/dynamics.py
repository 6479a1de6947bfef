"""The assumed-modes arm model ``M(q) q'' + h(q, q') + D q' + K q = W (u - tau_f)`` (paper Eq. 2-5).

:class:`ArmModel` turns an :class:`~flexopt.model.links.Arm` into numbers:
clamped mode shapes per link, the parameter vector of the recursive model
(:mod:`flexopt.model.layout`), the stiffness ``K`` and the optional modal
damping ``D`` (Remark 2).  Evaluation goes through the one definition of the
equations, :mod:`flexopt.model.recursive`: compiled for integrators
(:attr:`ArmModel.kernels`: the generic kernels, or for a small structure
their copy bound to straight-line terms, :mod:`flexopt.model.unrolled`), or
traced and replayed on algebraic objects such as Pyomo variables
(:meth:`ArmModel.algebraic_terms`).  ``tau_f`` is the joint friction of the
arm's actuators (plant only).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from functools import cached_property
from types import ModuleType

import numpy as np
import scipy.linalg

from ..numerics import specialise
from . import kernels as generic_kernels
from . import layout, tape, unrolled
from .links import Arm
from .modes import ModeShapes
from .structure import arm_mode_shapes, backend_for, structure_key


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
        """Elastic potential energy 1/2 Q^T K_ee Q plus the gravity potential (J)."""
        return self.elastic + self.gravity

    @property
    def total(self) -> float:
        """Kinetic plus potential energy (J)."""
        return self.kinetic + self.elastic + self.gravity


class ArmModel:
    """Numeric model of an arm: modes, parameters, K, D and compiled equations (Eq. 2).

    Parameters
    ----------
    arm : Arm
        Links, gravity, actuators.
    backend : {"auto", "generic", "unrolled"}
        Which compiled terms serve :attr:`kernels`: the generic loops (one
        compilation for every structure) or straight-line code for this
        structure (about twice as fast, compiled once per structure and
        cached); "auto" picks straight-line code for small structures
        (:data:`flexopt.model.unrolled.DEFAULT_BUDGET`).  Results agree to
        round-off.
    """

    def __repr__(self) -> str:
        return (f"ArmModel(arm={self.arm.name!r}, n={self.n}, modes={self.modes}, N={self.N}, "
                f"gravity={self.arm.gravity:g}, backend={self.backend!r})")

    def __init__(self, arm: Arm, backend: str = "auto"):
        self.arm = arm
        self.n = arm.n
        self.modes = arm.modes
        self.ne = arm.n_elastic
        self.N = self.n + self.ne
        self.mode_shapes: tuple[ModeShapes, ...] = arm_mode_shapes(arm)
        self.elastic_slices = []
        start = self.n
        for m in self.modes:
            self.elastic_slices.append(slice(start, start + m))
            start += m
        self.params = layout.parameter_vector(arm, self.mode_shapes)
        self.backend = backend_for(self.params, backend, unrolled.DEFAULT_BUDGET)
        self.K, self.D = self._stiffness_damping()
        self.W = np.vstack([np.eye(self.n), np.zeros((self.ne, self.n))])
        self._equilibria: dict[tuple, np.ndarray] = {}

    def _stiffness_damping(self) -> tuple[np.ndarray, np.ndarray]:
        """K (modal stiffness blocks) and D (Remark 2: diag(2 zeta omega) per link), (N, N) each."""
        K = np.zeros((self.N, self.N))
        D = np.zeros((self.N, self.N))
        for link, ms, sl in zip(self.arm.links, self.mode_shapes, self.elastic_slices):
            K[sl, sl] = ms.stiffness
            D[sl, sl] = np.diag(2.0 * link.damping_ratio * ms.omega)
        return K, D

    def with_rigidity(self, arm: Arm) -> "ArmModel":
        """The model for ``arm``, which may differ from ``self.arm`` only in the links' EI and damping ratios
        (and in its actuators).

        The clamped modes depend on the tip load through mu = m_tip / (rho L)
        and nu = J_tip / (rho L^3), not on EI: a new EI scales each link's
        omega_j by sqrt(EI / EI_old) and its modal stiffness by EI / EI_old,
        and leaves the shapes and the parameter vector unchanged (EI enters
        through K only).  Same result as ``ArmModel(arm)`` (to rounding)
        without the root finding and quadrature; the compiled kernels are shared.
        """
        old = self.arm
        if (arm.n != old.n or arm.gravity != old.gravity or arm.boundary_loads != old.boundary_loads
                or any(replace(a, EI=b.EI, damping_ratio=b.damping_ratio) != b
                       for a, b in zip(arm.links, old.links))):
            raise ValueError("with_rigidity: the arms may differ only in the links' EI and damping ratios")
        out = copy.copy(self)
        out.arm = arm
        shapes = []
        for ms, link in zip(self.mode_shapes, arm.links):
            s = link.EI / ms.EI
            omega, stiff = ms.omega * np.sqrt(s), ms.stiffness * s
            omega.setflags(write=False)
            stiff.setflags(write=False)
            shapes.append(replace(ms, EI=link.EI, omega=omega, stiffness=stiff))
        out.mode_shapes = tuple(shapes)
        out.params = layout.parameter_vector(arm, out.mode_shapes)  # the actuators may differ
        out.K, out.D = out._stiffness_damping()
        out._equilibria = {}  # Q_eq depends on K
        out.__dict__.pop("programs", None)  # traced with the numbers of p
        return out

    @property
    def gravity_on(self) -> bool:
        """True when the arm has gravity."""
        return self.arm.gravity > 0

    @property
    def structure_key(self) -> str:
        """What the compiled kernels depend on: ``"generic"``, or the structure of the straight-line terms."""
        return structure_key(self.params, self.backend)

    # -- compiled kernels -------------------------------------------------
    def specialised(self, module: ModuleType) -> ModuleType:
        """The kernel module ``module`` (see :mod:`flexopt.numerics.specialise`) for this model's backend.

        Generic backend: ``module`` itself.  Straight-line backend: its copy bound
        to this structure's terms (generated and compiled once, cached on disk).
        """
        if self.backend == "generic":
            return module
        prov = unrolled.provider(self.params)
        inst = specialise.instance(module, self.structure_key, {"flexopt.model.terms": prov.__name__})
        if hasattr(module, "key"):
            setattr(inst, "key", self.structure_key)  # a kernel module's structure key (set on the module)
        return inst

    @cached_property
    def kernels(self) -> ModuleType:
        """Compiled kernels (:mod:`flexopt.model.kernels`): ``mass_matrix(q, p, out)``, ``bias(q, qd, p, out)``,
        ``elastic_rows``, ``gravity_potential``, ``tip_positions``, ``joint_friction``,
        ``forward_dynamics(q, qd, u, p, K, D, out)`` and ``plant_rhs(t, y, (u, p, K, D), out)``."""
        return self.specialised(generic_kernels)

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
        """q'' = M^{-1} (W (u - tau_f) - h - D q' - K q) (tau_f: joint friction of the actuators)."""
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

    def joint_friction(self, qd) -> np.ndarray:
        """Friction torques tau_f (n,) at the joint velocities of q' (plant only, never in Eq. 10-11)."""
        out = np.empty(self.n)
        self.kernels.joint_friction(np.asarray(qd, float), self.params, out)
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

    def gauge_matrix(self, signal: str = "tip") -> np.ndarray:
        """(n, ne) matrix G of the strain-gauge signals s = G Q, one per link (Eq. 1): ``"tip"``, the tip
        deflection w_i(L_i) (m, :attr:`tip_matrix`); ``"curvature"``, the base curvature w_i''(0) (1/m), which a
        gauge at the hub reads as strain (surface strain = half-thickness x curvature)."""
        if signal == "tip":
            return np.array(self.tip_matrix)
        if signal != "curvature":
            raise ValueError(f"gauge signal must be 'tip' or 'curvature', got {signal!r}")
        G = np.zeros((self.n, self.ne))
        for i, (sl, ms) in enumerate(zip(self.elastic_slices, self.mode_shapes)):
            G[i, sl.start - self.n: sl.stop - self.n] = ms.shape(np.array([0.0]), derivative=2)[0]
        return G

    def params_with_friction(self, viscous, coulomb, coulomb_velocity) -> np.ndarray:
        """A copy of the plant parameters with the joints' friction replaced (each (n,) or a scalar): the
        friction acts through :func:`~flexopt.model.kernels.joint_friction` only, so the rest is unchanged."""
        p = self.params.copy()
        n = self.n
        vals = [np.broadcast_to(np.asarray(v, float), (n,)) for v in (viscous, coulomb, coulomb_velocity)]
        for j in range(n):
            o = int(p[2 + n + j])
            p[o + layout.LINK_VISCOUS], p[o + layout.LINK_COULOMB], p[o + layout.LINK_COULOMB_VELOCITY] = (
                v[j] for v in vals)
        return p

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

    # -- rest under gravity ---------------------------------------------------
    def static_equilibrium(self, theta, tol: float = 1e-13, max_iter: int = 50) -> np.ndarray:
        """Q_eq(Theta) (ne,): the elastic rest state at joint angles Theta, ``K_ee Q + dV/dQ (Theta, Q) = 0``.

        Zero without gravity.  Newton's method on the model's own elastic rows of
        h at rest (the gravity force), with a finite-difference Jacobian, from
        the linear estimate ``-K_ee^-1 dV/dQ (Theta, 0)``.

        Raises
        ------
        FloatingPointError
            If Newton's method does not converge (gravity beyond what the links can carry).
        """
        theta = np.asarray(theta, float).reshape(self.n)
        if not self.gravity_on:
            return np.zeros(self.ne)
        key = (tuple(theta), tol)
        hit = self._equilibria.get(key)
        if hit is None:
            hit = self._equilibria[key] = self._newton_equilibrium(theta, tol, max_iter)
        return hit.copy()

    def _newton_equilibrium(self, theta, tol, max_iter) -> np.ndarray:
        n, ne = self.n, self.ne
        K_ee = self.K[n:, n:]
        z = np.zeros(self.N)

        def force(Q):
            return self.bias(np.concatenate([theta, Q]), z)[n:]

        Q = np.linalg.solve(K_ee, -force(np.zeros(ne)))
        scale = max(1.0, float(np.max(np.abs(np.diag(K_ee)))))
        for _ in range(max_iter):
            F = K_ee @ Q + force(Q)
            J = K_ee.copy()
            for j in range(ne):
                hstep = 1e-7 * max(1.0, abs(Q[j]))
                e = np.zeros(ne)
                e[j] = hstep
                J[:, j] += (force(Q + e) - force(Q - e)) / (2 * hstep)
            dQ = np.linalg.solve(J, -F)
            Q = Q + dQ
            if np.max(np.abs(dQ)) <= tol * max(1.0, float(np.max(np.abs(Q)))) \
                    and np.max(np.abs(F)) <= 1e-9 * scale:
                return Q
        raise FloatingPointError(f"static equilibrium under gravity not found at theta = {theta} "
                                 f"(|residual| = {np.max(np.abs(F)):.3g})")

    def rest_state(self, theta) -> np.ndarray:
        """q at rest at joint angles Theta: (Theta, Q_eq(Theta)), shape (N,)."""
        theta = np.asarray(theta, float).reshape(self.n)
        return np.concatenate([theta, self.static_equilibrium(theta)])

    def rest_torque(self, theta) -> np.ndarray:
        """Joint torques (n,) that hold the arm at rest at Theta: h_r(Theta, Q_eq(Theta), 0) (gravity; 0 without)."""
        if not self.gravity_on:
            return np.zeros(self.n)
        return self.bias(self.rest_state(theta), np.zeros(self.N))[:self.n]

    # -- algebraic evaluation (Pyomo) -------------------------------------
    @cached_property
    def programs(self) -> tape.ArmPrograms:
        """M(q), h(q, q') and the elastic rows traced from the recursion, with this arm's numbers folded in."""
        return tape.trace_arm(self.params)

    def algebraic_terms(self, q, qd, sin, cos) -> tuple[np.ndarray, np.ndarray]:
        """M(q) and h(q, q') built from arbitrary objects (e.g. Pyomo expressions).

        Replays the traced recursion (:attr:`programs`, the same definition as
        the compiled kernels) with the caller's ``sin`` and ``cos``; shared
        subexpressions are computed once and the same object is reused.
        Returns object arrays (N, N) and (N,).
        """
        return self.programs.mass_and_bias(list(q), list(qd), sin, cos)

    def algebraic_elastic_rows(self, q, qd, sin, cos) -> tuple[np.ndarray, np.ndarray]:
        """Rows n: of M and h (the elastic equations, Eq. 5/11) on arbitrary objects."""
        return self.programs.elastic_rows(list(q), list(qd), sin, cos)

    def describe(self) -> dict:
        """Link data, mode roots, tip values and the locked frequencies at theta = 0, as plain data."""
        return {
            "name": self.arm.name,
            "n_links": self.n,
            "modes": list(self.modes),
            "gravity": self.arm.gravity,
            "boundary_loads": self.arm.boundary_loads,
            "backend": self.backend,
            "actuators": [
                {"rotor_inertia": a.rotor_inertia, "gear_ratio": a.gear_ratio,
                 "reflected_inertia": a.reflected_inertia, "viscous": a.viscous, "coulomb": a.coulomb,
                 "coulomb_velocity": a.coulomb_velocity}
                for a in self.arm.actuators
            ],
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
