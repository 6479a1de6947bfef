"""``kind = "lqg"``: tracking LQG about the planned motion, from the encoders and the strain gauges.

The backward recursion gives the desired elastic state Q_d(t), so the whole desired state
x_d = (Theta_d, Q_d, Theta_d', Q_d') is known along the plan: u = u_ff - K (x^ - x_d), a discrete LQR on the
error state with the commands still in the loop's delay line, and a steady-state Kalman filter of the error
state from the measured angles and gauge signals (:func:`~flexopt.control.linear.lqg_schedule`), designed on
the planning model linearised at rest at ``segments`` configurations along the plan and switched along it.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from ...control import ConstantGain
from ...control.linear import ControlLaw, LQGWeights, lqg_schedule
from ...diagnostics import OptionError
from ...simulation.options import SimulationOptions
from ..errors import Issue
from ..specs import NonNegList, Pos
from . import law
from .base import ControllerSpec, register_controller

__all__ = ["LQGController"]

_DEFAULT = LQGWeights(q_joint=1e7, q_tip=1e8, q_rate=1.0, r_torque=1e3, process_torque=0.01)


@register_controller
class LQGController(ControllerSpec):
    """Tracking LQG about the planned motion (the full-state feedback of the paper's ref. [9]) from the
    loop's encoders and strain gauges; weights per rad^2 of joint error, m^2 of tip deflection, (rad/s)^2 of
    generalised velocity and (N m)^2 of feedback torque; optional joint integral action; friction feedforward
    from the loop's declared friction."""

    kind: Literal["lqg"]
    q_joint: Pos = _DEFAULT.q_joint
    """LQR weight on the joint errors (1/rad^2)."""
    q_tip: Pos = _DEFAULT.q_tip
    """LQR weight on the tip deflections from the plan (1/m^2)."""
    q_rate: Pos = _DEFAULT.q_rate
    """LQR weight on the generalised velocities (s^2/rad^2)."""
    r_torque: Pos = _DEFAULT.r_torque
    """LQR weight on the feedback torque (1/(N m)^2)."""
    process_torque: Pos = _DEFAULT.process_torque
    """Kalman filter: standard deviation of the torque disturbance on each joint (N m)."""
    disturbance_torque: Annotated[float, Field(ge=0)] = _DEFAULT.disturbance_torque
    """Kalman filter: random-walk step (N m per sample) of an estimated and cancelled joint torque disturbance
    (the feedforward's error on a plant unlike the model, the friction); 0: none."""
    segments: Annotated[int, Field(ge=1, le=64)] = 8
    """Designs along the motion (each at the plan's configuration mid-segment; the last holds after t_f)."""
    Ki: NonNegList = None
    """Joint integral gains (N m/(rad s)); default none."""
    friction_compensation: bool = True
    """Add the loop's declared joint friction at the desired velocity to the feedforward."""

    def weights(self) -> LQGWeights:
        """The declared weights."""
        return LQGWeights(float(self.q_joint), float(self.q_tip), float(self.q_rate), float(self.r_torque),
                          float(self.process_torque), float(self.disturbance_torque))

    def build(self, model, source, sample_period: float | None):
        """Needs the loop's gauges: see :meth:`build_law` (here: the loop of this period with no gauges, an
        error)."""
        return self.build_law(model, source, SimulationOptions(sample_period=sample_period))

    def build_law(self, model, source, options, planned_gain: dict | None = None) -> ControlLaw:
        """The scheduled tracking LQG of this plan on the declared loop."""
        if options.sample_period is None:
            raise OptionError("sample_period", "an LQG controller is sampled: set simulation.sample_period")
        if options.gauges is None:
            raise OptionError("gauges", "an LQG controller estimates the elastic state from the strain gauges: "
                              "declare [simulation.gauges] or loop = \"testbed\"")
        n = model.n
        t0, tf = float(source.t0), float(source.tf)
        k = int(self.segments)
        ts = t0 + (tf - t0) * np.arange(k) / k
        mid = np.minimum(ts + 0.5 * (tf - t0) / k, tf) if k > 1 else np.array([tf])
        ts = np.append(ts, tf) if k > 1 else ts
        mid = np.append(mid, tf) if k > 1 else mid
        thetas = np.asarray(source.desired(mid).theta, float).reshape(mid.size, n)
        lin = lqg_schedule(model, ts, thetas, options.sample_period, options.delay_samples,
                           model.gauge_matrix(options.gauges.signal), self.weights(), options.measurement_std(n))
        lin = law.with_integral(lin, self.Ki, options.sample_period, n)
        return ControlLaw(ConstantGain(np.zeros(n), np.zeros(n)), lin, bool(self.friction_compensation), "LQG")

    def check(self, study, n: int) -> list[Issue]:
        """One integral gain per joint."""
        if self.Ki is not None and len(self.Ki) != n:
            return [Issue("Ki", f"has {len(self.Ki)} entries but the arm has {n} joints", self.Ki, f"{n} gains")]
        return []
