"""Small dense linear algebra for compiled code (no LAPACK call overhead)."""

from __future__ import annotations

import numpy as np

from .jitcache import njit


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
