"""Plain numbers from table cells and JSON values: the one coercion every layer uses."""

from __future__ import annotations

import math

__all__ = ["as_float", "finite_or_none", "short_numbers"]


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


def short_numbers(values, digits: int = 4) -> str:
    """A vector as ``[0, 1.571]`` (``digits`` significant digits): for the reprs of the public objects."""
    import numpy as np

    return "[" + ", ".join(f"{float(x):.{digits}g}" for x in np.ravel(np.asarray(values, float))) + "]"
