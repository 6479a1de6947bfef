"""Joint feedback of Eq. (13): ``u = u_ff + K(t) e``, ``e = (Theta_d - Theta, Theta_d' - Theta')``.

Only the joint states are measured (collocated feedback).  Two gain laws:

* :class:`ConstantGain` -- the experiment's diagonal gains (Sec. 4.3,
  :meth:`ConstantGain.paper`);
* :class:`ScheduledGain` -- ``K = k(t) [I, ratio I]`` (Sec. 4.2, Fig. 4 and 25),
  with ``k(t)`` chosen by :func:`schedule_gain` from frozen-time
  linearisations of the closed loop along the desired state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = ["GainAt", "GainSamples", "ConstantGain", "ScheduledGain", "schedule_gain",
           "closed_loop_matrix", "spectral_abscissa", "linearise", "Linearisation", "zoh_discretise"]


class GainAt(NamedTuple):
    """Eq. (13) gains at one time: ``u = u_ff + Kp (Theta_d - Theta) + Kd (Theta_d' - Theta')``."""

    Kp: np.ndarray
    Kd: np.ndarray


@dataclass(frozen=True, eq=False)
class GainSamples:
    """Diagonal gains on a time grid: ``Kp``, ``Kd`` of shape (len(t), n)."""

    t: np.ndarray
    Kp: np.ndarray
    Kd: np.ndarray


def _vector(v, name: str, n: int | None = None) -> np.ndarray:
    a = np.atleast_1d(np.asarray(v, dtype=float)).copy()
    if a.ndim != 1 or (n is not None and a.size != n):
        raise ValueError(f"{name} must be a 1-D array{'' if n is None else f' of length {n}'}, got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} must be finite and >= 0, got {a}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class ConstantGain:
    """Constant diagonal joint gains of Eq. (13) (Sec. 4.3 experiment).

    Parameters
    ----------
    Kp : array_like, shape (n,)
        Position gains (N m/rad), >= 0.
    Kd : array_like, shape (n,)
        Velocity gains (N m s/rad), >= 0.
    """

    Kp: np.ndarray
    Kd: np.ndarray

    def __post_init__(self) -> None:
        kp = _vector(self.Kp, "Kp")
        object.__setattr__(self, "Kp", kp)
        object.__setattr__(self, "Kd", _vector(self.Kd, "Kd", kp.size))

    @classmethod
    def paper(cls) -> "ConstantGain":
        """Sec. 4.3: K_theta1 = 13, K_theta1' = 0.2, K_theta2 = 10, K_theta2' = 0.2."""
        return cls(Kp=np.array([13.0, 10.0]), Kd=np.array([0.2, 0.2]))

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.Kp.size)

    def at(self, t: float) -> GainAt:
        """(Kp, Kd) at time t, each (n,)."""
        return GainAt(self.Kp.copy(), self.Kd.copy())

    def sample(self, t_grid) -> GainSamples:
        """Gains on a time grid."""
        t = np.atleast_1d(np.asarray(t_grid, dtype=float)).ravel()
        return GainSamples(t, np.tile(self.Kp, (t.size, 1)), np.tile(self.Kd, (t.size, 1)))


@dataclass(frozen=True, eq=False)
class ScheduledGain:
    """Time-varying gain ``K(t) = k(t) [I_n, ratio I_n]`` of Eq. (13) (Sec. 4.2, Fig. 4).

    ``k`` is interpolated linearly on its grid ``t`` and held constant outside it.

    Parameters
    ----------
    t : array_like, shape (m,)
        Strictly increasing times.
    k : array_like, shape (m,)
        Scalar gain k(t_i) > 0 (N m/rad).
    ratio : float
        Velocity-to-position gain ratio (the paper uses 0.5), >= 0.
    n : int
        Number of joints.
    abscissa, feasible, sigma : ndarray, optional
        Diagnostics filled by :func:`schedule_gain`: the spectral abscissa of the
        frozen closed loop at k(t_i), whether it meets ``-sigma``, and sigma.
    sample_period : float, optional
        The controller period the schedule was designed for (None: continuous).
    """

    t: np.ndarray
    k: np.ndarray
    ratio: float = 0.5
    n: int = 2
    abscissa: np.ndarray | None = None
    feasible: np.ndarray | None = None
    sigma: np.ndarray | None = None
    sample_period: float | None = None

    def __post_init__(self) -> None:
        t = np.atleast_1d(np.asarray(self.t, dtype=float)).copy()
        k = np.atleast_1d(np.asarray(self.k, dtype=float)).copy()
        if t.ndim != 1 or k.shape != t.shape or t.size < 1:
            raise ValueError(f"t and k must be 1-D of equal length >= 1, got {t.shape} and {k.shape}")
        if not np.all(np.isfinite(t)) or (t.size > 1 and not np.all(np.diff(t) > 0)):
            raise ValueError("ScheduledGain.t must be finite and strictly increasing")
        if not np.all(np.isfinite(k)) or np.any(k <= 0):
            raise ValueError(f"ScheduledGain.k must be finite and > 0, got min {k.min()}")
        if not (np.isfinite(self.ratio) and self.ratio >= 0):
            raise ValueError(f"ScheduledGain.ratio must be >= 0, got {self.ratio!r}")
        if not (isinstance(self.n, (int, np.integer)) and self.n >= 1):
            raise ValueError(f"ScheduledGain.n must be an integer >= 1, got {self.n!r}")
        for a in (t, k):
            a.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "ratio", float(self.ratio))
        object.__setattr__(self, "n", int(self.n))

    def k_at(self, t) -> np.ndarray:
        """k(t), linear interpolation, held outside the grid."""
        return np.interp(np.asarray(t, dtype=float), self.t, self.k)

    def at(self, t: float) -> GainAt:
        """(Kp, Kd) = (k(t) 1, ratio k(t) 1), each (n,)."""
        k = float(self.k_at(float(t)))
        return GainAt(np.full(self.n, k), np.full(self.n, self.ratio * k))

    def sample(self, t_grid) -> GainSamples:
        """Gains on a time grid."""
        t = np.atleast_1d(np.asarray(t_grid, dtype=float)).ravel()
        k = self.k_at(t)
        return GainSamples(t, np.repeat(k[:, None], self.n, 1), np.repeat(self.ratio * k[:, None], self.n, 1))


# ---------------------------------------------------------------------------
# Frozen-time linearisation and the gain schedule
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Linearisation:
    """x' = f(x, u) linearised at (x, u): A = df/dx (2N x 2N), B = df/du = [0; M^-1 W] (2N x n)."""

    A: np.ndarray
    B: np.ndarray


