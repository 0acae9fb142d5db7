"""The core's dense kernels against the scalar recurrences they implement, bit for bit.

``fe_chol`` (linalg.c) steps four rows of a column at a time and ``fe_weighted_outer_rows``
(ukf.c) two elements at a time, mirrors a symmetric product above its diagonal and keeps a
narrow product's sums in registers; each element must still round as the scalar formula
rounds it, term by term in the same order, which Python's floats reproduce exactly (no
fused multiply-add, as the core is compiled): Cholesky-Crout
L_ij = (A_ij - L_i0 L_j0 - ... - L_i(j-1) L_j(j-1)) / L_jj and
P_ij = ((0 + W_0 (Da_0i Db_0j)) + W_1 (Da_1i Db_1j)) + ... A row range of the product
(the share of one thread) must give the same bits as the whole.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from fmukf import engine

_D = ctypes.POINTER(ctypes.c_double)


@pytest.fixture(scope="module")
def lib():
    lib = engine.library()
    lib.fe_chol.argtypes = [ctypes.c_int, _D, _D]
    lib.fe_chol.restype = ctypes.c_int
    lib.fe_weighted_outer_rows.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, _D, _D, _D,
                                           _D, ctypes.c_int, ctypes.c_int]
    lib.fe_weighted_outer_rows.restype = None
    return lib


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_D)


def _crout(A: list[list[float]]) -> list[list[float]]:
    n = len(A)
    L = [[0.0] * n for _ in range(n)]
    for j in range(n):
        d = A[j][j]
        for k in range(j):
            d -= L[j][k] * L[j][k]
        d = math.sqrt(d)
        L[j][j] = d
        for i in range(j + 1, n):
            v = A[i][j]
            for k in range(j):
                v -= L[i][k] * L[j][k]
            L[i][j] = v / d
    return L


def _outer(W, Da, Db, rows):
    N, b = len(W), len(Db[0])
    P = {}
    for i in rows:
        for j in range(b):
            v = 0.0
            for k in range(N):
                v += W[k] * (Da[k][i] * Db[k][j])
            P[i, j] = v
    return P


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 8, 9, 13])
def test_cholesky_equals_the_crout_recurrence_bit_for_bit(lib, n):
    rng = np.random.default_rng(n)
    for _ in range(3):
        B = rng.normal(size=(n, n + 2))
        A = B @ B.T + 0.1 * np.eye(n)
        L = np.full((n, n), np.nan)
        assert lib.fe_chol(n, _ptr(np.ascontiguousarray(A)), _ptr(L)) == 0
        expected = np.array(_crout(A.tolist()))
        assert np.array_equal(np.tril(L), expected) and not np.triu(L, 1).any()


def test_cholesky_refuses_a_matrix_that_is_not_positive_definite(lib):
    A = np.array([[1.0, 2.0], [2.0, 1.0]])
    L = np.zeros((2, 2))
    assert lib.fe_chol(2, _ptr(A), _ptr(L)) != 0


@pytest.mark.parametrize("a,b", [(1, 1), (3, 1), (5, 2), (6, 3), (9, 4), (7, 5), (11, 6),
                                 (4, 4), (7, 7), (12, 12)])
def test_weighted_outer_product_equals_the_scalar_sums_bit_for_bit(lib, a, b):
    rng = np.random.default_rng(10 * a + b)
    N = 2 * a + 1
    W = rng.normal(size=N)
    Da = rng.normal(size=(N, a))
    cases = [(Da, rng.normal(size=(N, b)))]
    if a == b:
        cases.append((Da, Da))   # the same array: a covariance, mirrored above its diagonal
    for Da_, Db_ in cases:
        expected = _outer(W.tolist(), Da_.tolist(), Db_.tolist(), range(a))
        whole = np.full((a, b), np.nan)
        lib.fe_weighted_outer_rows(N, a, b, _ptr(W), _ptr(Da_), _ptr(Db_), _ptr(whole), 0, a)
        assert all(whole[i, j] == v for (i, j), v in expected.items())
        # shares of the rows, as threads take them, fill the same matrix with the same bits
        for cut in sorted({0, 1, a // 3, a // 2, a - 1, a}):
            parts = np.full((a, b), np.nan)
            for lo, hi in ((0, cut), (cut, a)):
                if hi > lo:
                    lib.fe_weighted_outer_rows(N, a, b, _ptr(W), _ptr(Da_), _ptr(Db_),
                                               _ptr(parts), lo, hi - lo)
            assert np.array_equal(parts, whole)
