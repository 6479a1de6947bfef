"""Small dense linear algebra for compiled code (no LAPACK call overhead).

:func:`spd_solve` loops over a matrix of any size; :func:`spd_solve_source`
prints the same arithmetic as straight-line code for one size (for a
structure's generated kernels: every index a constant, so the compiler keeps
the factor in registers and overlaps the rows; the results are the same bits).
"""

from __future__ import annotations

import numpy as np

from .jitcache import njit

__all__ = ["cholesky_solve", "spd_solve", "spd_solve_source"]


@njit
def cholesky_solve(A, b, out):
    """Solve A x = b for a small symmetric positive definite A, in place in ``out``.

    ``A`` is overwritten by its Cholesky factor (lower triangle).  Returns
    False if A is not positive definite.
    """
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if s <= 0.0:
            return False
        d = np.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * out[k]
        out[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= A[k, i] * out[k]
        out[i] = s / A[i, i]
    return True


@njit
def spd_solve(A, b, out):
    """Solve A x = b for a small symmetric positive definite A into ``out`` (Cholesky, one division per row).

    ``A`` is overwritten: its strict lower triangle by the Cholesky factor L,
    its diagonal by 1 / L_jj.  Only the lower triangle of A is read.  Returns
    False if A is not positive definite (``out`` is then undefined).
    """
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:
            return False
        inv = 1.0 / np.sqrt(s)
        A[j, j] = inv
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s * inv
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * out[k]
        out[i] = s * A[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= A[k, i] * out[k]
        out[i] = s * A[i, i]
    return True


def spd_solve_source(n: int, name: str) -> str:
    """Python source of ``@njit def <name>(A, b, out)``: :func:`spd_solve` for an n x n matrix, unrolled.

    The same operations in the same order as :func:`spd_solve` (so the same
    bits), with two differences: ``A`` is only read (its lower triangle), and
    the factor lives in local variables.  The source needs ``njit`` and
    ``sqrt`` (``math.sqrt``, IEEE-rounded like ``np.sqrt``) in its module.
    """
    if not (isinstance(n, int) and n >= 0):
        raise ValueError(f"n must be an integer >= 0, got {n!r}")
    body = []
    for j in range(n):
        body.append(f"s = A[{j}, {j}]")
        body += [f"s -= l{j}_{k} * l{j}_{k}" for k in range(j)]
        body += ["if not s > 0.0:", "    return False", f"d{j} = 1.0 / sqrt(s)"]
        for i in range(j + 1, n):
            body.append(f"s = A[{i}, {j}]")
            body += [f"s -= l{i}_{k} * l{j}_{k}" for k in range(j)]
            body.append(f"l{i}_{j} = s * d{j}")
    for i in range(n):  # forward: L x = b
        body.append(f"s = b[{i}]")
        body += [f"s -= l{i}_{k} * x{k}" for k in range(i)]
        body.append(f"x{i} = s * d{i}")
    for i in range(n - 1, -1, -1):  # backward: L^T y = x
        body.append(f"s = x{i}")
        body += [f"s -= l{k}_{i} * y{k}" for k in range(i + 1, n)]
        body += [f"y{i} = s * d{i}", f"out[{i}] = y{i}"]
    body.append("return True")
    doc = f'"""spd_solve for a {n} x {n} matrix, unrolled (flexopt.numerics.linalg.spd_solve_source)."""'
    return f"@njit\ndef {name}(A, b, out):\n    {doc}\n" + "".join(f"    {line}\n" for line in body)
