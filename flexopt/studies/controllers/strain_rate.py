"""``kind = "strain_rate"``: joint PD (Eq. 13) plus active damping from the strain gauges' rate."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from ...control import ConstantGain
from ...control.linear import ControlLaw, LinearFeedback, strain_rate_feedback
from ...diagnostics import OptionError
from ...simulation.options import SimulationOptions
from ..errors import MISSING, Issue
from ..specs import EnsembleKeys, NonNegList, NumberList, Pos
from . import law
from .base import ControllerSpec, register_controller

__all__ = ["StrainRateController"]

_DESIGNED: dict = {}  # build_law's memo of designs: (entry, loop, arm, plan samples) -> law


@register_controller
class StrainRateController(ControllerSpec, EnsembleKeys):
    """Eq. (13) plus u_i += Ks_i r_i: r_i the filtered rate of link i's gauge error s_d - s_m (active damping
    on top of the backward-recursion feedforward); optional joint integral action and friction feedforward.

    With ``design = true`` the gains are designed for each plan over the declared ensemble (``ranges``,
    ``rule``) under the declared loop (:func:`~flexopt.planners.robust.design_law`): Kp = s x ``Kp`` for s in
    ``kp_scales``, Kd_2 in ``kd2_values`` (Kd_1 = ``Kd[0]``), Ks = k (every link) for k in ``ks_values``;
    the candidate with the least mean residual among those stable on every plant with the joints settled
    within ``joint_tol``."""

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
    design: bool = False
    """Design Kp, Kd_2 and Ks over the ensemble for each plan (see the class docstring)."""
    kp_scales: list[Pos] = Field(default_factory=lambda: [0.05, 0.1, 0.2], min_length=1, max_length=16)
    """Design candidates: factors on Kp."""
    kd2_values: list[Pos] = Field(default_factory=lambda: [0.01, 0.03], min_length=1, max_length=16)
    """Design candidates: the last joint's Kd (N m s/rad; the others keep ``Kd``).  On the testbed loop a larger
    Kd_2 feeds the 2000-count encoder's rounding back as torque noise, which the ensemble's mean residual does not
    weigh enough: the nominal-plant residual grows with it (bench/testbed_bench.py)."""
    ks_values: list[float] = Field(default_factory=lambda: [0.02, 0.05, 0.1], min_length=1, max_length=16)
    """Design candidates: Ks on every link."""
    joint_tol: Pos = 0.01
    """Design: the largest joint error at t_f + 2 s a candidate may leave on an ensemble plant (rad)."""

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
        Kp = np.asarray(paper.Kp if self.Kp is None else self.Kp, float)
        Kd = np.asarray(paper.Kd if self.Kd is None else self.Kd, float)
        if not self.design:
            return self._law(Kp, Kd, np.asarray(self.Ks, float), options, n)
        from ...planners.robust import design_law

        t = np.linspace(float(source.t0), float(source.tf), 65)
        d = source.desired(t)
        key = (self.model_dump_json(exclude={"name", "runs"}), repr(options), repr(model.arm),
               np.asarray(d.theta, float).tobytes(), np.asarray(d.u_ff, float).tobytes())
        if key in _DESIGNED:  # the same plan in another task of this process (scenarios, robustness chunks)
            return _DESIGNED[key]
        cands, labels = [], []
        for s in self.kp_scales:
            for kd2 in self.kd2_values:
                for ks in self.ks_values:
                    kd = Kd.copy()
                    kd[-1] = kd2
                    cands.append(self._law(Kp * s, kd, np.full(n, float(ks)), options, n))
                    labels.append(f"Kp x{s:g}, Kd_n {kd2:g}, Ks {ks:g}")
        designed = design_law(model, source, self.ensemble(), options, cands, labels, float(self.joint_tol)).law
        if len(_DESIGNED) > 64:
            _DESIGNED.clear()
        _DESIGNED[key] = designed
        return designed

    def _law(self, Kp, Kd, Ks, options, n: int) -> ControlLaw:
        lin: LinearFeedback = strain_rate_feedback(Ks, options.sample_period, n, n, float(self.filter_hz))
        lin = law.with_integral(lin, self.Ki, options.sample_period, n)
        return ControlLaw(ConstantGain(Kp, Kd), lin, bool(self.friction_compensation), "strain-rate")

    def check(self, study, n: int) -> list[Issue]:
        """Ks is required (one per joint) unless designed; the gains one per joint; the ensemble's rules."""
        issues = []
        if self.Ks is None and not self.design:
            issues.append(Issue("Ks", "required: one strain-rate gain per joint", MISSING, f"{n} numbers"))
        for g in ("Kp", "Kd", "Ks", "Ki"):
            v = getattr(self, g)
            if v is not None and len(v) != n:
                issues.append(Issue(g, f"has {len(v)} entries but the arm has {n} joints", v, f"{n} gains"))
        if (self.Kp is None or self.Kd is None) and n != 2:
            issues.append(Issue("Kp", f"required: the paper's default gains are for 2 joints, this arm has {n}",
                                MISSING, f"{n} gains"))
        return issues + self.ensemble_issues()
