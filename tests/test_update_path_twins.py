"""The numba data movers and output-stage kernels of an update equal their numpy twins, bit
for bit, on random shapes, strides, paddings and dtypes (also non-contiguous inputs)."""

from __future__ import annotations

import numpy as np
import pytest

from berry_edge.accelerator import output_stage
from berry_edge.hw import quant, requant
from berry_edge.nn import functional as F
from berry_edge.nn import gemm


def _shapes(seed: int):
    rng = np.random.default_rng(seed)
    b, c = rng.integers(1, 5), rng.integers(1, 6)
    kernel, stride, padding = rng.integers(1, 6), rng.integers(1, 4), rng.integers(0, 3)
    h = rng.integers(max(1, kernel - 2 * padding), 14)
    w = rng.integers(max(1, kernel - 2 * padding), 14)
    return rng, (int(b), int(c), int(h), int(w)), int(kernel), int(stride), int(padding)


def _transposed(x: np.ndarray) -> np.ndarray:
    """The same values NCHW, stored NHWC (what a GEMM's rows look like)."""
    return np.ascontiguousarray(x.transpose(0, 2, 3, 1)).transpose(0, 3, 1, 2)


@pytest.mark.parametrize("seed", range(40))
def test_col2im_equals_twin(seed):
    rng, shape, kernel, stride, padding = _shapes(seed)
    dtype = (np.float32, np.float64)[seed % 2]
    rows = len(F.im2col(np.zeros(shape, dtype), kernel, stride, padding))
    cols = rng.standard_normal((rows, shape[1] * kernel * kernel)).astype(dtype)
    got = F.col2im(cols, shape, kernel, stride, padding)
    assert got.dtype == dtype
    np.testing.assert_array_equal(got, F.col2im_reference(cols, shape, kernel, stride, padding))


@pytest.mark.parametrize("seed", range(40))
def test_maxpool_forward_and_backward_equal_twins(seed):
    rng, shape, _, _, _ = _shapes(seed)
    kernel = int(rng.integers(1, 4))
    if min(shape[2:]) < kernel:
        shape = (*shape[:2], kernel + 1, kernel + 2)
    if seed % 3 == 0:  # int8 codes with many ties
        x = rng.integers(-3, 3, shape).astype(np.int8)
    else:
        x = rng.standard_normal(shape).astype(np.float32)
        x[rng.random(shape) < 0.05] = np.nan
        x[rng.random(shape) < 0.1] = 0.0
    for xx in (x, _transposed(x)):
        y, idx = F.maxpool_forward(xx, kernel)
        y_ref, idx_ref = F.maxpool_forward_reference(xx, kernel)
        np.testing.assert_array_equal(y, y_ref)
        np.testing.assert_array_equal(idx, idx_ref)
    dy = rng.standard_normal(y.shape).astype(np.float32)
    want = F.maxpool_backward_reference(dy, idx, shape, kernel)
    np.testing.assert_array_equal(F.maxpool_backward(dy, idx, shape, kernel), want)
    channels_last = F.maxpool_backward(dy, idx, shape, kernel, channels_last=True)
    np.testing.assert_array_equal(channels_last, want)
    assert channels_last.transpose(0, 2, 3, 1).flags.c_contiguous


@pytest.mark.parametrize("seed", range(30))
def test_dequantize_accumulators_equals_twin(seed):
    rng = np.random.default_rng(seed)
    batch, n, pixels = (int(v) for v in rng.integers(1, 9, 3))
    acc = rng.integers(-2**31, 2**31, (batch * pixels, n), dtype=np.int64).astype(np.int32)
    if seed % 2:
        acc = acc // 1000
    x_scale = rng.random(batch).astype(np.float32) * 0.1
    w_scale = float(rng.random() * 0.01)
    bias = rng.standard_normal(n).astype(np.float32)
    got = requant.dequantize_accumulators(acc, x_scale, w_scale, bias, pixels)
    assert got.dtype == np.float32 and got.flags.c_contiguous
    np.testing.assert_array_equal(
        got, requant.dequantize_accumulators_reference(acc, x_scale, w_scale, bias, pixels))


