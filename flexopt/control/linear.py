"""Linear feedback on what the arm measures, on top of Eq. (13): strain-rate damping, joint integral action,
tracking LQG about the planned motion (the full-state answer of the paper's ref. [9]).

Every law here is one discrete linear system on the measurement errors of the sampled loop

    e_k = y_d,k - y_k,   y = (Theta measured (n), strain-gauge signals (n_s)),
    u_lin,k = C z_k + D e_k,   z_{k+1} = A z_k + B e_k,   z_0 = Z0 e_0,

whose output is added to the joint PD of Eq. (13) (:class:`LinearFeedback`).  The desired signals y_d come
from the plan: Theta_d, and s_d = G Q_d with the desired elastic state Q_d of the backward recursion (Eq. 11),
so a tracking law knows where the arm should be at every sample, bent as planned.  The sampled loop
(:mod:`flexopt.simulation.prepared`) runs the law, delays its output by the declared computation delay, and
checks its stability (:mod:`flexopt.simulation.stability`) with the estimator, the filters and the delay.

The laws are combined with :meth:`LinearFeedback.parallel` (outputs added) and
:meth:`LinearFeedback.after` (a prefilter on the gauge channels).  :class:`ControlLaw` is what a controller
gives the closed loop: the Eq. (13) gain, the linear part and the friction feedforward flag.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["LinearFeedback", "LinearSchedule", "ControlLaw", "strain_rate_feedback", "joint_integral",
           "gauge_prefilter",
           "tracking_lqg", "LQGDesign", "first_order_coefficient", "LQGWeights", "lqg_at", "lqg_schedule"]


def first_order_coefficient(sample_period: float, cutoff_hz: float | None) -> float:
    """beta = exp(-2 pi f_c Ts) of a first-order low-pass held over Ts (0: no filter)."""
    if cutoff_hz is None:
        return 0.0
    return float(np.exp(-2.0 * np.pi * float(cutoff_hz) * float(sample_period)))


def _mat(a, rows: int, cols: int, name: str) -> np.ndarray:
    out = np.array(np.asarray(a, float).reshape(rows, cols), dtype=float, order="C")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"LinearFeedback.{name} must be finite")
    return out


@dataclass(frozen=True, eq=False)
class LinearFeedback:
    """u_lin,k = C z_k + D e_k, z_{k+1} = A z_k + B e_k, z_0 = Z0 e_0 on e = (theta_d - theta_m, s_d - s_m).

    Attributes
    ----------
    A (nz, nz), B (nz, n + n_s), C (n, nz), D (n, n + n_s), Z0 (nz, n + n_s) : ndarray
        The law; nz = 0 is a static gain D.
    n, n_s : int
        Joints and strain-gauge signals.
    name : str
        What it is, for tables ("strain-rate", "LQG", ...).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Z0: np.ndarray
    n: int
    n_s: int
    name: str = "linear"

    def __post_init__(self) -> None:
        A = np.asarray(self.A)
        nz = int(A.shape[0]) if A.ndim == 2 else 0
        ny = self.n + self.n_s
        for name, shape in (("A", (nz, nz)), ("B", (nz, ny)), ("C", (self.n, nz)), ("D", (self.n, ny)),
                            ("Z0", (nz, ny))):
            object.__setattr__(self, name, _mat(getattr(self, name), *shape, name=name))

    @property
    def nz(self) -> int:
        """Number of controller states."""
        return int(self.A.shape[0])

    @classmethod
    def none(cls, n: int, n_s: int = 0) -> "LinearFeedback":
        """No linear part (u_lin = 0)."""
        ny = n + n_s
        return cls(np.zeros((0, 0)), np.zeros((0, ny)), np.zeros((n, 0)), np.zeros((n, ny)), np.zeros((0, ny)),
                   n, n_s, "none")

    @property
    def is_zero(self) -> bool:
        """True when the law adds nothing."""
        return self.nz == 0 and not np.any(self.D)

    def parallel(self, other: "LinearFeedback") -> "LinearFeedback":
        """Both laws on the same errors, outputs added (block-diagonal states)."""
        if (other.n, other.n_s) != (self.n, self.n_s):
            raise ValueError(f"laws on different signals: ({self.n}, {self.n_s}) and ({other.n}, {other.n_s})")
        a, b = self.nz, other.nz
        A = np.zeros((a + b, a + b))
        A[:a, :a], A[a:, a:] = self.A, other.A
        name = other.name if self.is_zero else self.name if other.is_zero else f"{self.name} + {other.name}"
        return LinearFeedback(A, np.vstack([self.B, other.B]), np.hstack([self.C, other.C]), self.D + other.D,
                              np.vstack([self.Z0, other.Z0]), self.n, self.n_s, name)

    def after(self, prefilter: "LinearFeedback") -> "LinearFeedback":
        """The law fed by ``prefilter``'s outputs in place of the raw errors (series connection).

        ``prefilter`` maps the errors e (n + n_s) to filtered errors (n + n_s): its ``n`` is n + n_s here
        (built by :func:`gauge_prefilter`)."""
        ny = self.n + self.n_s
        if prefilter.n != ny or prefilter.n_s != 0:
            raise ValueError("the prefilter must map the n + n_s errors to n + n_s filtered errors")
        p, s = prefilter.nz, self.nz
        A = np.zeros((p + s, p + s))
        A[:p, :p] = prefilter.A
        A[p:, :p] = self.B @ prefilter.C
        A[p:, p:] = self.A
        B = np.vstack([prefilter.B, self.B @ prefilter.D])
        C = np.hstack([self.D @ prefilter.C, self.C])
        D = self.D @ prefilter.D
        Z0 = np.vstack([prefilter.Z0, self.Z0 @ (prefilter.C @ prefilter.Z0 + prefilter.D)])  # z_0 from f_0
        return LinearFeedback(A, B, C, D, Z0, self.n, self.n_s, self.name)

    def as_data(self) -> dict:
        """Plain data (lists); :meth:`from_data` is the inverse."""
        return {"A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(), "D": self.D.tolist(),
                "Z0": self.Z0.tolist(), "n": self.n, "n_s": self.n_s, "name": self.name}

    @classmethod
    def from_data(cls, d: dict) -> "LinearFeedback":
        """Inverse of :meth:`as_data`."""
        ny = int(d["n"]) + int(d["n_s"])
        nz = len(d["A"])
        return cls(np.asarray(d["A"], float).reshape(nz, nz), np.asarray(d["B"], float).reshape(nz, ny),
                   np.asarray(d["C"], float).reshape(int(d["n"]), nz), np.asarray(d["D"], float),
                   np.asarray(d["Z0"], float).reshape(nz, ny), int(d["n"]), int(d["n_s"]), str(d["name"]))

    def __repr__(self) -> str:
        return f"LinearFeedback({self.name!r}, n={self.n}, n_s={self.n_s}, states={self.nz})"


