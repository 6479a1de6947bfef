"""How a :class:`~flexopt.control.linear.ControlLaw` (joint gain + linear part on the measured errors +
friction feedforward) is stored in a run's export record: the kinds that give one (``lqg``,
``strain_rate``) import this module, which registers its gain form once."""

from __future__ import annotations

import numpy as np

from ...control.linear import ControlLaw, LinearFeedback, LinearSchedule, joint_integral
from .base import gain_from_data, gain_rates, gain_to_data, register_gain_form

__all__ = ["with_integral", "law_to_data", "law_from_data"]


def with_integral(linear, Ki, sample_period: float, n: int):
    """``linear`` (LinearFeedback or LinearSchedule) plus joint integral action Ki (None: unchanged)."""
    if Ki is None or not np.any(np.asarray(Ki, float)):
        return linear
    integ = joint_integral(np.asarray(Ki, float), sample_period, n, linear.n_s)
    if isinstance(linear, LinearSchedule):
        return LinearSchedule(linear.t_switch, tuple(lw.parallel(integ) for lw in linear.laws))
    return linear.parallel(integ)


def law_to_data(law: ControlLaw) -> dict:
    """Plain data of a ControlLaw: the joint gain's form, the linear law(s), the friction flag."""
    lin = law.linear
    if lin is None:
        linear = None
    elif isinstance(lin, LinearSchedule):
        linear = {"t_switch": lin.t_switch.tolist(), "laws": [lw.as_data() for lw in lin.laws]}
    else:
        linear = {"t_switch": [0.0], "laws": [lin.as_data()]}
    return {"gain": gain_to_data(law.gain), "linear": linear, "friction_feedforward": law.friction_feedforward,
            "name": law.name}


def law_from_data(d: dict) -> ControlLaw:
    """Inverse of :func:`law_to_data`."""
    lin = d["linear"]
    linear = None if lin is None else LinearSchedule(np.asarray(lin["t_switch"], float),
                                                     tuple(LinearFeedback.from_data(x) for x in lin["laws"]))
    return ControlLaw(gain_from_data(d["gain"]), linear, bool(d["friction_feedforward"]), str(d["name"]))


register_gain_form("control_law", ControlLaw, to_data=law_to_data, from_data=law_from_data,
                   rates=lambda law, t, n: gain_rates(law.gain, t, n))
