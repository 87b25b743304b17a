"""Loops for the tiny dense algebra of one tick (≤ 12×12): BLAS/LAPACK call overhead would
dominate at these sizes, so the hot path uses these instead of `@` and `np.linalg.solve`."""

import numpy as np
from numba import njit


@njit(cache=True)
def mat_vec(A, x):
    """A x."""
    out = np.zeros(A.shape[0])
    for i in range(A.shape[0]):
        s = 0.0
        for j in range(A.shape[1]):
            s += A[i, j] * x[j]
        out[i] = s
    return out


@njit(cache=True)
def mat_t_vec(A, x):
    """Aᵀ x."""
    out = np.zeros(A.shape[1])
    for i in range(A.shape[0]):
        xi = x[i]
        if xi != 0.0:
            for j in range(A.shape[1]):
                out[j] += A[i, j] * xi
    return out


@njit(cache=True)
def weighted_gram(J, w):
    """Jᵀ diag(w) J (symmetric)."""
    n = J.shape[1]
    out = np.zeros((n, n))
    for r in range(J.shape[0]):
        wr = w[r]
        for a in range(n):
            ja = wr * J[r, a]
            if ja != 0.0:
                for b in range(a, n):
                    out[a, b] += ja * J[r, b]
    for a in range(n):
        for b in range(a):
            out[a, b] = out[b, a]
    return out


@njit(cache=True)
def solve_spd(A, b):
    """x with A x = b for symmetric positive definite A, by Cholesky (A is not modified; NaN
    if A is not SPD, for the run's NaN check to report)."""
    L = A.copy()
    x = b.copy()
    solve_spd_in_place(L, x)
    return x


@njit(cache=True, inline="always")
def solve_spd_in_place(A, b) -> bool:
    """b ← A⁻¹ b for symmetric positive definite A by Cholesky, A's lower triangle overwritten
    with the factor: the integrator's tick allocates nothing. False if A is not SPD (b is then
    NaN, for the run's NaN check to report)."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if s <= 0.0:
            b[:] = np.nan
            return False
        A[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / A[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * b[k]
        b[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= A[k, i] * b[k]
        b[i] = s / A[i, i]
    return True