def strain_rate_feedback(Ks, sample_period: float, n: int, n_s: int, cutoff_hz: float | None = 20.0
                         ) -> LinearFeedback:
    """Active damping: u_lin = Ks r_k, r the filtered backward difference of the gauge errors s_d - s_m.

    r_k = beta r_{k-1} + (1 - beta) (eps_k - eps_{k-1}) / Ts, beta = exp(-2 pi f_c Ts), started at rest
    (eps_{-1} = eps_0).  ``Ks`` is (n, n_s) (N m s per gauge unit), or (n_s,) for joint i fed by gauge i.
    States z = (eps_{k-1} (n_s), r_{k-1} (n_s)).
    """
    Ts = float(sample_period)
    K = np.asarray(Ks, float)
    K = np.diag(K) if K.ndim == 1 and K.size == n_s and n == n_s else K.reshape(n, n_s)
    beta = first_order_coefficient(Ts, cutoff_hz)
    g = (1.0 - beta) / Ts
    ny = n + n_s
    Sel = np.zeros((n_s, ny))
    Sel[:, n:] = np.eye(n_s)
    I = np.eye(n_s)
    # r_k = beta r_{k-1} + g (eps_k - eps_{k-1})
    A = np.block([[np.zeros((n_s, n_s)), np.zeros((n_s, n_s))], [-g * I, beta * I]])
    B = np.vstack([Sel, g * Sel])
    C = np.hstack([-g * K, beta * K])
    D = g * K @ Sel
    Z0 = np.vstack([Sel, np.zeros((n_s, ny))])
    return LinearFeedback(A, B, C, D, Z0, n, n_s, "strain-rate")


