"""Stability of the sampled closed loop of Eq. (13) at a frozen configuration (testbed check, Sec. 4.1).

The digital controller of :func:`~flexopt.simulation.closed_loop.simulate`
is linear in the measured joint states, so near a configuration Theta (with
Q = Q_eq(Theta), the static equilibrium, 0 without gravity; at rest) the sampled loop is a linear
recursion on the augmented state

    z_k = (x_k, theta_{k-1}, v_{k-1})          (x = (Theta, Q, Theta', Q'), plant)

with the zero-order-hold discretisation ``x_{k+1} = Phi x_k + Gamma u_k`` of
the linearised plant (:func:`~flexopt.control.feedback.linearise`; the same
discretisation as :func:`~flexopt.control.feedback.zoh_discretise`) and the
controller

    exact:       v_k = Theta'_k
    difference:  d_k = (theta_k - theta_{k-1}) / Ts,  v_k = alpha v_{k-1} + (1 - alpha) d_k,
                 alpha = exp(-2 pi f_c Ts)  (alpha = 0 without a filter)
    u_k = u_static - Kp (theta_k - Theta) - Kd v_k.

The loop is locally exponentially stable iff the spectral radius of the
recursion matrix is < 1 (the "exact" loop has no controller states).
Measurement noise and encoder quantisation do not enter (noise is additive,
quantisation is a bounded nonlinearity).  The undamped arm's elastic poles
under joint PD are lightly damped, so a stable loop typically has
``rho = 1 - O(1e-5)``: compare designs with :attr:`SampledLoop.equivalent_abscissa`
``= log(rho) / Ts`` (1/s, the continuous-time decay rate of the slowest
mode), which does not depend on Ts for a well-sampled loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.feedback import linearise
from ..model.dynamics import ArmModel
from .options import filter_coefficient

__all__ = ["SampledLoop", "SampledLoopCheck", "sampled_closed_loop", "sampled_loop_spectral_radius",
           "sampled_loop_radii", "check_sampled_loop", "check_points", "gains_at", "filter_coefficient"]


@dataclass(frozen=True, eq=False)
class SampledLoop:
    """The linearised sampled closed loop at one configuration.

    Attributes
    ----------
    matrix : ndarray
        Recursion matrix of z_k: (2N, 2N) for exact velocity, (2N + 2n, 2N + 2n)
        for the difference estimate (state order x, theta_{k-1}, v_{k-1}).
    eigenvalues : ndarray
        Its eigenvalues (complex).
    spectral_radius : float
        max |eigenvalue|; < 1 means locally stable.
    theta : ndarray (n,)
        Configuration of the linearisation (at rest, Q at the static equilibrium).
    t : float
        Time at which the gains were taken.
    Kp, Kd : ndarray (n,)
        The gains used.
    sample_period : float
        Ts (s).
    velocity : str
        "exact" or "difference".
    velocity_filter_hz : float or None
        Cutoff of the first-order filter on the difference (None: no filter).
    """

    matrix: np.ndarray
    eigenvalues: np.ndarray
    spectral_radius: float
    theta: np.ndarray
    t: float
    Kp: np.ndarray
    Kd: np.ndarray
    sample_period: float
    velocity: str
    velocity_filter_hz: float | None

    @property
    def stable(self) -> bool:
        """True when the spectral radius is below 1."""
        return bool(self.spectral_radius < 1.0)

    @property
    def equivalent_abscissa(self) -> float:
        """log(rho) / Ts (1/s): the continuous-time growth rate of the least stable mode (< 0 stable)."""
        return float(np.log(max(self.spectral_radius, 1e-300)) / self.sample_period)


@dataclass(frozen=True, eq=False)
class SampledLoopCheck:
    """:func:`sampled_closed_loop` along a desired motion.

    Attributes
    ----------
    t : ndarray (k,)
        Times checked (s).
    theta : ndarray (k, n)
        Desired configurations theta_d(t) used.
    spectral_radius : ndarray (k,)
        Spectral radius at each point.
    loops : tuple of SampledLoop
        The individual loops.
    """

    t: np.ndarray
    theta: np.ndarray
    spectral_radius: np.ndarray
    loops: tuple

    @property
    def max_spectral_radius(self) -> float:
        """Largest spectral radius over the points checked."""
        return float(np.max(self.spectral_radius))

    @property
    def stable(self) -> bool:
        """True when every point checked is stable."""
        return bool(self.max_spectral_radius < 1.0)


def _expm(a: np.ndarray) -> np.ndarray:
    """exp(a) by scaling and squaring of a Taylor series (numpy matmul only), for (m, m) or a stack (k, m, m).

    Same result as :func:`scipy.linalg.expm` to ~1e-13 on the loop matrices here,
    without its level-3 BLAS calls, which can cost milliseconds on a small matrix
    when a threaded BLAS shares a loaded machine.  A stack shares one scaling
    (that of its largest norm) and is exponentiated in one pass.
    """
    norm = float(np.max(np.sum(np.abs(a), axis=-2))) if a.size else 0.0
    s = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    b = a / 2.0 ** s
    out = np.broadcast_to(np.eye(a.shape[-1]), a.shape).copy()
    term = out.copy()
    for k in range(1, 30):
        term = term @ b / k
        out = out + term
        if np.max(np.abs(term)) <= 1e-18 * np.max(np.abs(out)):
            break
    for _ in range(s):
        out = out @ out
    return out


def _zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation (Phi, Gamma) of x' = A x + B u over Ts; A (..., m, m), B (..., m, n)."""
    m, n = B.shape[-2:]
    aug = np.zeros(A.shape[:-2] + (m + n, m + n))
    aug[..., :m, :m] = A * Ts
    aug[..., :m, m:] = B * Ts
    E = _expm(aug)
    return E[..., :m, :m], E[..., :m, m:]


