"""Warnings and option errors as values, shared by every layer (it imports nothing from flexopt).

A warning is a :class:`WarningRecord` ``(code, value, threshold, text)``:
``code`` is one of :data:`WARNING_CODES` (declared here, once), ``value`` and
``threshold`` are the numbers that triggered it (e.g. a peak tip deflection of
0.157 link lengths against the 0.10 validity threshold), ``text`` is the
sentence a person reads.  Tables store the codes and the value columns;
reports read those, never the text.

An :class:`OptionError` is the ``ValueError`` a domain constructor raises for a
bad option (``SimulationOptions``, ``Perturbation``): it names the option, so
the study schema can report the rule at the right key path without declaring
the rule a second time.

>>> w = WarningRecord(DEFLECTION_DESIRED, 0.157, 0.10, "desired tip deflection reaches 0.157 of the link length")
>>> w.code, w.exceeds
('deflection_desired', True)
>>> join_codes([w])
'deflection_desired'
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

__all__ = [
    "WarningCode", "WarningRecord", "OptionError", "WARNING_CODES", "join_codes", "join_text", "split_codes",
    "DEFLECTION_DESIRED", "DEFLECTION_SIMULATED", "STOPPED_BEFORE_TF", "STOPPED_BEFORE_END", "TORQUE_SATURATED",
    "SAMPLED_LOOP_UNSTABLE", "ZOH_GAIN_BOUND", "BLOW_UP", "INTEGRATOR_FAILED", "SOURCE_FAILED", "NOT_CONVERGED",
    "RECURSION_DIVERGED", "RECURSION_FAILED", "LIMITS_VIOLATED", "NOT_REST_TO_REST", "TF_AT_BOUND",
    "ANGLES_IN_DEGREES", "EXPENSIVE_OPTIMIZER", "TF_BELOW_FIRST_PERIOD", "RESIDUAL_WINDOW_SHORT",
]


@dataclass(frozen=True)
class WarningCode:
    """A declared warning: its ``code``, a short ``tag`` for table flags, and what it means.

    ``value`` and ``threshold`` describe the numbers its records carry.
    """

    code: str
    tag: str
    description: str
    value: str = ""
    threshold: str = ""


WARNING_CODES: dict[str, WarningCode] = {}
"""Every warning code, in report order (``code -> WarningCode``)."""


def _declare(code: str, tag: str, description: str, value: str = "", threshold: str = "") -> str:
    WARNING_CODES[code] = WarningCode(code, tag, description, value, threshold)
    return code


DEFLECTION_DESIRED = _declare("deflection_desired", "% L",
                              "the desired tip deflection leaves the small-deflection model",
                              "peak |w_i(L_i)| / L_i along the desired motion", "validity threshold")
DEFLECTION_SIMULATED = _declare("deflection_simulated", "% L",
                                "the simulated tip deflection leaves the small-deflection model",
                                "peak |w_i(L_i)| / L_i along the simulated motion", "validity threshold")
STOPPED_BEFORE_TF = _declare("stopped_before_tf", "stopped", "the run stopped before t_f", "last time reached (s)",
                             "t_f (s)")
STOPPED_BEFORE_END = _declare("stopped_before_end", "stopped", "the run stopped before t_f + t_after",
                              "last time reached (s)", "t_f + t_after (s)")
TORQUE_SATURATED = _declare("torque_saturated", "u sat.", "the joint torque hit its saturation",
                            "saturated joint samples")
SAMPLED_LOOP_UNSTABLE = _declare("sampled_loop_unstable", "ρ ≥ 1", "the linearised sampled closed loop is unstable",
                                 "largest spectral radius", "1")
ZOH_GAIN_BOUND = _declare("zoh_gain_bound", "T_s bound", "the velocity gain exceeds the zero-order-hold bound 2 J/Ts",
                          "largest Kd / (2 J / Ts)", "1")
BLOW_UP = _declare("blow_up", "blow-up", "the closed loop blew up", "time of the blow-up (s)", "max |x|")
INTEGRATOR_FAILED = _declare("integrator_failed", "integrator", "the plant integrator failed", "time (s)")
SOURCE_FAILED = _declare("source_failed", "no plan", "the desired source is not usable; nothing was simulated")
NOT_CONVERGED = _declare("not_converged", "no conv.", "the planner's optimiser did not converge", "iterations")
RECURSION_DIVERGED = _declare("recursion_diverged", "diverged", "the backward recursion diverged (Remark 2)")
RECURSION_FAILED = _declare("recursion_failed", "recursion", "the backward recursion failed")
LIMITS_VIOLATED = _declare("limits_violated", "limits", "the plan leaves a path constraint on the fine-grid check",
                           "largest relative violation", "tolerated relative violation")
NOT_REST_TO_REST = _declare("not_rest_to_rest", "J > tol", "the re-run of the plan is not rest-to-rest",
                            "J (Eq. 14) by backward recursion", "J tolerance")
TF_AT_BOUND = _declare("tf_at_bound", "t_f bound", "the minimum t_f lies on a bound of its search range",
                       "t_f (s)", "bound (s)")
# study-file sanity checks (``flexopt validate``: warnings, the study still runs)
ANGLES_IN_DEGREES = _declare("angles_in_degrees", "degrees?", "joint angles beyond a full turn: degrees where radians "
                             "are expected", "largest |angle| (rad)", "2 pi (rad)")
EXPENSIVE_OPTIMIZER = _declare("expensive_optimizer", "slow plan", "a Nelder-Mead plan expected to need many "
                               "recursions; least squares minimises the same J far cheaper",
                               "estimated recursions", "recursions")
TF_BELOW_FIRST_PERIOD = _declare("tf_below_first_period", "t_f < T1", "t_f is shorter than the arm's first "
                                 "clamped-mode period", "t_f (s)", "first period (s)")
RESIDUAL_WINDOW_SHORT = _declare("residual_window_short", "window", "the residual window after t_f is shorter than "
                                 "the arm's first clamped-mode period", "t_after (s)", "first period (s)")


@dataclass(frozen=True)
class WarningRecord:
    """One warning: ``code`` (a key of :data:`WARNING_CODES`), the ``value`` and ``threshold`` behind it, ``text``."""

    code: str
    value: float | None = None
    threshold: float | None = None
    text: str = ""

    def __post_init__(self) -> None:
        if self.code not in WARNING_CODES:
            raise ValueError(f"unknown warning code {self.code!r}; declared codes: {', '.join(WARNING_CODES)}")
        for name in ("value", "threshold"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, float(v))

    @property
    def exceeds(self) -> bool:
        """True when both numbers are known and ``value >= threshold``."""
        return self.value is not None and self.threshold is not None and self.value >= self.threshold

    def as_dict(self) -> dict:
        """Plain data (JSON): ``{"code", "value", "threshold", "text"}``."""
        return {"code": self.code, "value": self.value, "threshold": self.threshold, "text": self.text}

    @classmethod
    def from_dict(cls, d: dict) -> "WarningRecord":
        """Inverse of :meth:`as_dict`."""
        return cls(d["code"], d.get("value"), d.get("threshold"), d.get("text", ""))


def join_codes(records: Iterable[WarningRecord]) -> str:
    """The codes of ``records``, space separated, each once, in order (a table cell)."""
    return " ".join(dict.fromkeys(r.code for r in records))


def split_codes(cell) -> list[str]:
    """Inverse of :func:`join_codes` for a table cell (NaN, None and "" give [])."""
    return cell.split() if isinstance(cell, str) else []


def join_text(records: Iterable[WarningRecord]) -> str:
    """The texts of ``records``, "; " separated, each once, in order (the human column)."""
    return "; ".join(dict.fromkeys(r.text for r in records if r.text))


class OptionError(ValueError):
    """A bad option of a domain object: ``option`` names it, ``expected`` says what would do."""

    def __init__(self, option: str, message: str, expected: str | None = None):
        super().__init__(message)
        self.option = option
        self.expected = expected

    def __reduce__(self):  # picklable across processes
        return (OptionError, (self.option, str(self), self.expected))
