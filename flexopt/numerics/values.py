"""Plain numbers from table cells and JSON values: the one coercion every layer uses."""

from __future__ import annotations

import math

__all__ = ["as_float", "finite_or_none"]


def as_float(v) -> float:
    """``float(v)``, NaN when ``v`` is not a number (None, text)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def finite_or_none(v) -> float | None:
    """``float(v)`` when it is a finite number, else None (a JSON null)."""
    x = as_float(v)
    return x if math.isfinite(x) else None
