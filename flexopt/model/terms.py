"""The generic terms provider: :mod:`flexopt.model.recursive` compiled as it stands (any structure).

A terms provider exports ``terms_both(q, qd, p, M, h, w)`` (M(q) and h(q, q'),
Eq. 2) and ``terms_elastic(q, qd, p, M, h, w)`` (rows n: of M and h, Eq. 5 / 11;
other rows of ``M`` and ``h`` are unspecified), with ``w`` a (6, N) scratch
array, and the two solves the kernels make with them: ``mass_solve(A, b, out)``
(A of M's size) and ``elastic_solve(A, b, out)`` (A of the elastic block's
size), :func:`~flexopt.numerics.linalg.spd_solve`'s arithmetic.  This one
loops over the structure held in ``p`` and is compiled once
for every arm; :func:`flexopt.model.unrolled.provider` generates the same
functions as straight-line code for one small structure (traced from the
same recursion by :mod:`flexopt.model.tape`).
"""

from __future__ import annotations

from ..numerics.jitcache import njit
from ..numerics.linalg import spd_solve
from . import recursive

__all__ = ["terms_both", "terms_elastic", "forward_kinematics", "mass_solve", "elastic_solve"]

_arm_terms = njit(recursive.arm_terms)
forward_kinematics = njit(recursive.forward_kinematics)


@njit
def terms_both(q, qd, p, M, h, w):
    """M(q) into M (N, N) and h(q, q') into h (N,)."""
    _arm_terms(q, qd, p, True, True, M, h, w)
    return 0


#: rows n: of M(q) and h(q, q'): here all of them (one compiled function, not two; the joint block is ~ (n/N)^2
#: of the work), the straight-line provider computes the elastic rows only
terms_elastic = terms_both

#: M x = b and M_ee x = b for any size (the loops of spd_solve); the straight-line provider unrolls them per size
mass_solve = spd_solve
elastic_solve = spd_solve