def linearise(model, x, u, rel_step: float = 1e-6) -> Linearisation:
    """Jacobians of the plant ``x' = (q', M^-1 (W u - h - D q' - K q))`` at (x, u), x = (q, q').

    A by central differences of the compiled forward dynamics (step
    ``rel_step * max(1, |x_j|)``); B exactly from M(q).
    """
    N, n = model.N, model.n
    x = np.ascontiguousarray(x, dtype=float)
    u = np.ascontiguousarray(u, dtype=float)
    A = np.zeros((2 * N, 2 * N))
    A[:N, N:] = np.eye(N)
    if not model.kernels.dynamics_jacobian(x, u, model.params, model.K, model.D, float(rel_step), A):
        raise FloatingPointError("mass matrix not positive definite near the linearisation point")
    M = model.mass_matrix(x[:N])
    B = np.zeros((2 * N, n))
    B[N:] = np.linalg.solve(M, model.W)
    return Linearisation(A, B)


def closed_loop_matrix(lin: Linearisation, k: float, ratio: float) -> np.ndarray:
    """A_cl = A - B k [I_n 0 ratio I_n 0] for x = (Theta, Q, Theta', Q') (Eq. 13 linearised)."""
    twoN, n = lin.B.shape
    N = twoN // 2
    G = np.zeros((n, twoN))
    G[:, :n] = np.eye(n)
    G[:, N:N + n] = ratio * np.eye(n)
    return lin.A - k * (lin.B @ G)


def spectral_abscissa(a: np.ndarray) -> float:
    """max Re lambda(a)."""
    return float(np.max(np.linalg.eigvals(a).real))


