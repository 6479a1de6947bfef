"""``kind = "scheduled"``: Eq. (13) with K = k(t)[I, ratio I] from frozen-time stability (Figs. 4, 25)."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from ...control import ScheduledGain, schedule_gain
from ..specs import Pos
from .base import ControllerSpec, register_controller, register_gain_form

__all__ = ["ScheduledController"]


@register_controller
class ScheduledController(ControllerSpec):
    """Eq. (13) with K = k(t)[I, ratio I], k(t) from frozen-time stability (Figs. 4, 25).

    In the Table-1 model it needs a short period (sample_period <= ~0.15 ms; 2 J_hub,2 / K_theta'2).
    """

    kind: Literal["scheduled"]
    ratio: Pos = 0.5
    margin: Pos | None = None

    def build(self, model, source, sample_period: float | None):
        """:func:`~flexopt.control.schedule_gain` along the desired source, for the controller's zero-order hold."""
        kw: dict[str, Any] = {"ratio": float(self.ratio), "sample_period": sample_period}
        if self.margin is not None:
            kw["margin"] = float(self.margin)
        return schedule_gain(model, source, **kw)


def _rates(gain: ScheduledGain, t: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The steepest segment of k(t) (constant bounds; 0 for a one-point schedule)."""
    if len(gain.t) < 2:
        z = np.zeros((t.size, n))
        return z, z.copy()
    slope = float(np.max(np.abs(np.diff(gain.k) / np.diff(gain.t))))
    return np.full((t.size, n), slope), np.full((t.size, n), gain.ratio * slope)


register_gain_form("scheduled", ScheduledGain,
                   to_data=lambda g: {"t": g.t.tolist(), "k": g.k.tolist(), "ratio": g.ratio, "n": g.n,
                                      "sample_period": g.sample_period},
                   from_data=lambda d: ScheduledGain(np.asarray(d["t"], float), np.asarray(d["k"], float),
                                                     ratio=float(d["ratio"]), n=int(d["n"]),
                                                     sample_period=d["sample_period"] if "sample_period" in d
                                                     else None),
                   rates=_rates)
