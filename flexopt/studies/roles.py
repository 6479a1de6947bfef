"""The study's own roles of its planners: which ``[[planners]]`` entry is the study's method and which its
baseline (``study_role``; the entry's field and the schema's rule are in :mod:`flexopt.studies.planners.base`).

A light module (no physics imported): the report resolves the roles from the results' metadata with the
same rule as the study layer.
"""

from __future__ import annotations

__all__ = ["STUDY_ROLES", "study_planner"]

#: the values of a ``[[planners]]`` entry's ``study_role``: the study's method, the headline's baseline
STUDY_ROLES = ("method", "baseline")


def study_planner(planners, study_role: str) -> str | None:
    """The label of the study's ``study_role`` planner (:data:`STUDY_ROLES`): the entry that declares it, else the
    first entry whose kind has that role, else None.  ``planners``: the study's entries in its order, or any
    records with ``label``, ``role`` and ``study_role`` (the report's, from the results' metadata)."""
    if study_role not in STUDY_ROLES:
        raise ValueError(f"study_role must be one of {STUDY_ROLES}, got {study_role!r}")
    planners = list(planners)
    declared = [p for p in planners if p.study_role == study_role]
    if declared:
        return declared[0].label
    return next((p.label for p in planners if p.role == study_role), None)
