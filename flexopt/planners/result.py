"""The one result contract of every planner (modelled on scipy's ``OptimizeResult``, as python-control does).

Every planner returns a :class:`PlannerResult` or a subclass of it
(:class:`~flexopt.planners.shooting.PlanResult`,
:class:`~flexopt.planners.collocation.CollocationResult`,
:class:`~flexopt.planners.free_trajectory.FreeTrajectoryResult`, and the
planners to come).  The shared fields:

``status``      one of :data:`PLAN_STATUSES` (a value, never prose);
``success``     ``status`` in :data:`SUCCESS_STATUSES`;
``usable``      ``status`` in :data:`USABLE_STATUSES`: the trajectory may be flown (a
                failed plan's trajectory is whatever the optimiser held, often its guess);
``message``     what the optimiser said (for people);
``J``           Eq. (14) at the plan (NaN when the planner computes none);
``J_tilde``     J plus the Sec. 4.2 torque term (= J without it);
``trajectory``  the planned joint motion (:class:`~flexopt.trajectories.JointTrajectory`);
``iterations``  optimiser iterations (None for a closed-form plan);
``seconds``     wall time of the plan.

:attr:`PlannerResult.warnings` gives the result's warnings as records
(:mod:`flexopt.diagnostics`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..diagnostics import NOT_CONVERGED, WarningRecord

if TYPE_CHECKING:  # annotations only: the result contract loads no trajectory code (the study schema subclasses it)
    from ..trajectories import JointTrajectory

__all__ = ["PLAN_STATUSES", "SUCCESS_STATUSES", "USABLE_STATUSES", "FAILED_STATUSES", "PlannerResult"]

PLAN_STATUSES = ("planned", "converged", "target_reached", "optimal", "max_iterations", "solver_failed",
                 "infeasible", "restoration_failure", "failed", "error")
"""Every planner status.  ``planned``: closed form, nothing optimised; ``converged``: the optimiser's own test;
``target_reached``: the cost fell below the requested target; ``optimal``: Ipopt's optimality;
``max_iterations``: a shooting optimiser stopped at its iteration budget -- every iterate is a rest-to-rest
trajectory whose J is exact, so the best one is usable, but it is not an optimum;
``solver_failed``: the NLP solver (Ipopt) did not converge or could not run (its exit and termination
condition are fields of the result): the transcription's iterate satisfies nothing, the plan is not usable;
``infeasible``, ``restoration_failure``, ``failed``, ``error``: no usable plan."""

SUCCESS_STATUSES = ("planned", "converged", "target_reached", "optimal")
"""The statuses for which ``success`` is True."""

USABLE_STATUSES = SUCCESS_STATUSES + ("max_iterations",)
"""The statuses whose trajectory may be used (simulated, cached as a result); the others are failures."""

FAILED_STATUSES = tuple(s for s in PLAN_STATUSES if s not in USABLE_STATUSES)
"""The statuses of plans that must not be used: the study records them as failures (exit code 1)."""


@dataclass(frozen=True)
class PlannerResult:
    """A planned joint trajectory with its cost and how it was found (the shared base; see the module docstring).

    Parameters
    ----------
    status : str
        One of :data:`PLAN_STATUSES`.
    message : str
        The optimiser's message.
    J, J_tilde : float
        Eq. (14) and Eq. (14) plus the Sec. 4.2 torque term (NaN when not computed).
    trajectory : JointTrajectory
        The planned joint motion.
    iterations : int or None
        Optimiser iterations.
    seconds : float
        Wall time (s).
    """

    status: str
    message: str
    J: float
    J_tilde: float
    trajectory: JointTrajectory
    iterations: int | None
    seconds: float

    def __init_subclass__(cls, **kwargs) -> None:
        """Every result kind keeps the short repr (a dataclass decorator does not replace a __repr__ the class
        already has)."""
        super().__init_subclass__(**kwargs)
        if "__repr__" not in cls.__dict__:
            cls.__repr__ = PlannerResult.__repr__

    def __repr__(self) -> str:
        iters = "" if self.iterations is None else f", iterations={self.iterations}"
        return (f"{type(self).__name__}(status={self.status!r}, J={self.J:.4g}, J_tilde={self.J_tilde:.4g}, "
                f"tf={self.trajectory.tf:g}{iters}, seconds={self.seconds:.3g})")

    def __post_init__(self) -> None:
        if self.status not in PLAN_STATUSES:
            raise ValueError(f"planner status must be one of {PLAN_STATUSES}, got {self.status!r}")

    @property
    def success(self) -> bool:
        """True when the status is one of :data:`SUCCESS_STATUSES`."""
        return self.status in SUCCESS_STATUSES

    @property
    def usable(self) -> bool:
        """True when the status is one of :data:`USABLE_STATUSES` (the trajectory may be flown)."""
        return self.status in USABLE_STATUSES

    @property
    def ok(self) -> bool:
        """Same as :attr:`success`."""
        return self.success

    def record(self) -> dict:
        """Further plain scalars of this result for the study tables: the fine-grid check's summary
        (:meth:`~flexopt.planners.constraints.ConstraintReport.summary`) when the result has ``constraints``."""
        c = getattr(self, "constraints", None)
        return c.summary() if c is not None and hasattr(c, "summary") else {}

    @property
    def warnings(self) -> tuple[WarningRecord, ...]:
        """The plan's warnings: ``not_converged`` when the optimiser found no usable optimum."""
        if self.success:
            return ()
        return (WarningRecord(NOT_CONVERGED, self.iterations, None,
                              f"optimiser did not converge ({self.status}: {self.message})"),)

    @classmethod
    def planned(cls, trajectory: JointTrajectory, J: float = math.nan, message: str = "",
                seconds: float = 0.0) -> "PlannerResult":
        """A closed-form plan (status ``planned``, no iterations); ``J`` when the planner knows it."""
        return cls("planned", message, float(J), float(J), trajectory, None, float(seconds))
