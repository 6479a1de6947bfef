"""The generic terms provider: :mod:`flexopt.model.recursive` compiled as it stands (any structure).

A terms provider exports ``terms_both(q, qd, p, M, h, w)`` (M(q) and h(q, q'),
Eq. 2) and ``terms_elastic(q, qd, p, M, h, w)`` (rows n: of M and h, Eq. 5 / 11;
other rows of ``M`` and ``h`` are unspecified), with ``w`` a (6, N) scratch
array.  This one loops over the structure held in ``p`` and is compiled once
for every arm; :func:`flexopt.model.unrolled.provider` generates the same
functions as straight-line code for one small structure (traced from the
same recursion by :mod:`flexopt.model.tape`).
"""

from __future__ import annotations

from ..numerics.jitcache import njit
from . import recursive

__all__ = ["terms_both", "terms_elastic", "forward_kinematics"]

_arm_terms = njit(recursive.arm_terms)
forward_kinematics = njit(recursive.forward_kinematics)


@njit
def terms_both(q, qd, p, M, h, w):
    """M(q) into M (N, N) and h(q, q') into h (N,)."""
    _arm_terms(q, qd, p, 1, True, M, h, w)
    return 0


@njit
def terms_elastic(q, qd, p, M, h, w):
    """Rows n: of M(q) and h(q, q') into M[n:, :] and h[n:]."""
    _arm_terms(q, qd, p, 2, True, M, h, w)
    return 0
