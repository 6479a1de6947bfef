"""Desired sources for the closed loop: the paper's method and two baselines (Sec. 1, Sec. 4.2).

A *desired source* has ``t0``, ``tf`` and ``desired(t) -> DesiredMotion``
(joint motion, elastic motion and feedforward on a time grid); the closed
loop adds the same joint PD of Eq. (13) to each.

* :func:`method_desired`: the paper's backward recursion (Eq. 11-12) and
  the feedforward of Eq. (10) along it; returns the control layer's
  :class:`~flexopt.control.recursion.RecursionResult`.
* :func:`rigid_desired`: rigid computed torque, Eq. (10) with Q_d = 0
  (the "rigid" feedforward of the input-shaping literature, ref. [15]).
* :func:`shaped_desired`: a ZV/ZVD/EI input-shaped quintic tuned to the first
  locked mode at Theta_f, finishing at the same t_f, with the rigid computed
  torque (refs. [4], [15]; the shapers of :data:`~flexopt.trajectories.shaping.SHAPERS`).

Roles.  A desired source is built from a planned joint trajectory by one of
two rules, :data:`DESIRED_SOURCES` (``role -> builder``): a ``"method"``
goes through the backward recursion and Eq. (10), a ``"baseline"`` gets the
rigid computed torque.  :func:`desired_source` applies the rule of a role;
the study layer's planner registry and :data:`PLANNERS` below both use it.

The ``*_planner`` functions are the same with the signature
``planner(model, theta0, thetaf, tf)`` used by
:func:`flexopt.simulation.sweep.closed_loop_sweep` (module-level, so they
pickle for process pools).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..control.feedforward import rigid_computed_torque
from ..control.recursion import DesiredMotion, RecursionResult, backward_recursion
from ..model.dynamics import ArmModel
from ..trajectories import JointTrajectory, quintic, shaped_quintic
from ..trajectories.shaping import SHAPERS, Shaper, design_shaper
from .roles import ROLES

__all__ = [
    "RigidDesired",
    "make_shaper",
    "method_desired",
    "rigid_desired",
    "shaped_desired",
    "method_planner",
    "rigid_planner",
    "shaped_planner",
    "desired_source",
    "DESIRED_SOURCES",
    "ROLES",
    "SHAPERS",
    "PLANNERS",
]

@dataclass(frozen=True, eq=False)
class RigidDesired:
    """Desired source with Q_d = 0 and the rigid computed torque (Eq. 10 with Q_d = 0) as feedforward.

    Attributes
    ----------
    model : ArmModel
        Model used for the computed torque.
    trajectory : JointTrajectory
        Desired joint motion.
    name : str
        Label ("rigid", "ZVD-shaped", ...).
    shaper : Shaper or None
        The input shaper when the trajectory is shaped.
    """

    model: ArmModel = field(repr=False)
    trajectory: JointTrajectory
    name: str = "rigid"
    shaper: Shaper | None = None

    status = "success"
    message = "rigid computed torque (no elastic plan)"
    ok = True
    e2 = None  # no desired elastic initial state
    peak_deflection_ratio = 0.0

    @property
    def t0(self) -> float:
        """Start of the motion (s)."""
        return self.trajectory.t0

    @property
    def tf(self) -> float:
        """End of the motion (s)."""
        return self.trajectory.tf

    def desired(self, t) -> DesiredMotion:
        """Theta_d, its derivatives and u_ff = M_rr(Theta_d) Theta_d'' + h_r(Theta_d, Theta_d'); Q_d = 0."""
        t_arr = np.asarray(t, dtype=np.float64)
        if t_arr.ndim > 1:
            raise ValueError(f"t must be a scalar or 1-D, got shape {t_arr.shape}")
        tt = np.atleast_1d(t_arr)
        s = self.trajectory.evaluate(tt)
        u = rigid_computed_torque(self.model, self.trajectory, tt)
        z = np.zeros((tt.size, self.model.ne))
        if t_arr.ndim == 0:
            return DesiredMotion(t_arr.copy(), s.theta[0], s.dtheta[0], s.ddtheta[0], z[0], z[0], z[0], u[0])
        return DesiredMotion(tt.copy(), s.theta, s.dtheta, s.ddtheta, z, z.copy(), z.copy(), u)


def method_desired(model: ArmModel, trajectory: JointTrajectory, rtol: float = 1e-8,
                   atol: float = 1e-10) -> RecursionResult:
    """The paper's desired source: backward recursion (Eq. 11-12) along ``trajectory``."""
    return backward_recursion(model, trajectory, rtol=rtol, atol=atol)


def rigid_desired(model: ArmModel, trajectory: JointTrajectory) -> RigidDesired:
    """Rigid computed-torque baseline along ``trajectory`` (Q_d = 0)."""
    return RigidDesired(model, trajectory, name="rigid")


def make_shaper(model: ArmModel, thetaf, kind: str = "zvd", **options) -> Shaper:
    """ZV, ZVD or EI shaper (:data:`~flexopt.trajectories.shaping.SHAPERS`) tuned to the first locked
    linearised mode at Theta_f (undamped design); ``options``: the kind's own (EI: ``v_tol``, default 0.05)."""
    omega = float(model.locked_frequencies(np.asarray(thetaf, float))[0])
    return design_shaper(kind, omega, **options)


def shaped_desired(model: ArmModel, theta0, thetaf, tf: float, kind: str = "zvd",
                   t0: float = 0.0, **options) -> RigidDesired:
    """Input-shaped quintic (ZV/ZVD/EI on the first locked mode at Theta_f) ending at ``tf``,
    with rigid computed torque; ``options`` go to the shaper (EI: ``v_tol``).  Raises ValueError
    when the shaper is longer than the motion."""
    shaper = make_shaper(model, thetaf, kind, **options)
    traj = shaped_quintic(theta0, thetaf, tf, shaper, t0=t0)
    return RigidDesired(model, traj, name=f"{shaper.name}-shaped", shaper=shaper)


# ---------------------------------------------------------------------------- roles
def _baseline_desired(model: ArmModel, trajectory: JointTrajectory, rtol: float = 1e-8,
                      atol: float = 1e-10) -> RigidDesired:
    return rigid_desired(model, trajectory)


DESIRED_SOURCES = dict(zip(ROLES, (method_desired, _baseline_desired), strict=True))
"""``role -> builder(model, trajectory, rtol, atol)``: how a planned joint trajectory becomes a desired source
(one builder per role of :data:`~flexopt.simulation.roles.ROLES`, in its order)."""


def desired_source(role: str, model: ArmModel, trajectory: JointTrajectory, rtol: float = 1e-8,
                   atol: float = 1e-10):
    """The desired source of ``trajectory`` for a planner of ``role`` (see :data:`DESIRED_SOURCES`)."""
    if role not in DESIRED_SOURCES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    return DESIRED_SOURCES[role](model, trajectory, rtol=rtol, atol=atol)


# ---------------------------------------------------------------------------- planners
def method_planner(model: ArmModel, theta0, thetaf, tf: float):
    """Quintic (Sec. 3.2) + backward recursion: the paper's method for slow motion."""
    return desired_source("method", model, quintic(theta0, thetaf, tf))


def rigid_planner(model: ArmModel, theta0, thetaf, tf: float):
    """Quintic + rigid computed torque."""
    return desired_source("baseline", model, quintic(theta0, thetaf, tf))


def shaped_planner(model: ArmModel, theta0, thetaf, tf: float):
    """ZVD-shaped quintic + rigid computed torque."""
    return shaped_desired(model, theta0, thetaf, tf, kind="zvd")


PLANNERS = {"method": method_planner, "rigid": rigid_planner, "zvd": shaped_planner}