def joint_integral(Ki, sample_period: float, n: int, n_s: int = 0) -> LinearFeedback:
    """Integral action on the joints: u_lin = Ki z_k, z_{k+1} = z_k + Ts (theta_d - theta_m)_k, z_0 = 0
    (N m / (rad s)); removes the static error a constant disturbance (friction, a gravity error) leaves."""
    Ki = np.broadcast_to(np.asarray(Ki, float), (n,))
    ny = n + n_s
    B = np.zeros((n, ny))
    B[:, :n] = float(sample_period) * np.eye(n)
    return LinearFeedback(np.eye(n), B, np.diag(Ki), np.zeros((n, ny)), np.zeros((n, ny)), n, n_s, "integral")


def gauge_prefilter(sample_period: float, n: int, n_s: int, cutoff_hz: float | None) -> LinearFeedback:
    """First-order low-pass on the gauge channels (joint channels passed through): the gauges' own filter,
    as a prefilter of a law (:meth:`LinearFeedback.after`); started at the first sample."""
    ny = n + n_s
    beta = first_order_coefficient(sample_period, cutoff_hz)
    Sel = np.zeros((n_s, ny))
    Sel[:, n:] = np.eye(n_s)
    passthrough = np.zeros((ny, ny))
    passthrough[:n, :n] = np.eye(n)
    C = np.zeros((ny, n_s))
    C[n:, :] = beta * np.eye(n_s)
    D = passthrough.copy()
    D[n:, n:] = (1.0 - beta) * np.eye(n_s)
    # f_k = beta f_{k-1} + (1 - beta) eps_k; state z = f_{k-1}, z_0 = eps_0 (so f_0 = eps_0)
    return LinearFeedback(beta * np.eye(n_s), (1.0 - beta) * Sel, C, D, Sel, ny, 0, "gauge filter")


@dataclass(frozen=True, eq=False)
class LQGDesign:
    """A tracking LQG and what it was designed with: the law, the LQR gain on (dx, buffered commands), the
    Kalman filter gain (filtered form), the closed-loop eigenvalues of the regulator and the estimator."""

    law: LinearFeedback
    K: np.ndarray
    L: np.ndarray
    regulator_poles: np.ndarray
    estimator_poles: np.ndarray