def zoh_discretise(lin: Linearisation, sample_period: float) -> Linearisation:
    """Zero-order-hold discretisation: x_{k+1} = Phi x_k + Gamma u_k (returned as A = Phi, B = Gamma)."""
    import scipy.linalg  # here, not at import: the gain records load without scipy (``flexopt validate``)

    twoN, n = lin.B.shape
    aug = np.zeros((twoN + n, twoN + n))
    aug[:twoN, :twoN] = lin.A
    aug[:twoN, twoN:] = lin.B
    E = scipy.linalg.expm(aug * sample_period)
    return Linearisation(E[:twoN, :twoN], E[:twoN, twoN:])


def _equivalent_abscissa(lin: Linearisation, k: float, ratio: float, sample_period: float | None) -> float:
    """Continuous: max Re lambda(A_cl).  Sampled: max log|lambda(Phi - Gamma K)| / Ts (same units, 1/s)."""
    a = closed_loop_matrix(lin, k, ratio)
    if sample_period is None:
        return spectral_abscissa(a)
    rho = float(np.max(np.abs(np.linalg.eigvals(a))))
    return float(np.log(max(rho, 1e-300)) / sample_period)


def _desired_on(source, t_grid):
    if t_grid is None:
        if hasattr(source, "desired") and hasattr(source, "t0") and hasattr(source, "tf"):
            t_grid = np.linspace(source.t0, source.tf, 51)
        elif hasattr(source, "desired") and hasattr(source, "trajectory"):
            t_grid = np.linspace(source.trajectory.t0, source.trajectory.tf, 51)
        elif hasattr(source, "u_ff"):
            return source
        else:
            raise ValueError("give t_grid: cannot infer the motion interval of this desired source")
    t_grid = np.atleast_1d(np.asarray(t_grid, dtype=float)).ravel()
    if hasattr(source, "desired"):
        return source.desired(t_grid)
    if hasattr(source, "u_ff"):  # a DesiredMotion: interpolate its fields
        cols = {f: np.stack([np.interp(t_grid, source.t, c) for c in np.asarray(getattr(source, f)).T], axis=1)
                for f in ("theta", "dtheta", "ddtheta", "Q", "dQ", "ddQ", "u_ff")}
        return type(source)(t=t_grid, **cols)
    raise TypeError("recursion_or_desired must be a RecursionResult, an object with .desired(t), or a DesiredMotion")


