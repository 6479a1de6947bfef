"""The names of the trajectory layer's closed choices (no import at all): what the study schema offers without
loading scipy's splines or the shapers' solvers."""

from __future__ import annotations

__all__ = ["SHAPER_KINDS"]

SHAPER_KINDS: tuple[str, ...] = ("zv", "zvd", "ei")
"""The input shapers (:data:`flexopt.trajectories.shaping.SHAPERS`, one factory per name, in this order): zero
vibration, zero vibration and derivative, extra-insensitive."""
