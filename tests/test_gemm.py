"""The fixed-order float GEMM equals its numpy twin bit for bit on random shapes, strides and
dtypes, and sums in the order its docstring states."""

from __future__ import annotations

from fractions import Fraction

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


@pytest.mark.parametrize("seed", range(20))
def test_matmul_nt_has_the_bits_of_matmul_with_a_transpose(seed):
    # a Linear layer's x @ W.T, computed as (W @ x.T).T: the same bits, NaN and signed
    # zeros included
    rng = np.random.default_rng(100 + seed)
    m, k, n = (int(v) for v in rng.integers(1, 80, 3))
    dtype = (np.float32, np.float64)[seed % 2]
    a = (rng.standard_normal((m, k)) * 10.0 ** rng.integers(-3, 4)).astype(dtype)
    w = rng.standard_normal((n, k)).astype(dtype)
    if seed % 4 == 1:
        a.flat[0], w.flat[-1] = np.nan, -0.0
    got = gemm.matmul_nt(a, w)
    want = gemm.matmul(a, w.T)
    assert got.flags.c_contiguous and got.dtype == dtype and got.shape == (m, n)
    np.testing.assert_array_equal(got.view(np.uint8), want.view(np.uint8))


def test_matmul_adds_products_in_k_order():
    # 1 + 2^-24 - 1 in float32: in order, 1 + 2^-24 rounds to 1 and the result is 0; in the
    # other order -1 + 2^-24 is exact and the result is 2^-24
    a = np.array([[1.0, 2.0**-12, -1.0]], np.float32)
    b = np.array([[1.0], [2.0**-12], [1.0]], np.float32)
    assert gemm.matmul(a, b)[0, 0] == 0.0
    assert gemm.matmul(a[:, ::-1], b[::-1])[0, 0] == np.float32(2.0**-24)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_each_step_is_one_fused_multiply_add(dtype):
    # (1 + e)^2 - (1 + 2e) = e^2 exactly when fused; 0 when the product is rounded first
    eps = np.finfo(dtype).eps
    e = dtype(np.sqrt(eps)) if dtype == np.float64 else dtype(2.0**-12)
    a = np.array([[1.0, 1.0 + e]], dtype)
    b = np.array([[-(1.0 + 2 * e)], [1.0 + e]], dtype)
    assert gemm.matmul(a, b)[0, 0] == e * e
    assert gemm.matmul_reference(a, b)[0, 0] == e * e


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fma_reference_is_the_exactly_rounded_result(dtype):
    rng = np.random.default_rng(5)
    n = 3000
    x, y, z = (rng.standard_normal(n) * 10.0 ** rng.integers(-8, 8, n) for _ in range(3))
    x, y, z = (v.astype(dtype) for v in (x, y, z))
    z[::3] = -(x[::3].astype(np.float64) * y[::3]).astype(dtype)  # near-cancellation
    got = gemm.fma_reference(x, y, z)
    for i in range(n):
        exact = Fraction(float(x[i])) * Fraction(float(y[i])) + Fraction(float(z[i]))
        assert got[i] == _round(exact, dtype), i


def _round(exact: Fraction, dtype) -> float:
    """exact rounded to nearest (ties to even) in dtype."""
    if dtype == np.float64:
        return float(exact)  # Fraction -> float is correctly rounded
    lo = np.float32(float(exact))  # within one float32 step of the answer
    candidates = [np.nextafter(lo, np.float32(-np.inf)), lo, np.nextafter(lo, np.float32(np.inf))]
    best = min(candidates, key=lambda c: (abs(Fraction(float(c)) - exact),
                                          int(np.array(c).view(np.int32)) & 1))
    return float(best)


def test_matmul_promotes_like_numpy_and_checks_shapes():
    a = np.ones((2, 3), np.float16)
    assert gemm.matmul(a, np.ones((3, 4), np.float32)).dtype == np.float32
    assert gemm.matmul(a, np.ones((3, 4), np.float64)).dtype == np.float64
    assert gemm.matmul(np.ones((2, 3), np.int8), np.ones((3, 1), np.int8))[0, 0] == 3.0
    with pytest.raises(ValueError, match="do not match"):
        gemm.matmul(np.ones((2, 3)), np.ones((2, 3)))