def schedule_gain(model, recursion_or_desired, t_grid=None, k_grid=None, ratio: float = 0.5,
                  margin: float = 0.05, bisection_steps: int = 30,
                  sample_period: float | None = None) -> ScheduledGain:
    """Eq. (13), Sec. 3.2: at each time the smallest k = k(t) that makes the frozen closed loop stable.

    Criterion.  At each t on the grid, linearise the plant ``x' = f(x, u)`` at the
    desired state x_d(t) = (Theta_d, Q_d, Theta_d', Q_d') and u = u_ff(t)
    (:func:`linearise`), close the loop with ``u = u_ff + k [I, ratio I] (x_d - x)``
    on the joint states only (:func:`closed_loop_matrix`), and require the
    spectral abscissa

        max Re lambda(A_cl(t, k)) <= -sigma(t),  sigma(t) = margin * omega_1(Theta_d(t)),

    (for a sampled controller, ``sample_period`` = Ts: the zero-order-hold
    discretisation Phi - Gamma k G of the same frozen loop, and the equivalent
    abscissa max log|lambda| / Ts in place of max Re lambda), with omega_1 the
    smallest natural frequency of the arm with the joints
    locked at Theta_d(t) (``model.locked_frequencies``).  The margin is relative
    because an undamped arm under collocated joint PD has lightly damped elastic
    poles: their damping vanishes both as k -> 0 (free joints) and as k -> inf
    (clamped joints), so an absolute margin may be out of reach.  k(t) is the
    smallest value of ``k_grid`` meeting the criterion, refined by bisection (in
    log k) against the previous grid value.  When no grid value meets it, k(t)
    is the grid value with the smallest abscissa and ``feasible[i]`` is False.

    Parameters
    ----------
    model : ArmModel
        The planning model.
    recursion_or_desired : RecursionResult, DesiredMotion or object with ``.desired(t)``
        The desired state and feedforward along which to linearise.
    t_grid : array_like, optional
        Times (default: 51 points on [t0, tf], or the DesiredMotion's own grid).
    k_grid : array_like, optional
        Increasing candidate gains > 0 (default ``np.geomspace(0.1, 1000, 41)``).
    ratio : float
        Kd / Kp (the paper's 0.5).
    margin : float
        Relative stability margin (> 0) in units of the first locked frequency.
        The default 0.05 asks the slowest closed-loop pole to decay with a time
        constant of 20 / omega_1 (about 6 s on the Table-1 arm, omega_1 = 3.5
        rad/s); it gives k(t) of 8-10 N m/rad along the paper's quintics,
        the size of the experiment's constant gains (13 and 10).  Much larger
        margins (above about 0.12 on that arm) are out of reach of joint PD.
    bisection_steps : int
        Bisection iterations in log k (0: grid values only).
    sample_period : float, optional
        Controller period Ts (s) for a zero-order-hold controller that measures
        and applies u at the same instant; None (default) for continuous control.
        The collocated inertia seen at high frequency by a joint is essentially its
        hub rotor, so the sampled loop limits the velocity gain to about
        2 J_hub / Ts: with ``ratio = 0.5`` the margin is often out of reach and the
        result says so through ``feasible``.

    Returns
    -------
    ScheduledGain
        With ``t``, ``k``, ``abscissa`` (at k(t)), ``feasible``, ``sigma``.
    """
    if not (np.isfinite(margin) and margin > 0):
        raise ValueError(f"margin must be > 0, got {margin!r}")
    if not (np.isfinite(ratio) and ratio >= 0):
        raise ValueError(f"ratio must be >= 0, got {ratio!r}")
    k_grid = np.geomspace(0.1, 1000.0, 41) if k_grid is None else np.atleast_1d(np.asarray(k_grid, float)).ravel()
    if k_grid.size < 1 or np.any(k_grid <= 0) or not np.all(np.isfinite(k_grid)) or np.any(np.diff(k_grid) <= 0):
        raise ValueError("k_grid must be finite, > 0 and strictly increasing")
    if int(bisection_steps) < 0:
        raise ValueError(f"bisection_steps must be >= 0, got {bisection_steps!r}")
    if sample_period is not None and not (np.isfinite(sample_period) and sample_period > 0):
        raise ValueError(f"sample_period must be > 0 or None, got {sample_period!r}")
    d = _desired_on(recursion_or_desired, t_grid)
    t = np.atleast_1d(np.asarray(d.t, dtype=float))
    x = np.atleast_2d(d.state)
    u = np.atleast_2d(d.u_ff)
    theta = np.atleast_2d(d.theta)
    m = t.size
    k_out = np.empty(m)
    absc = np.empty(m)
    feas = np.zeros(m, dtype=bool)
    sigma = np.empty(m)
    for i in range(m):
        sigma[i] = margin * float(model.locked_frequencies(theta[i])[0])
        lin = linearise(model, x[i], u[i])
        if sample_period is not None:
            lin = zoh_discretise(lin, sample_period)
        a_grid = np.array([_equivalent_abscissa(lin, k, ratio, sample_period) for k in k_grid])
        ok = a_grid <= -sigma[i]
        if not ok.any():
            j = int(np.argmin(a_grid))
            k_out[i], absc[i] = k_grid[j], a_grid[j]
            continue
        j = int(np.argmax(ok))
        hi, a_hi = k_grid[j], a_grid[j]
        if j > 0:
            lo = k_grid[j - 1]
            for _ in range(int(bisection_steps)):
                mid = np.sqrt(lo * hi)
                a_mid = _equivalent_abscissa(lin, mid, ratio, sample_period)
                if a_mid <= -sigma[i]:
                    hi, a_hi = mid, a_mid
                else:
                    lo = mid
        k_out[i], absc[i], feas[i] = hi, a_hi, True
    return ScheduledGain(t=t, k=k_out, ratio=ratio, n=model.n, abscissa=absc, feasible=feas, sigma=sigma,
                         sample_period=sample_period)