def tracking_lqg(Phi, Gamma, Cm, delay: int, Qx, R, W, V, n: int, n_s: int, disturbance_std: float = 0.0
                 ) -> LQGDesign:
    """u = -K (x^ - x_d) - d^: a discrete LQR on the error state dx = x - x_d with the commands still in the
    delay line, and a steady-state Kalman filter of dx (and, with ``disturbance_std`` > 0, of a slowly varying
    torque d on the joints: the feedforward's error on a plant unlike the model, the friction) from the measured
    errors (the discrete Riccati equations of ``dlqr`` / ``dlqe``, solved unbalanced; python-control checks
    controllability and observability).

    Parameters
    ----------
    Phi (2N, 2N), Gamma (2N, n) : ndarray
        The zero-order-hold plant linearised at rest (x_{k+1} = Phi x_k + Gamma u_k).
    Cm : ndarray (n + n_s, 2N)
        The measured signals y = Cm x (angles, gauges).
    delay : int
        Samples between the measurement and the torque it causes (>= 0).
    Qx (2N, 2N), R (n, n) : ndarray
        LQR weights on dx and on the feedback torque.
    W (2N, 2N), V (n + n_s, n + n_s) : ndarray
        Process and measurement noise covariances of the Kalman filter.
    disturbance_std : float
        Random-walk step (N m per sample) of the estimated joint torque disturbance d (0: none); the law then
        cancels d^ (offset-free tracking).
    """
    import control  # python-control: controllability / observability of the design model
    import scipy.linalg

    Phi, Gamma, Cm = (np.asarray(a, float) for a in (Phi, Gamma, Cm))
    Qx, R, W, V = (0.5 * (np.asarray(a, float) + np.asarray(a, float).T) for a in (Qx, R, W, V))
    nx0 = Phi.shape[0]
    if np.linalg.matrix_rank(control.ctrb(Phi, Gamma)) < nx0 or np.linalg.matrix_rank(control.obsv(Phi, Cm)) < nx0:
        raise ValueError("tracking_lqg: the linearised arm is not controllable from the joints or not observable "
                         "from the measured signals")
    # The gains do not change when (Qx, R) or (W, V) are scaled together: scaled to unit size for the Riccati
    # solvers, which are called without balancing (the balanced solver that python-control's dlqr / dlqe call
    # fails its Schur reordering on these undamped plants at most configurations).
    r0, v0 = float(np.max(np.abs(R))), float(np.max(np.abs(V)))
    S = scipy.linalg.solve_discrete_are(Phi, Gamma, Qx / r0, R / r0, balanced=False)
    Kx0 = np.linalg.solve(R / r0 + Gamma.T @ S @ Gamma, Gamma.T @ S @ Phi)
    reg_poles = np.linalg.eigvals(Phi - Gamma @ Kx0)
    # the estimator's model: xi = (dx, d) with d_{k+1} = d_k (+ noise), the plant driven by u + d
    nd = n if disturbance_std > 0 else 0
    nxi = nx0 + nd
    Pa = np.eye(nxi)
    Pa[:nx0, :nx0] = Phi
    Ga = np.zeros((nxi, n))
    Ga[:nx0] = Gamma
    if nd:
        Pa[:nx0, nx0:] = Gamma
    Ca = np.hstack([Cm, np.zeros((Cm.shape[0], nd))])
    Wa = np.zeros((nxi, nxi))
    Wa[:nx0, :nx0] = W
    Wa[nx0:, nx0:] = float(disturbance_std) ** 2 * np.eye(nd)
    P = scipy.linalg.solve_discrete_are(Pa.T, Ca.T, Wa / v0, V / v0, balanced=False) * v0  # a-priori covariance
    M = P @ Ca.T @ np.linalg.inv(Ca @ P @ Ca.T + V)  # filtered form: xi^_k = xi^-_k + M (y~ - Ca xi^-_k)
    est_poles = np.linalg.eigvals(Pa - Pa @ M @ Ca)
    # LQR applied to the state predicted at the time the command acts (the optimal law for an input delay;
    # the delay line's zero eigenvalues make the augmented Riccati equation ill-posed):
    #   x_{k+d} = Phi^d x_k + sum_i Phi^(d-i) Gamma (b_i + d),  fb = -Kx0 x_{k+d} - d
    d = int(delay)
    nb = d * n
    pw = [np.linalg.matrix_power(Phi, d - i) @ Gamma for i in range(1, d + 1)]
    Kxi = np.zeros((n, nxi))
    Kxi[:, :nx0] = Kx0 @ np.linalg.matrix_power(Phi, d)
    if nd:
        Kxi[:, nx0:] = Kx0 @ (sum(pw) if pw else np.zeros((nx0, n))) + np.eye(n)
    Kb = Kx0 @ np.hstack(pw) if d else np.zeros((n, 0))
    ny = Cm.shape[0]
    IMC = np.eye(nxi) - M @ Ca
    # controller input e = y_d - y = -y~ ;  xi^_k = IMC xi^- - M e ;  fb = -Kxi xi^_k - Kb b
    Cc = np.hstack([-Kxi @ IMC, -Kb])
    Dc = Kxi @ M
    A = np.zeros((nxi + nb, nxi + nb))
    B = np.zeros((nxi + nb, ny))
    # xi^-_{k+1} = Pa xi^_k + Ga (b_1, or fb without delay)
    A[:nxi, :nxi] = Pa @ IMC
    B[:nxi] = -Pa @ M
    if d == 0:
        A[:nxi] += Ga @ Cc
        B[:nxi] += Ga @ Dc
    else:
        A[:nxi, nxi:nxi + n] += Ga
        for i in range(d - 1):
            A[nxi + i * n: nxi + (i + 1) * n, nxi + (i + 1) * n: nxi + (i + 2) * n] = np.eye(n)
        A[nxi + (d - 1) * n:] = Cc
        B[nxi + (d - 1) * n:] = Dc
    law = LinearFeedback(A, B, Cc, Dc, np.zeros((nxi + nb, ny)), n, n_s, "LQG")
    return LQGDesign(law, np.hstack([Kxi, Kb]), M, np.asarray(reg_poles), np.asarray(est_poles))