def _recursion_matrix(Phi, Gam, n: int, N: int, Kp, Kd, velocity: str, alpha: float, Ts: float,
                      delay: int = 0, Cg=None, linear=None) -> np.ndarray:
    """The sampled loop's recursion on w = (x, theta_{k-1}, v_{k-1} [difference only], z [linear law],
    the d commands in the delay line [oldest first]) about rest (deviations; the noise does not enter)."""
    n2 = 2 * N
    nv = 2 * n if velocity == "difference" else 0
    nz = 0 if linear is None else linear.nz
    nb = delay * n
    m = n2 + nv + nz + nb
    X = np.zeros((n2, m))
    X[:, :n2] = np.eye(n2)
    Cth = np.zeros((n, n2))
    Cth[:, :n] = np.eye(n)
    th = Cth @ X  # measured angle (deviation)
    if velocity == "exact":
        Cv = np.zeros((n, n2))
        Cv[:, N:N + n] = np.eye(n)
        v = Cv @ X
    else:
        Tp = np.zeros((n, m))
        Tp[:, n2:n2 + n] = np.eye(n)
        Vp = np.zeros((n, m))
        Vp[:, n2 + n:n2 + 2 * n] = np.eye(n)
        v = alpha * Vp + (1.0 - alpha) / Ts * (th - Tp)
    fb = -np.diag(Kp) @ th - np.diag(Kd) @ v
    rows_z = None
    if linear is not None:
        Cg = np.zeros((linear.n_s, n2)) if Cg is None else np.asarray(Cg, float)
        e = -np.vstack([th, Cg @ X])  # e = y_d - y, y_d at rest
        Z = np.zeros((nz, m))
        Z[:, n2 + nv:n2 + nv + nz] = np.eye(nz)
        fb = fb + linear.C @ Z + linear.D @ e
        rows_z = linear.A @ Z + linear.B @ e
    if delay:
        R = np.zeros((nb, m))
        R[:, n2 + nv + nz:] = np.eye(nb)
        applied = R[:n]
        ring = np.vstack([R[n:], fb])
    else:
        applied, ring = fb, np.zeros((0, m))
    blocks = [Phi @ X + Gam @ applied]
    if nv:
        blocks += [th, v]
    if rows_z is not None:
        blocks.append(rows_z)
    blocks.append(ring)
    return np.vstack(blocks)


def _controller(options) -> tuple[float, str, float | None]:
    """(Ts, velocity, cutoff) of the sampled controller in ``options`` (validated)."""
    Ts = getattr(options, "sample_period", None)
    if Ts is None:
        raise ValueError("sampled_closed_loop needs a sampled controller: options.sample_period is None")
    velocity = getattr(options, "velocity", "exact")
    if velocity not in ("exact", "difference"):
        raise ValueError(f"options.velocity must be 'exact' or 'difference', got {velocity!r}")
    fc = getattr(options, "velocity_filter_hz", None) if velocity == "difference" else None
    return float(Ts), velocity, None if fc is None else float(fc)


