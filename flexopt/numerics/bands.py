"""Tolerance bands: the continuous interval around a point where a function stays within a tolerance.

This is the one definition of an *insensitivity band* and its *width* (the
input-shaping literature's measure of robustness to a parameter error).  It
serves both the analytic shaper sensitivity on one linear mode
(:func:`flexopt.trajectories.shaping.insensitivity_band`: a continuous V(ratio))
and the simulated sensitivity curves of :mod:`flexopt.simulation.robustness`
(a sampled curve, read through its piecewise-linear interpolant)::

    band = tolerance_band(f, tol, center, below, above)   # scan outward, refine each edge by brentq
    band = sampled_band(x, y, tol, center)                 # a sampled curve: linear between samples
    band.low, band.high, band.width                        # width 0 when f(center) > tol

Rules (the same for both):

* ``f(x) <= tol`` is read to a relative ``1e-9`` (``rel_slack``), so a curve
  designed to touch the tolerance at the centre (the EI shaper at its own
  V_tol) keeps its band;
* the scan goes outward from ``center`` through the given points; at the first
  point above the tolerance the edge is the crossing between it and the last
  point within (:func:`~flexopt.numerics.roots.brentq`, scipy's iteration); at a point where ``f`` is not
  finite (a failed run) the edge is the last point within;
* a band that reaches the last scan point is *clipped* there (its width is a
  lower bound: ``low_clipped``/``high_clipped``);
* when ``f(center)`` itself exceeds the tolerance there is no band: ``low`` and
  ``high`` are NaN and the width is 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from .roots import brentq

__all__ = ["Band", "tolerance_band", "sampled_band", "REL_SLACK"]

#: relative slack on the tolerance: f <= tol (1 + REL_SLACK) counts as within
REL_SLACK = 1e-9


@dataclass(frozen=True)
class Band:
    """The band [low, high] around a centre where a function stays within a tolerance.

    ``low``/``high`` are NaN when the centre itself is out of tolerance;
    ``low_clipped``/``high_clipped`` say that the band reached the end of the
    scanned range on that side (the true band may be wider).
    """

    low: float
    high: float
    low_clipped: bool = False
    high_clipped: bool = False

    @property
    def empty(self) -> bool:
        """True when the centre is out of tolerance (no band)."""
        return bool(np.isnan(self.low))

    @property
    def width(self) -> float:
        """high - low (0 when there is no band)."""
        return 0.0 if self.empty else float(self.high - self.low)

    def as_tuple(self) -> tuple[float, float]:
        """(low, high)."""
        return float(self.low), float(self.high)


def _check_tol(tol: float) -> float:
    tol = float(tol)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive finite number, got {tol!r}")
    return tol


def tolerance_band(f: Callable[[float], float], tol: float, center: float, below: Iterable[float],
                   above: Iterable[float], rel_slack: float = REL_SLACK, xtol: float = 1e-13) -> Band:
    """The continuous band around ``center`` where ``f <= tol`` (see the module docstring for the rules).

    Parameters
    ----------
    f : callable
        Scalar function of one float (evaluated lazily, point by point).
    tol : float
        The tolerance (> 0).
    center : float
        Where the band starts (the nominal value).
    below, above : iterables of float
        The points scanned on each side, going outward from ``center``
        (decreasing below it, increasing above it); the last is the end of the
        range on that side.
    rel_slack : float
        ``f <= tol * (1 + rel_slack)`` counts as within.
    xtol : float
        Absolute and relative tolerance of each edge's root refinement.
    """
    tol = _check_tol(tol)
    slack = tol * (1.0 + float(rel_slack))
    center = float(center)

    def excess(x: float) -> float:
        v = float(f(x))
        return v - slack if np.isfinite(v) else np.inf

    if not excess(center) <= 0.0:
        return Band(float("nan"), float("nan"))

    def edge(points: Iterable[float]) -> tuple[float, bool]:
        prev = center
        for x in points:
            x = float(x)
            e = excess(x)
            if e > 0.0:
                if not np.isfinite(e):
                    return prev, False
                return float(brentq(excess, min(prev, x), max(prev, x), xtol=xtol, rtol=max(xtol, 4e-16))), False
            prev = x
        return prev, True

    low, low_clipped = edge(below)
    high, high_clipped = edge(above)
    return Band(low, high, low_clipped, high_clipped)


def sampled_band(x, y, tol: float, center: float, rel_slack: float = REL_SLACK) -> Band:
    """:func:`tolerance_band` of a sampled curve y(x), linear between samples.

    ``x`` (k,) strictly increasing, ``y`` (k,) with NaN or inf where the sample
    failed (the band stops at the last finite sample within tolerance before
    it); ``center`` inside [x[0], x[-1]].
    """
    x = np.asarray(x, float).reshape(-1)
    y = np.asarray(y, float).reshape(-1)
    if x.size != y.size or x.size < 1:
        raise ValueError(f"x ({x.size}) and y ({y.size}) must be non-empty and of equal length")
    if np.any(np.diff(x) <= 0) or not np.all(np.isfinite(x)):
        raise ValueError("x must be finite and strictly increasing")
    center = float(center)
    if not (x[0] <= center <= x[-1]):
        raise ValueError(f"center {center!r} is outside the sampled range [{x[0]!r}, {x[-1]!r}]")
    yy = np.where(np.isfinite(y), y, np.inf)

    def f(v: float) -> float:
        i = int(np.searchsorted(x, v))
        if i < x.size and x[i] == v:
            return float(yy[i])
        lo, hi = yy[max(i - 1, 0)], yy[min(i, x.size - 1)]
        if not (np.isfinite(lo) and np.isfinite(hi)):
            return float("inf")
        x0, x1 = x[max(i - 1, 0)], x[min(i, x.size - 1)]
        return float(lo + (hi - lo) * (v - x0) / (x1 - x0)) if x1 > x0 else float(lo)

    return tolerance_band(f, tol, center, x[x < center][::-1], x[x > center], rel_slack=rel_slack)
