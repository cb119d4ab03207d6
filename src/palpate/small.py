"""Small dense linear algebra for the compiled kernels.

Inside numba, ``@`` and ``np.linalg.solve`` call BLAS/LAPACK, whose per-call overhead
dominates for the 3x3 systems of a manipulator step (a reference profile: ~1 µs per call,
hundreds of calls per closed-loop step). These loops are exact equivalents for tiny
matrices; they are not meant for large ones.

The ``*_inplace`` solvers write into caller-owned buffers: a numba array allocation costs
about 30 ns, as much as the arithmetic of a 3x3 solve, so the hot path allocates nothing.
They are small enough for LLVM to inline them into their callers after linking.

Sizes: the in-place kernels take the size ``n`` as an argument instead of reading it from
an array's shape. The hot path passes the joint count of
:attr:`palpate.robots.chain.ChainParams.joint_ids`, which numba knows at compile time, so
LLVM sees loops of fixed trip count and unrolls them (a 3x3 LDLᵀ factor and solve: 43 ns
with the shape read at run time, 15 ns with a constant ``n``).
"""

from __future__ import annotations

import numpy as np

from palpate._jit import allocating, inplace, linked


@inplace
def dot(a, b, n):
    """``a · b`` over the first ``n`` entries."""
    s = 0.0
    for i in range(n):
        s += a[i] * b[i]
    return s


@allocating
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


@allocating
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


@linked
def _pivot_row(M, c, n):
    """Row at or below ``c`` (of ``n``) with the largest ``|M[r, c]|`` (partial pivoting)."""
    p = c
    big = abs(M[c, c])
    for r in range(c + 1, n):
        if abs(M[r, c]) > big:
            big = abs(M[r, c])
            p = r
    return p


@linked
def solve_inplace(M, x, n):
    """Overwrite ``x`` with ``M⁻¹ x`` by Gaussian elimination with partial pivoting
    (``M`` is ``n`` by ``n``).

    ``M`` is destroyed (it holds the eliminated factors on return). A singular matrix gives
    inf/NaN entries, which the callers' health checks catch.
    """
    for c in range(n):
        p = _pivot_row(M, c, n)
        if p != c:
            for j in range(n):
                M[c, j], M[p, j] = M[p, j], M[c, j]
            x[c], x[p] = x[p], x[c]
        for r in range(c + 1, n):
            f = M[r, c] / M[c, c]
            for j in range(c, n):
                M[r, j] -= f * M[c, j]
            x[r] -= f * x[c]
    _back_substitute(M, x, n)


@linked
def _back_substitute(M, x, n):
    """Solve the upper-triangular part of ``M`` against ``x`` in place."""
    for c in range(n - 1, -1, -1):
        s = x[c]
        for j in range(c + 1, n):
            s -= M[c, j] * x[j]
        x[c] = s / M[c, c]


@linked
def ldl_factor_into(A, L, n):
    """``A = L D Lᵀ`` of a symmetric positive definite ``A`` (read from its lower triangle)
    into ``L``: unit-lower ``L`` below the diagonal, ``D`` on it; the upper part of ``L``
    is not written.

    No pivoting is needed for an SPD matrix (the inertia matrix ``H``), so the factor is
    computed once per configuration and reused for every right-hand side
    (:func:`ldl_solve_inplace`). A matrix that is not SPD gives a zero or negative pivot
    and inf/NaN solutions, which the callers' health checks catch.
    """
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k] * L[k, k]
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k] * L[k, k]
            L[i, j] = s / d


@linked
def ldl_solve_inplace(L, x, n):
    """Overwrite ``x`` with ``A⁻¹ x`` from the factor of :func:`ldl_factor_into`."""
    for i in range(n):
        s = x[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s
    for i in range(n):
        x[i] = x[i] / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s


@allocating
def spd_solve(A, b):
    """``A⁻¹ b`` for a symmetric positive definite ``A`` by :func:`ldl_factor_into`."""
    L = np.empty_like(A)
    x = b.copy()
    ldl_factor_into(A, L, x.shape[0])
    ldl_solve_inplace(L, x, x.shape[0])
    return x


@inplace
def transpose_matvec_into(A, x, out, m, n):
    """``out[:n] = A[:m, :n]ᵀ x[:m]`` (each entry summed in row order)."""
    for j in range(n):
        s = 0.0
        for i in range(m):
            s += A[i, j] * x[i]
        out[j] = s


@inplace
def copy_vector(src, dst, n):
    """``dst[:n] = src[:n]`` as a plain loop (slice assignment carries a shape check that
    can raise, which keeps numba from pruning reference counts in the caller)."""
    for i in range(n):
        dst[i] = src[i]


@allocating
def solve(A, b):
    """``A⁻¹ b`` by Gaussian elimination with partial pivoting (A is not modified)."""
    M = A.copy()
    x = b.copy()
    solve_inplace(M, x, x.shape[0])
    return x