def _assert_outputs_equal(got: tuple, want: tuple, pool: int) -> None:
    """A fused kernel's outputs equal its twin's: same shapes, dtypes and bits (no pool
    indices without a pool)."""
    for g, w in zip(got, want, strict=True):
        if w is None:
            assert g is None and not pool
            continue
        assert g.shape == w.shape and g.dtype == w.dtype
        np.testing.assert_array_equal(g, w)


@pytest.mark.parametrize("seed", range(40))
def test_dequantize_relu_pool_equals_twin(seed):
    """The fused output stage (dequantize, bias, ReLU, max-pool) equals its twin, which is
    the unfused chain, on values with many zeros, ties and (through an infinite input
    scale) infinities and NaNs (0 x inf)."""
    rng = np.random.default_rng(seed)
    batch, n, height, width = (int(v) for v in rng.integers(1, 8, 4))
    pool = int(rng.integers(0, 4))
    acc = rng.integers(-300, 300, (batch * height * width, n)).astype(np.int32)
    acc[rng.random(acc.shape) < 0.2] = 0
    x_scale = rng.random(batch).astype(np.float32) * 0.1
    if seed % 5 == 1:
        x_scale[0] = np.inf
    bias = rng.standard_normal(n).astype(np.float32)
    bias[rng.random(n) < 0.3] = 0.0
    w_scale = float(rng.random() * 0.01)
    with np.errstate(invalid="ignore"):
        got = output_stage.dequantize_relu_pool(acc, x_scale, w_scale, bias, (height, width), pool)
        want = output_stage.dequantize_relu_pool_reference(acc, x_scale, w_scale, bias,
                                                      (height, width), pool)
    _assert_outputs_equal(got, want, pool)
    with pytest.raises(ValueError, match="do not match"):
        output_stage.dequantize_relu_pool(acc, x_scale, w_scale, bias, (height + 1, width), pool)


@pytest.mark.parametrize("seed", range(30))
def test_gemm_relu_pool_equals_twin(seed):
    """The int8 GEMM and the fused output stage in one call equal the unfused numpy chain,
    on shapes that take the one-call VNNI path and shapes that fall back to two calls."""
    rng = np.random.default_rng(seed)
    batch, height, width = (int(v) for v in rng.integers(1, 8, 3))
    n, k = int(rng.integers(1, 40)), int(rng.integers(1, 80))
    pool = int(rng.integers(0, 3))
    a = rng.integers(-128, 128, (batch * height * width, k)).astype(np.int8)
    bt = rng.integers(-128, 128, (n, k)).astype(np.int8)
    x_scale = rng.random(batch).astype(np.float32) * 0.1
    bias = rng.standard_normal(n).astype(np.float32)
    args = (a, bt, x_scale, float(rng.random() * 0.01), bias, (height, width), pool)
    got = output_stage.gemm_relu_pool(*args)
    want = output_stage.gemm_relu_pool_reference(*args)
    _assert_outputs_equal(got, want, pool)


@pytest.mark.parametrize("seed", range(40))
def test_conv_relu_pool_equals_twin(seed):
    """im2col, the int8 GEMM and the fused output stage in one call equal the numpy chain
    (im2col rows included), on one-call shapes and on the fallbacks (kernel size 4, no
    VNNI path, an empty pool)."""
    rng, shape, kernel, stride, padding = _shapes(seed)
    if seed % 4:
        kernel = (2, 3, 5)[seed % 3]
        shape = (*shape[:2], max(shape[2], kernel), max(shape[3], kernel))
    codes = rng.integers(-128, 128, shape).astype(np.int8)
    n = int(rng.integers(1, 20))
    bt = rng.integers(-128, 128, (n, shape[1] * kernel * kernel)).astype(np.int8)
    x_scale = rng.random(shape[0]).astype(np.float32) * 0.1
    bias = rng.standard_normal(n).astype(np.float32)
    args = (codes, kernel, stride, padding, bt, x_scale, float(rng.random() * 0.01), bias,
            int(rng.integers(0, 3)))
    got = output_stage.conv_relu_pool(*args)
    want = output_stage.conv_relu_pool_reference(*args)
    for g, w in zip(got, want, strict=True):
        if w is None:
            assert g is None
            continue
        assert g.shape == w.shape and g.dtype == w.dtype
        np.testing.assert_array_equal(g, w)


