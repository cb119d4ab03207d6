"""Small dense linear algebra for the compiled kernels.

Inside numba, ``@`` and ``np.linalg.solve`` call BLAS/LAPACK, whose per-call overhead
dominates for the 3x3 systems of a manipulator step (a reference profile: ~1 µs per call,
hundreds of calls per closed-loop step). These loops are exact equivalents for tiny
matrices; they are not meant for large ones.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def dot(a, b):
    """``a · b`` for 1-D arrays."""
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


@njit(cache=True)
def matvec(A, x):
    """``A x``."""
    m, n = A.shape
    out = np.zeros(m)
    for i in range(m):
        s = 0.0
        for j in range(n):
            s += A[i, j] * x[j]
        out[i] = s
    return out


@njit(cache=True)
def tmatvec(A, x):
    """``Aᵀ x``."""
    m, n = A.shape
    out = np.zeros(n)
    for i in range(m):
        xi = x[i]
        for j in range(n):
            out[j] += A[i, j] * xi
    return out


@njit(cache=True)
def matmul(A, B):
    """``A B``."""
    m, k = A.shape
    n = B.shape[1]
    out = np.zeros((m, n))
    for i in range(m):
        for p in range(k):
            a = A[i, p]
            for j in range(n):
                out[i, j] += a * B[p, j]
    return out


@njit(cache=True)
def quad(x, A, y):
    """``xᵀ A y``."""
    return dot(x, matvec(A, y))


@njit(cache=True)
def solve(A, b):
    """``A⁻¹ b`` by Gaussian elimination with partial pivoting (A is not modified).

    A singular matrix gives inf/NaN entries, which the callers' health checks catch.
    """
    n = b.shape[0]
    M = A.copy()
    x = b.copy()
    for c in range(n):
        p = c
        big = abs(M[c, c])
        for r in range(c + 1, n):
            if abs(M[r, c]) > big:
                big = abs(M[r, c])
                p = r
        if p != c:
            for j in range(n):
                M[c, j], M[p, j] = M[p, j], M[c, j]
            x[c], x[p] = x[p], x[c]
        for r in range(c + 1, n):
            f = M[r, c] / M[c, c]
            for j in range(c, n):
                M[r, j] -= f * M[c, j]
            x[r] -= f * x[c]
    for c in range(n - 1, -1, -1):
        s = x[c]
        for j in range(c + 1, n):
            s -= M[c, j] * x[j]
        x[c] = s / M[c, c]
    return x