@dataclass(frozen=True, eq=False)
class LinearSchedule:
    """Linear laws switched along the motion: ``laws[i]`` from ``t_switch[i]`` on (the first from the start),
    all on the same signals and with the same states (so the state carries over at a switch: an estimate of
    the same error state, designed at another configuration)."""

    t_switch: np.ndarray
    laws: tuple

    def __post_init__(self) -> None:
        t = np.asarray(self.t_switch, float).reshape(-1)
        laws = tuple(self.laws)
        if t.size != len(laws) or t.size < 1 or np.any(np.diff(t) <= 0):
            raise ValueError("LinearSchedule needs one increasing switch time per law")
        first = laws[0]
        if any((lw.n, lw.n_s, lw.nz) != (first.n, first.n_s, first.nz) for lw in laws):
            raise ValueError("the laws of a LinearSchedule must have the same signals and states")
        object.__setattr__(self, "t_switch", t)
        object.__setattr__(self, "laws", laws)

    @property
    def n(self) -> int:
        """Joints."""
        return self.laws[0].n

    @property
    def n_s(self) -> int:
        """Strain-gauge signals."""
        return self.laws[0].n_s

    @property
    def nz(self) -> int:
        """Controller states."""
        return self.laws[0].nz

    @property
    def name(self) -> str:
        """What it is."""
        return self.laws[0].name

    @property
    def is_zero(self) -> bool:
        """True when no law adds anything."""
        return all(lw.is_zero for lw in self.laws)

    def index(self, t) -> np.ndarray:
        """The law in force at each time of ``t`` (int array)."""
        return np.clip(np.searchsorted(self.t_switch, np.asarray(t, float), side="right") - 1, 0, len(self.laws) - 1)

    def at(self, t: float) -> LinearFeedback:
        """The law in force at ``t``."""
        return self.laws[int(self.index(np.array([t]))[0])]

    def after(self, prefilter: LinearFeedback) -> "LinearSchedule":
        """Every law after the same prefilter (:meth:`LinearFeedback.after`)."""
        return LinearSchedule(self.t_switch, tuple(lw.after(prefilter) for lw in self.laws))

    def __repr__(self) -> str:
        return f"LinearSchedule({self.name!r}, {len(self.laws)} laws, states={self.nz})"


