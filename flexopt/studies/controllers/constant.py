"""``kind = "constant"``: Eq. (13) with constant diagonal gains (the paper's experiment, Sec. 4.3)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from ...control import ConstantGain
from ..errors import MISSING, Issue
from ..specs import NonNegList
from .base import ControllerSpec, register_controller, register_gain_form

__all__ = ["ConstantController"]


@register_controller
class ConstantController(ControllerSpec):
    """Eq. (13) with constant diagonal gains (default: the paper's experiment, 13/0.2 and 10/0.2)."""

    kind: Literal["constant"]
    Kp: NonNegList = None
    Kd: NonNegList = None

    def build(self, model, source, sample_period: float | None):
        """The :class:`~flexopt.control.ConstantGain` (the paper's for each gain not given)."""
        paper = ConstantGain.paper()
        if self.Kp is None and self.Kd is None:
            return paper
        return ConstantGain(np.asarray(paper.Kp if self.Kp is None else self.Kp, float),
                            np.asarray(paper.Kd if self.Kd is None else self.Kd, float))

    def check(self, study, n: int) -> list[Issue]:
        """One gain per joint; the paper's default gains only for a 2-joint arm."""
        issues = []
        for g in ("Kp", "Kd"):
            v = getattr(self, g)
            if v is None and n != 2:
                issues.append(Issue(g, f"required: the paper's default gains are for 2 joints, this arm has {n}",
                                    MISSING, f"{n} gains"))
            elif v is not None and len(v) != n:
                issues.append(Issue(g, f"has {len(v)} entries but the arm has {n} joints", v, f"{n} gains"))
        return issues


register_gain_form("constant", ConstantGain,
                   to_data=lambda g: {"Kp": g.Kp.tolist(), "Kd": g.Kd.tolist()},
                   from_data=lambda d: ConstantGain(np.asarray(d["Kp"], float), np.asarray(d["Kd"], float)),
                   rates=lambda g, t, n: (np.zeros((t.size, n)), np.zeros((t.size, n))))