@pytest.mark.parametrize("seed", range(30))
def test_quantize_per_sample_equals_twin(seed):
    rng = np.random.default_rng(seed)
    shape = tuple(int(v) for v in rng.integers(1, 7, int(rng.integers(2, 5))))
    x = (rng.standard_normal(shape) * 10.0 ** rng.integers(-3, 3)).astype(np.float32)
    x[0] = -0.0 if seed % 2 else 0.0  # an all-zero sample gets scale 1
    if seed % 7 == 3 and shape[0] > 2:  # an infinite peak: scale inf, as numpy computes
        x.reshape(shape[0], -1)[2, 0] = -np.inf
    if seed % 3 == 0:  # exact halves of the step: round half to even in both
        x = np.round(x * 2) / 2
        x.reshape(shape[0], -1)[:, 0] = 127.0
    if seed % 4 == 1:
        x = _transposed(x) if x.ndim == 4 else x.T.copy().T
    nan_sample = seed % 5 == 2 and shape[0] > 1
    if nan_sample:  # a NaN sample gets scale 1 (its codes are undefined)
        x.reshape(shape[0], -1)[1, -1] = np.nan
    codes, scales = requant.quantize_per_sample(x)
    codes_ref, scales_ref = requant.quantize_per_sample_reference(x)
    np.testing.assert_array_equal(scales, scales_ref)
    np.testing.assert_array_equal(codes, codes_ref)  # NaN quotients too: code 0 in both
    assert codes.dtype == np.int8 and scales[0] == 1.0 and (not nan_sample or scales[1] == 1.0)


def test_shapes_the_loops_rely_on_are_checked():
    with pytest.raises(ValueError, match="cols"):
        F.col2im(np.zeros((3, 9), np.float32), (1, 1, 4, 4), 3, 1, 0)
    dy = np.zeros((1, 1, 2, 2), np.float32)
    with pytest.raises(IndexError, match="winner"):
        F.maxpool_backward(dy, np.full(dy.shape, 7), (1, 1, 4, 4), 2)
    with pytest.raises(ValueError, match="dy"):
        F.maxpool_backward(dy, np.zeros(dy.shape, np.intp), (1, 1, 6, 6), 2)
    with pytest.raises(ValueError, match="do not match"):
        requant.dequantize_accumulators(np.zeros((5, 3), np.int32), np.ones(2, np.float32),
                                        0.1, np.zeros(3, np.float32), pixels=2)


def test_float16_takes_the_twins():
    x = np.random.default_rng(0).standard_normal((2, 2, 6, 6)).astype(np.float16)
    np.testing.assert_array_equal(F.im2col(x, 3, 1, 1), F.im2col_reference(x, 3, 1, 1))
    y, idx = F.maxpool_forward(x, 2)
    np.testing.assert_array_equal(y, F.maxpool_forward_reference(x, 2)[0])
    assert F.maxpool_backward(y, idx, x.shape, 2).dtype == np.float16
    cols = F.im2col(x, 3, 1, 0)
    assert F.col2im(cols, x.shape, 3, 1, 0).dtype == np.float16
    np.testing.assert_array_equal(quant.quantize_codes(x, 0.01),
                                  quant.quantize_codes_reference(x, 0.01))


@pytest.mark.parametrize("seed", range(20))
def test_quantize_codes_equals_twin(seed):
    rng = np.random.default_rng(seed)
    shape = tuple(int(v) for v in rng.integers(1, 20, int(rng.integers(1, 4))))
    w = rng.standard_normal(shape).astype((np.float32, np.float64)[seed % 2])
    scale = float(np.abs(w).max() / 127 * rng.uniform(0.5, 1.5))  # < 1 saturates
    half = np.round(w / scale) * scale + scale / 2  # ties of the rounding
    for x in (w, half.astype(w.dtype), w.T):
        np.testing.assert_array_equal(quant.quantize_codes(x, scale),
                                      quant.quantize_codes_reference(x, scale))


@pytest.mark.parametrize("seed", range(40))
def test_im2col_equals_twin(seed):
    rng, shape, _, stride, padding = _shapes(seed)
    kernel = (2, 3, 5)[seed % 3]  # the numba sizes (others take the twin itself)
    shape = (*shape[:2], max(shape[2], kernel), max(shape[3], kernel))
    x = rng.integers(-128, 128, shape).astype((np.int8, np.float32, np.float64)[seed % 3])
    for xx in (x, _transposed(x)):
        got = F.im2col(xx, kernel, stride, padding)
        assert got.dtype == x.dtype and got.flags.c_contiguous
        np.testing.assert_array_equal(got, F.im2col_reference(xx, kernel, stride, padding))


