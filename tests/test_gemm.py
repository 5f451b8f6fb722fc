"""The fixed-order float GEMM equals its numpy twin bit for bit on random shapes, strides and
dtypes, and sums in the order its docstring states."""

from __future__ import annotations

import numpy as np
import pytest

from berry_edge.nn import gemm


@pytest.mark.parametrize("seed", range(40))
def test_matmul_equals_twin(seed):
    rng = np.random.default_rng(seed)
    m, k, n = (int(v) for v in rng.integers(1, 80, 3))
    if seed % 10 == 0:
        k = 0
    dtype = (np.float32, np.float64)[seed % 2]
    a = (rng.standard_normal((m, k)) * 10.0 ** rng.integers(-3, 4)).astype(dtype)
    b = rng.standard_normal((k, n)).astype(dtype)
    if seed % 3 == 0:  # a transposed view, as the backward passes it
        a = np.ascontiguousarray(a.T).T
    if seed % 5 == 1:  # strided rows and columns
        a = np.repeat(np.repeat(a, 2, axis=0), 3, axis=1)[::2, ::3]
    if seed % 7 == 2 and m * k:
        a.flat[0] = np.nan
    got = gemm.matmul(a, b)
    assert got.dtype == dtype and got.shape == (m, n)
    np.testing.assert_array_equal(got, gemm.matmul_reference(a, b))


def test_matmul_adds_products_in_k_order_without_fma():
    # 1 + 2^-24 - 1 in float32: in order, 1 + 2^-24 rounds to 1 and the result is 0 (an FMA
    # or another order would keep 2^-24)
    a = np.array([[1.0, 2.0**-12, -1.0]], np.float32)
    b = np.array([[1.0], [2.0**-12], [1.0]], np.float32)
    assert gemm.matmul(a, b)[0, 0] == 0.0
    assert gemm.matmul(a[:, ::-1], b[::-1])[0, 0] == np.float32(2.0**-24)


def test_matmul_promotes_like_numpy_and_checks_shapes():
    a = np.ones((2, 3), np.float16)
    assert gemm.matmul(a, np.ones((3, 4), np.float32)).dtype == np.float32
    assert gemm.matmul(a, np.ones((3, 4), np.float64)).dtype == np.float64
    assert gemm.matmul(np.ones((2, 3), np.int8), np.ones((3, 1), np.int8))[0, 0] == 3.0
    with pytest.raises(ValueError, match="do not match"):
        gemm.matmul(np.ones((2, 3)), np.ones((2, 3)))
