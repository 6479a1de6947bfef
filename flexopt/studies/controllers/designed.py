"""``kind = "designed"``: constant Eq. (13) gains designed for each plan over an ensemble of plants."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import model_validator

from ...control import ConstantGain
from ...diagnostics import OptionError
from ...simulation.options import SimulationOptions
from ..specs import EnsembleKeys, GainDesignKeys, Pos, PosList, option_error
from .base import ControllerSpec, register_controller

__all__ = ["DesignedController"]

_DESIGNED: dict = {}  # DesignedController.build's memo: (entry, period, arm, plan samples) -> gain


@register_controller
class DesignedController(ControllerSpec, EnsembleKeys, GainDesignKeys):
    """Eq. (13) with constant gains chosen for each plan by :func:`~flexopt.planners.robust.design_gains`:
    the least mean residual over the declared ensemble, Kd inside the sampled-loop bound, the joints
    settled within ``joint_tol``; ``Kp`` is the base the ``kp_scales`` multiply (default: the paper's)."""

    kind: Literal["designed"]
    Kp: PosList = None
    window: Pos = 2.0
    """Residual window after t_f (s) of the candidates' runs."""

    @model_validator(mode="after")
    def _ensemble_rules(self):
        try:
            self.ensemble()
        except OptionError as exc:
            raise option_error(exc, {exc.option: f"ranges.{exc.option}"} if exc.option in self.ranges
                               else None) from None
        return self

    def base_Kp(self) -> np.ndarray:
        """The Kp the candidates scale (``Kp``, default the paper's)."""
        return np.asarray(ConstantGain.paper().Kp if self.Kp is None else self.Kp, float)

    def build_for_plan(self, model, source, sample_period: float | None, planned_gain: dict | None = None):
        """The gains the plan was shaped for when it records a design of this controller's signature
        (a robust entry with ``gains = "design"`` and the same keys), else :meth:`build`."""
        design = planned_gain["design"] if planned_gain and "design" in planned_gain else None
        if design is not None and design == self.design_signature(self.base_Kp(), self.window):
            return ConstantGain(np.asarray(planned_gain["Kp"], float), np.asarray(planned_gain["Kd"], float))
        return self.build(model, source, sample_period)

    def build(self, model, source, sample_period: float | None):
        """The designed :class:`~flexopt.control.ConstantGain` for this plan (needs a sampled controller)."""
        from ...planners.robust import design_gains

        if sample_period is None:
            raise OptionError("sample_period", "a designed controller bounds Kd by the sampled loop: "
                              "set simulation.sample_period or the controller's sample_period")
        t = np.linspace(float(source.t0), float(source.tf), 65)
        d = source.desired(t)
        key = (self.model_dump_json(exclude={"name", "runs"}), float(sample_period), repr(model.arm),
               np.asarray(d.theta, float).tobytes(), np.asarray(d.u_ff, float).tobytes())
        if key in _DESIGNED:  # the same plan in another task of this process (robustness chunks, scenarios)
            return _DESIGNED[key]
        base = ConstantGain(self.base_Kp(), ConstantGain.paper().Kd)
        opts = SimulationOptions(sample_period=sample_period, t_after=self.window)
        gain = design_gains(model, source, self.ensemble(), opts, base=base, **self.design_kwargs()).gain
        if len(_DESIGNED) > 64:
            _DESIGNED.clear()
        _DESIGNED[key] = gain
        return gain