def gains_at(gain, t: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(Kp, Kd), each (n,), of a gain law at time t: ``gain.at(t)``, or ``gain.sample([t])`` when it has no ``at``."""
    if hasattr(gain, "at"):
        g = gain.at(float(t))
        Kp, Kd = g[0], g[1]
    else:  # only ``sample(t_grid)``
        g = gain.sample(np.array([float(t)]))
        Kp, Kd = np.asarray(g.Kp)[0], np.asarray(g.Kd)[0]
    return (np.broadcast_to(np.asarray(Kp, float), (n,)).copy(),
            np.broadcast_to(np.asarray(Kd, float), (n,)).copy())


def _recursion_matrices(plant: ArmModel, theta: np.ndarray, Kp: np.ndarray, Kd: np.ndarray,
                        options, linear=None, gauge_rows=None) -> np.ndarray:
    """Recursion matrices (k, m, m) of the linearised sampled loop at k configurations theta (k, n)."""
    Ts, velocity, fc = _controller(options)
    n, N = plant.n, plant.N
    A, B = [], []
    for th in theta:
        x = np.zeros(2 * N)
        x[:N] = plant.rest_state(th)  # Q at the static equilibrium (0 without gravity)
        u_static = plant.rest_torque(th)  # the torque that holds it there (0 without gravity)
        lin = linearise(plant, x, u_static)
        A.append(lin.A)
        B.append(lin.B)
    Phi, Gamma = _zoh(np.array(A), np.array(B), Ts)
    alpha = filter_coefficient(Ts, fc)
    delay = int(getattr(options, "delay_samples", 0))
    Cg = None
    if gauge_rows is not None:  # rows on q -> rows on x
        Cg = np.hstack([np.asarray(gauge_rows, float), np.zeros((np.shape(gauge_rows)[0], N))])
    law = None if linear is None or linear.is_zero else linear
    return np.array([_recursion_matrix(Phi[i], Gamma[i], n, N, Kp[i], Kd[i], velocity, alpha, Ts, delay, Cg, law)
                     for i in range(theta.shape[0])])


def sampled_loop_radii(plant: ArmModel, theta, Kp, Kd, options, linear=None, gauge_rows=None) -> np.ndarray:
    """Spectral radii (k,) of the linearised sampled loop at k configurations theta (k, n) with gains Kp, Kd (k, n).

    The batched core of :func:`sampled_closed_loop` and :func:`check_sampled_loop`
    (one exponential for the whole stack), for callers that already hold the
    configurations and gains, e.g. :class:`~flexopt.simulation.prepared.ClosedLoop`.
    """
    n = plant.n
    th = np.asarray(theta, float).reshape(-1, n)
    P = np.broadcast_to(np.asarray(Kp, float), th.shape)
    Dg = np.broadcast_to(np.asarray(Kd, float), th.shape)
    eig = np.linalg.eigvals(_recursion_matrices(plant, th, P, Dg, options, linear, gauge_rows))
    return np.max(np.abs(eig), axis=-1)


def _loops(plant, th, Kp, Kd, t, options) -> tuple:
    Ts, velocity, fc = _controller(options)
    mats = _recursion_matrices(plant, th, Kp, Kd, options)
    eig = np.linalg.eigvals(mats)
    return tuple(SampledLoop(mats[i], eig[i], float(np.max(np.abs(eig[i]))), th[i].copy(), float(t[i]),
                             Kp[i].copy(), Kd[i].copy(), Ts, velocity, fc) for i in range(th.shape[0]))


def sampled_closed_loop(plant: ArmModel, gain, options, theta, t: float = 0.0) -> SampledLoop:
    """Eq. (13) under a zero-order hold, linearised at rest at Theta (Q = Q_eq(Theta), 0 without gravity):
    the recursion and its spectrum.

    Parameters
    ----------
    plant : ArmModel
        The simulated arm (apply a perturbation first: ``perturbation.plant(model)``).
    gain
        ``at(t) -> (Kp, Kd)`` (or only ``sample(t_grid)``): ConstantGain or ScheduledGain.
    options : SimulationOptions
        Uses ``sample_period`` (must not be None), ``velocity`` and ``velocity_filter_hz``.
    theta : array_like (n,)
        Joint configuration of the linearisation.
    t : float
        Time at which the gains are evaluated.

    Returns
    -------
    SampledLoop
    """
    _controller(options)
    n = plant.n
    th = np.asarray(theta, float).reshape(-1)
    if th.size != n:
        raise ValueError(f"theta has {th.size} entries, the plant has {n} joints")
    Kp, Kd = gains_at(gain, t, n)
    return _loops(plant, th[None, :], Kp[None, :], Kd[None, :], [t], options)[0]


def sampled_loop_spectral_radius(plant: ArmModel, gain, options, theta, t: float = 0.0) -> float:
    """Spectral radius of the sampled closed loop at rest at Theta (< 1: locally stable).

    See :func:`sampled_closed_loop`.
    """
    return sampled_closed_loop(plant, gain, options, theta, t).spectral_radius


def check_points(desired_source, n_points: int = 5) -> np.ndarray:
    """The times (k,) :func:`check_sampled_loop` linearises at: ``n_points`` evenly spread on [t0, tf]."""
    if int(n_points) < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points!r}")
    t0, tf = float(desired_source.t0), float(desired_source.tf)
    return np.linspace(t0, tf, int(n_points)) if n_points > 1 else np.array([tf])


def check_sampled_loop(plant: ArmModel, desired_source, gain, options, n_points: int = 5) -> SampledLoopCheck:
    """:func:`sampled_closed_loop` at ``n_points`` times evenly spread on [t0, tf] of a desired source.

    The configuration at time t is theta_d(t) and the gains are ``gain.at(t)``
    (a scheduled gain is checked where it is used).
    """
    t = check_points(desired_source, n_points)
    _controller(options)
    n = plant.n
    theta = np.asarray(desired_source.desired(t).theta, float).reshape(t.size, n)
    g = [gains_at(gain, tk, n) for tk in t]
    loops = _loops(plant, theta, np.array([k[0] for k in g]), np.array([k[1] for k in g]), t, options)
    return SampledLoopCheck(t, theta, np.array([lp.spectral_radius for lp in loops]), loops)
