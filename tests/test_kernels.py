"""The numba int8 GEMM is bit-exact against its plain-numpy twin."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from berry_edge.hw.kernels import gemm_int8, gemm_int8_reference


@settings(max_examples=40, deadline=None)
@given(m=st.integers(1, 70), k=st.integers(1, 300), n=st.integers(1, 70),
       seed=st.integers(0, 2**31))
def test_random_ragged_shapes(m, k, n, seed):
    rng = np.random.default_rng(seed)
    a = rng.integers(-128, 128, (m, k), dtype=np.int8)
    bt = rng.integers(-128, 128, (n, k), dtype=np.int8)
    np.testing.assert_array_equal(gemm_int8(a, bt), gemm_int8_reference(a, bt))


@pytest.mark.parametrize("va,vb", [(-128, -128), (127, 127), (-128, 127), (127, -128)])
def test_extreme_values(va, vb):
    a = np.full((3, 33), va, dtype=np.int8)
    bt = np.full((5, 33), vb, dtype=np.int8)
    out = gemm_int8(a, bt)
    assert out.dtype == np.int32
    assert (out == 33 * va * vb).all()


def test_accumulation_near_int32_range():
    # 131071 products of (-128)^2 = 2^14 sum to 2^31 - 2^14: one step short of overflow.
    k = 2**17 - 1
    a = np.full((2, k), -128, dtype=np.int8)
    bt = np.full((3, k), -128, dtype=np.int8)
    bt[1] = 127
    out = gemm_int8(a, bt)
    assert out[0, 0] == 2**31 - 2**14
    assert out[0, 1] == -128 * 127 * k
    np.testing.assert_array_equal(out, gemm_int8_reference(a, bt))


def test_wraps_like_int32_past_the_range():
    k = 2**17 + 5
    a = np.full((1, k), -128, dtype=np.int8)
    np.testing.assert_array_equal(gemm_int8(a, a), gemm_int8_reference(a, a))
    assert gemm_int8(a, a)[0, 0] == np.int64(k * 2**14 - 2**32)


def test_non_contiguous_inputs_and_bad_dtypes():
    rng = np.random.default_rng(0)
    a = rng.integers(-128, 128, (40, 30), dtype=np.int8)[::2, ::3]
    bt = rng.integers(-128, 128, (10, 20), dtype=np.int8)[:, ::2]
    np.testing.assert_array_equal(gemm_int8(a, bt), gemm_int8_reference(a, bt))
    with pytest.raises(TypeError):
        gemm_int8(a.astype(np.int16), bt)
    with pytest.raises(ValueError):
        gemm_int8(a, bt[:, :5])