@pytest.mark.parametrize("seed", range(20))
def test_dequantize_and_dequantize_rows_equal_twins(seed):
    rng = np.random.default_rng(seed)
    samples, rows, k = (int(v) for v in rng.integers(1, 7, 3))
    codes = rng.integers(-128, 128, (samples * rows, k)).astype(np.int8)
    scale = rng.uniform(1e-4, 2, samples).astype(np.float32)
    np.testing.assert_array_equal(requant.dequantize_rows(codes, scale, rows),
                                  requant.dequantize_rows_reference(codes, scale, rows))
    w = codes.reshape(samples, rows, k)[:, ::-1]  # non-contiguous codes
    s = float(rng.uniform(1e-4, 1))
    got = quant.dequantize(w, s)
    assert got.shape == w.shape and got.dtype == np.float32
    np.testing.assert_array_equal(got, quant.dequantize_reference(w, s))
    with pytest.raises(ValueError):
        requant.dequantize_rows(codes, scale, rows + 1)


@pytest.mark.parametrize("seed", range(12))
def test_peak_magnitude_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    w = (rng.standard_normal(int(rng.integers(1, 3000))) * 10.0 ** rng.integers(-40, 30)
         ).astype(np.float32)
    if seed % 4 == 1:
        w[int(rng.integers(w.size))] = -np.inf
    if seed % 4 == 2:
        w[:] = -0.0
    expected = float(np.max(np.abs(w)))
    assert quant.peak_magnitude(w) == expected
    assert quant.peak_magnitude(w.reshape(1, -1)[:, ::-1]) == expected
    w[0] = np.nan
    assert np.isnan(quant.peak_magnitude(w))
    assert quant.peak_magnitude(w.astype(np.float64)[1:]) == float(np.max(np.abs(w[1:])))


@pytest.mark.parametrize("shape", [(4, 16, 22, 22), (3, 32, 9, 9), (2, 64, 4, 4)])
def test_conv_backward_gemms_are_the_fixed_order_twin_bit_for_bit(shape):
    """`conv_backward`'s dw and dx GEMMs sum in `gemm.matmul`'s order (its numpy twin),
    bit for bit, on the policies' convolution shapes."""
    rng = np.random.default_rng(shape[1])
    dy = rng.standard_normal(shape).astype(np.float32)
    cols = rng.standard_normal((shape[0] * shape[2] * shape[3], 25)).astype(np.float32)
    w = rng.standard_normal((shape[1], 1, 5, 5)).astype(np.float32)
    x_shape = (shape[0], 1, 2 * shape[2] + 3, 2 * shape[3] + 3)
    dx, dw, _ = F.conv_backward(dy, cols, w, x_shape, 2, 0)
    rows = F.nchw_to_gemm_rows(dy)
    np.testing.assert_array_equal(dw, gemm.matmul_reference(rows.T, cols).reshape(w.shape))
    want_dx = F.col2im_reference(gemm.matmul_reference(rows, w.reshape(shape[1], -1)), x_shape,
                                 5, 2, 0)
    np.testing.assert_array_equal(dx, want_dx)


def test_linear_backward_gemms_are_the_fixed_order_twin_bit_for_bit():
    rng = np.random.default_rng(3)
    dy = rng.standard_normal((32, 1024)).astype(np.float32)
    x = rng.standard_normal((32, 1028)).astype(np.float32)
    w = rng.standard_normal((1024, 1028)).astype(np.float32)
    dx, dw, db = F.linear_backward(dy, x, w)
    np.testing.assert_array_equal(dx, gemm.matmul_reference(dy, w))
    np.testing.assert_array_equal(dw, gemm.matmul_reference(dy.T, x))
    np.testing.assert_array_equal(db, dy.sum(axis=0))


def test_nan_weights_get_code_zero_in_kernel_and_twin():
    w = np.array([np.nan, 1.0, -np.nan, -2.0, np.inf, -np.inf], np.float32)
    codes = quant.quantize_codes(w, 0.01)
    np.testing.assert_array_equal(codes, quant.quantize_codes_reference(w, 0.01))
    np.testing.assert_array_equal(codes, [0, 100, 0, -127, 127, -127])
