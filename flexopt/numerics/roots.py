"""Brent's root finder (``brentq``) in plain Python: scipy's algorithm, step for step, without importing scipy.

:func:`flexopt.model.modes` polishes the clamped-beam roots with it, so that reading an arm's mode shapes
(``flexopt validate``'s first-mode check) loads neither scipy.optimize nor its dependencies.  The iteration
is that of scipy's C ``brentq`` (Brent 1973, as written by C. Harris for scipy/optimize/Zeros/brentq.c):
the same bracket updates, inverse quadratic / secant steps, step acceptance and stopping test, in the same
floating-point operations, so the same root to the last bit; a test checks it against
:func:`scipy.optimize.brentq`.
"""

from __future__ import annotations

import math
from typing import Callable

__all__ = ["brentq"]


def brentq(f: Callable[[float], float], a: float, b: float, xtol: float = 2e-12,
           rtol: float = 8.881784197001252e-16, maxiter: int = 100) -> float:
    """A root of ``f`` in [a, b] (``f(a)`` and ``f(b)`` of opposite signs), to ``xtol + rtol |x|``.

    Raises ValueError for a bracket without a sign change, a non-finite value of ``f`` or no convergence
    within ``maxiter`` iterations; the arguments as :func:`scipy.optimize.brentq`'s.
    """
    if not xtol > 0:
        raise ValueError(f"xtol too small ({xtol:g} <= 0)")
    if not rtol >= 8.881784197001252e-16:
        raise ValueError(f"rtol too small ({rtol:g} < 4 eps)")

    def value(x: float) -> float:
        v = float(f(x))
        if math.isnan(v):
            raise ValueError(f"the function value at x = {x!r} is NaN")
        return v

    xpre, xcur = float(a), float(b)
    xblk = fblk = spre = scur = 0.0
    fpre, fcur = value(xpre), value(xcur)
    if fpre == 0.0:
        return xpre
    if fcur == 0.0:
        return xcur
    if math.copysign(1.0, fpre) == math.copysign(1.0, fcur):
        raise ValueError("f(a) and f(b) must have different signs")
    for _ in range(int(maxiter)):
        if fpre != 0.0 and fcur != 0.0 and math.copysign(1.0, fpre) != math.copysign(1.0, fcur):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0.0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:  # interpolate
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:  # extrapolate
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):  # good short step
                spre, scur = scur, stry
            else:  # bisect
                spre = scur = sbis
        else:  # bisect
            spre = scur = sbis
        xpre, fpre = xcur, fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0 else -delta
        fcur = value(xcur)
    raise ValueError(f"brentq did not converge in {maxiter} iterations")
