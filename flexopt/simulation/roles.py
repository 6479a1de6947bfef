"""The planner roles, by name: what a desired source is built from a planned joint trajectory by.

Light on purpose (no import at all): the study schema checks a planner's role without loading the physics;
:data:`flexopt.simulation.baselines.DESIRED_SOURCES` maps each role to its builder.
"""

from __future__ import annotations

__all__ = ["ROLES"]

ROLES: tuple[str, ...] = ("method", "baseline")
"""The planner roles: ``"method"`` (backward recursion + Eq. 10) and ``"baseline"`` (rigid computed torque)."""
