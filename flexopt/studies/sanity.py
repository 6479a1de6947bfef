"""Sanity checks of a valid study: the mistakes a new study often has, as warnings (the study still runs).

Each is a :class:`StudyWarning`: the key path it is about and a :class:`~flexopt.diagnostics.WarningRecord`
(code, value, threshold, text), the codes declared in :mod:`flexopt.diagnostics`.  ``flexopt validate`` prints
them and exits 0 when a study has warnings only (2 for errors).

=========================  ==========================================================================
code                       when
=========================  ==========================================================================
``angles_in_degrees``      a joint angle of ``[motion]`` beyond a full turn (2 pi rad)
``expensive_optimizer``    a Nelder-Mead ``optimal`` plan estimated at more than
                           :data:`EXPENSIVE_RECURSIONS` recursions (least squares is named)
``tf_below_first_period``  a t_f shorter than the arm's first clamped-mode period
``residual_window_short``  ``simulation.t_after`` shorter than that period
=========================  ==========================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..diagnostics import (ANGLES_IN_DEGREES, EXPENSIVE_OPTIMIZER, RESIDUAL_WINDOW_SHORT, TF_BELOW_FIRST_PERIOD,
                           WarningRecord)

__all__ = ["StudyWarning", "study_warnings", "first_mode_period", "EXPENSIVE_RECURSIONS"]

EXPENSIVE_RECURSIONS = 2000.0
"""Estimated recursions of a Nelder-Mead plan above which ``validate`` names the least-squares optimizer (the
paper's m = 5 plan with its target: about 1200)."""


@dataclass(frozen=True)
class StudyWarning:
    """A sanity warning about one key of a study."""

    key: str
    """The key path, e.g. ``motion.thetaf`` or ``planners[1].optimizer``."""
    warning: WarningRecord

    @property
    def code(self) -> str:
        """The warning's code (:data:`flexopt.diagnostics.WARNING_CODES`)."""
        return self.warning.code


def first_mode_period(arm) -> float:
    """2 pi / the lowest first clamped-mode frequency of the arm's links (s), each with its own tip load."""
    from ..model.modes import modes_for_link

    omega = min(float(modes_for_link(link).omega[0]) for link in arm.links)
    return 2.0 * math.pi / omega


def _angles(study) -> list[StudyWarning]:
    out = []
    for key in ("theta0", "thetaf"):
        values = getattr(study.motion, key)
        biggest = max(abs(v) for v in values)
        if biggest > 2.0 * math.pi:
            out.append(StudyWarning(f"motion.{key}", WarningRecord(
                ANGLES_IN_DEGREES, biggest, 2.0 * math.pi,
                f"motion.{key} = {values}: |angle| up to {biggest:g} rad, more than a full turn; angles are in "
                f"radians (90 degrees = {math.pi / 2:.6g} rad)")))
    return out


def _optimizers(study, n: int, ne: int) -> list[StudyWarning]:
    out = []
    for i, p in enumerate(study.planners):
        if getattr(p, "kind", None) != "optimal" or p.optimizer != "nelder-mead":
            continue
        cost = p.cost_hint(n, ne)
        if cost > EXPENSIVE_RECURSIONS:
            cheap = p.model_copy(update={"optimizer": "least-squares"}).cost_hint(n, ne)
            out.append(StudyWarning(f"planners[{i}].optimizer", WarningRecord(
                EXPENSIVE_OPTIMIZER, cost, EXPENSIVE_RECURSIONS,
                f"planner {p.label!r}: Nelder-Mead on {n * p.m} coefficients, about {cost:.0f} backward recursions; "
                f'optimizer = "least-squares" (or "gauss-newton") minimises the same J in about {cheap:.0f}')))
    return out


def _periods(study, period: float) -> list[StudyWarning]:
    out = []
    short = [tf for tf in study.motion.tf_list if tf < period]
    if short:
        out.append(StudyWarning("motion.tf", WarningRecord(
            TF_BELOW_FIRST_PERIOD, min(short), period,
            f"t_f = {min(short):g} s is shorter than the arm's first clamped-mode period ({period:.3g} s): the "
            "motion excites the links strongly and may leave the small-deflection model")))
    t_after = study.simulation.t_after
    if 0 < t_after < period:
        out.append(StudyWarning("simulation.t_after", WarningRecord(
            RESIDUAL_WINDOW_SHORT, t_after, period,
            f"the residual window t_after = {t_after:g} s is shorter than the first clamped-mode period "
            f"({period:.3g} s): the residual peak may be missed")))
    return out


def study_warnings(study) -> list[StudyWarning]:
    """The sanity warnings of a valid :class:`~flexopt.studies.schema.Study`, in key order."""
    arm = study.arm.build()
    try:
        period = first_mode_period(arm)
    except (ValueError, ArithmeticError):  # modes of extreme (valid) numbers: no period to compare with
        period = math.nan
    periods = _periods(study, period) if math.isfinite(period) else []
    return _angles(study) + periods + _optimizers(study, arm.n, arm.n_elastic)