@dataclass(frozen=True, eq=False)
class ControlLaw:
    """What a controller gives the sampled loop: the Eq. (13) joint gain (``gain``: ``n``, ``at``, ``sample``),
    a linear part on the measured errors (``linear``; None: joint PD only) and whether the loop adds the
    declared joint friction at the desired velocity to the feedforward (``friction_feedforward``).

    It is itself a gain (``n``, ``at``, ``sample`` are the joint gain's), so code that only needs Eq. (13)'s
    gains uses it as it is."""

    gain: Any
    linear: LinearFeedback | LinearSchedule | None = None
    friction_feedforward: bool = False
    name: str = ""

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.gain.n)

    @property
    def Kp(self):
        """The joint gain's Kp (a constant gain's)."""
        return self.gain.Kp

    @property
    def Kd(self):
        """The joint gain's Kd (a constant gain's)."""
        return self.gain.Kd

    def at(self, t: float):
        """The joint gain's ``(Kp, Kd)`` at ``t``."""
        return self.gain.at(t)

    def sample(self, t_grid):
        """The joint gain's samples."""
        return self.gain.sample(t_grid)

    def __repr__(self) -> str:
        parts = [repr(self.gain)]
        if self.linear is not None:
            parts.append(repr(self.linear))
        if self.friction_feedforward:
            parts.append("friction feedforward")
        return f"ControlLaw({', '.join(parts)})"


@dataclass(frozen=True)
class LQGWeights:
    """Weights of :func:`lqg_schedule`: LQR on the joint errors (1/rad^2), the tip deflections from the plan
    (1/m^2, through the gauge rows of the ``"tip"`` signal) and the generalised velocities (s^2/rad^2), per N m^2
    of feedback torque (``r_torque``); the Kalman filter's process noise is a torque disturbance of standard
    deviation ``process_torque`` (N m) on every joint, and with ``disturbance_torque`` > 0 (N m per sample) a
    slowly varying joint torque is estimated and cancelled (:func:`tracking_lqg`)."""

    q_joint: float = 1e6
    q_tip: float = 1e8
    q_rate: float = 1.0
    r_torque: float = 100.0
    process_torque: float = 0.05
    disturbance_torque: float = 0.0


def lqg_at(model, theta, sample_period: float, delay: int, gauge_rows, weights: LQGWeights,
           measurement_std) -> LQGDesign:
    """:func:`tracking_lqg` on ``model`` linearised at rest at ``theta`` (Q at the static equilibrium),
    measuring the angles and the gauge rows (n_s, ne); ``measurement_std`` (n + n_s,) the noise standard
    deviation of each measured signal."""
    from .feedback import linearise, zoh_discretise

    n, N = model.n, model.N
    th = np.asarray(theta, float).reshape(n)
    x = np.zeros(2 * N)
    x[:N] = model.rest_state(th)
    dz = zoh_discretise(linearise(model, x, model.rest_torque(th)), float(sample_period))
    Gq = np.asarray(gauge_rows, float).reshape(-1, model.ne)
    n_s = Gq.shape[0]
    Cm = np.zeros((n + n_s, 2 * N))
    Cm[:n, :n] = np.eye(n)
    Cm[n:, n:N] = Gq
    T = np.zeros((n, 2 * N))
    T[:, n:N] = model.tip_matrix
    Qx = (weights.q_joint * Cm[:n].T @ Cm[:n] + weights.q_tip * T.T @ T
          + weights.q_rate * np.diag(np.r_[np.zeros(N), np.ones(N)]))
    W = weights.process_torque ** 2 * dz.B @ dz.B.T
    W = W + 1e-9 * np.max(np.abs(W)) * np.eye(2 * N)
    V = np.diag(np.asarray(measurement_std, float) ** 2)
    return tracking_lqg(dz.A, dz.B, Cm, delay, Qx, weights.r_torque * np.eye(n), W, V, n, n_s,
                        weights.disturbance_torque)


def lqg_schedule(model, times, thetas, sample_period: float, delay: int, gauge_rows, weights: LQGWeights,
                 measurement_std) -> LinearSchedule:
    """Tracking LQG scheduled along the motion: one :func:`lqg_at` per configuration ``thetas[i]`` (k, n), in
    force from ``times[i]`` (k,) on (the error state and the delay line carry over at a switch)."""
    designs = [lqg_at(model, th, sample_period, delay, gauge_rows, weights, measurement_std) for th in thetas]
    return LinearSchedule(np.asarray(times, float), tuple(d.law for d in designs))
