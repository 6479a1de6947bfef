"""``kind = "strain_rate"``: joint PD (Eq. 13) plus active damping from the strain gauges' rate."""

from __future__ import annotations

from typing import Literal

import numpy as np

from ...control import ConstantGain
from ...control.linear import ControlLaw, LinearFeedback, strain_rate_feedback
from ...diagnostics import OptionError
from ...simulation.closed_loop import SimulationOptions
from ..errors import MISSING, Issue
from ..specs import NonNegList, NumberList, Pos
from . import law
from .base import ControllerSpec, register_controller

__all__ = ["StrainRateController"]


@register_controller
class StrainRateController(ControllerSpec):
    """Eq. (13) plus u_i += Ks_i r_i: r_i the filtered rate of link i's gauge error s_d - s_m (active damping
    on top of the backward-recursion feedforward); optional joint integral action and friction feedforward."""

    kind: Literal["strain_rate"]
    Kp: NonNegList = None
    """Joint stiffness gains (N m/rad); default the paper's."""
    Kd: NonNegList = None
    """Joint velocity gains (N m s/rad); default the paper's."""
    Ks: NumberList = None
    """Strain-rate gain per joint, from its link's gauge (N m s per gauge unit), either sign."""
    filter_hz: Pos = 20.0
    """Cutoff of the first-order filter on the gauge rate (Hz)."""
    Ki: NonNegList = None
    """Joint integral gains (N m/(rad s)); default none."""
    friction_compensation: bool = True
    """Add the loop's declared joint friction at the desired velocity to the feedforward."""

    def build(self, model, source, sample_period: float | None):
        """Needs the loop's gauges: see :meth:`build_law`."""
        return self.build_law(model, source, SimulationOptions(sample_period=sample_period))

    def build_law(self, model, source, options, planned_gain: dict | None = None) -> ControlLaw:
        """Joint PD + strain-rate damping (+ integral) on the declared loop."""
        if options.sample_period is None or options.gauges is None:
            raise OptionError("gauges", "a strain_rate controller reads the strain gauges of a sampled loop: "
                              "declare [simulation.gauges] or loop = \"testbed\"")
        n = model.n
        paper = ConstantGain.paper()
        gain = ConstantGain(np.asarray(paper.Kp if self.Kp is None else self.Kp, float),
                            np.asarray(paper.Kd if self.Kd is None else self.Kd, float))
        lin: LinearFeedback = strain_rate_feedback(np.asarray(self.Ks, float), options.sample_period, n, n,
                                                   float(self.filter_hz))
        lin = law.with_integral(lin, self.Ki, options.sample_period, n)
        return ControlLaw(gain, lin, bool(self.friction_compensation), "strain-rate")

    def check(self, study, n: int) -> list[Issue]:
        """Ks is required (one per joint); the gains one per joint."""
        issues = []
        if self.Ks is None:
            issues.append(Issue("Ks", "required: one strain-rate gain per joint", MISSING, f"{n} numbers"))
        for g in ("Kp", "Kd", "Ks", "Ki"):
            v = getattr(self, g)
            if v is not None and len(v) != n:
                issues.append(Issue(g, f"has {len(v)} entries but the arm has {n} joints", v, f"{n} gains"))
        if (self.Kp is None or self.Kd is None) and n != 2:
            issues.append(Issue("Kp", f"required: the paper's default gains are for 2 joints, this arm has {n}",
                                MISSING, f"{n} gains"))
        return issues
