"""Controller kinds of the study layer: one module per kind, each registered once (see :mod:`.base`).

=============  ==================================================================
kind           module
=============  ==================================================================
``constant``   :mod:`.constant` (Eq. 13 with constant gains, Sec. 4.3)
``scheduled``  :mod:`.scheduled` (k(t) from frozen-time stability, Figs. 4, 25)
``designed``   :mod:`.designed` (constant gains designed over an ensemble per plan)
``strain_rate`` :mod:`.strain_rate` (joint PD + active damping from the gauges' rate)
``lqg``        :mod:`.lqg` (tracking LQG about the plan from encoders and gauges)
=============  ==================================================================

A new kind is one module with one :func:`register_controller` class (and, when its gain is a new class,
one :func:`register_gain_form`), imported here or anywhere before the study is read.
"""

from .base import (DEFAULT_KIND, ControllerEntry, ControllerSpec, Gain, GainForm, controller_class,
                   controller_from_data, controller_kinds, gain_from_data, gain_rates, gain_to_data,
                   register_controller, register_gain_form)
from . import constant, scheduled, designed, strain_rate, lqg  # noqa: E402,F401  (registration order = docs order)
from .constant import ConstantController
from .designed import DesignedController
from .lqg import LQGController
from .strain_rate import StrainRateController
from .scheduled import ScheduledController

__all__ = ["DEFAULT_KIND", "ControllerEntry", "ControllerSpec", "Gain", "GainForm", "controller_class",
           "controller_from_data", "controller_kinds", "gain_from_data", "gain_rates", "gain_to_data",
           "register_controller", "register_gain_form", "ConstantController", "ScheduledController",
           "DesignedController", "LQGController", "StrainRateController"]
