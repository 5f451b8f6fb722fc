"""The output stage between two GEMMs: int32 accumulators -> float32 -> int8 codes.

`dequantize_accumulators` turns a layer's int32 GEMM rows into float32 activations
(accumulator x input scale x weight scale + bias) laid out NCHW for a convolution;
`quantize_per_sample` turns a layer's float input into the int8 codes the activation SRAM
holds (symmetric, per sample: scale = max|x| / 127, rounding). Both are numba loops next to
their plain-numpy twins (`*_reference`), held bit-equal by a test: the same float32
operations in the same order, so the device computes the same numbers as numpy would, one
pass over the data instead of five.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import uint64 as u64

from berry_edge.hw.quant import QMAX, peak_bits_nb
from berry_edge.nn.functional import maxpool_forward_reference


@numba.njit(cache=True, nogil=True)
def _dequantize_nb(acc, row_scale, w_scale, bias, pixels, out):
    rows, n = acc.shape
    for row in range(rows):
        b, p = row // pixels, row % pixels
        scale = row_scale[b] * w_scale
        for j in range(n):
            out[b, j, p] = np.float32(acc[row, j]) * scale + bias[j]


def dequantize_accumulators(acc: np.ndarray, x_scale: np.ndarray, w_scale: float,
                            bias: np.ndarray, pixels: int = 1) -> np.ndarray:
    """float32 (B, N, pixels) from int32 GEMM rows (B * pixels, N) in (b, pixel) order.

    Row r of sample b = r // pixels is scaled by x_scale[b] * w_scale (float32), then the
    bias of its output channel is added. A convolution's result reshapes to (B, N, OH, OW)
    for free; a linear layer has pixels = 1.
    """
    batch = len(x_scale)
    if acc.ndim != 2 or acc.shape[0] != batch * pixels or bias.shape != (acc.shape[1],):
        raise ValueError(f"accumulators {acc.shape}, {batch} x-scales x {pixels} pixels and "
                         f"bias {bias.shape} do not match")
    out = np.empty((batch, acc.shape[1], pixels), dtype=np.float32)
    _dequantize_nb(acc, x_scale.astype(np.float32), np.float32(w_scale),
                   bias.astype(np.float32), pixels, out)
    return out


def dequantize_accumulators_reference(acc: np.ndarray, x_scale: np.ndarray, w_scale: float,
                                      bias: np.ndarray, pixels: int = 1) -> np.ndarray:
    """Plain-numpy twin of `dequantize_accumulators`."""
    row_scale = np.repeat(x_scale.astype(np.float32), pixels) * np.float32(w_scale)
    y = acc.astype(np.float32) * row_scale[:, None] + bias.astype(np.float32)
    return np.ascontiguousarray(y.reshape(len(x_scale), pixels, acc.shape[1]).transpose(0, 2, 1))


@numba.njit(cache=True, nogil=True)
def _dequantize_rows_nb(codes, sample_scale, rows_per_sample, out):
    for row in range(codes.shape[0]):
        scale = sample_scale[row // rows_per_sample]
        for k in range(codes.shape[1]):
            out[row, k] = np.float32(codes[row, k]) * scale


def dequantize_rows(codes: np.ndarray, sample_scale: np.ndarray,
                    rows_per_sample: int = 1) -> np.ndarray:
    """float32 values of int8 GEMM input rows (R, K): row r of sample r // rows_per_sample
    times that sample's scale (the im2col rows of a convolution, the inputs of a linear
    layer), in one pass."""
    if codes.ndim != 2 or codes.shape[0] != len(sample_scale) * rows_per_sample:
        raise ValueError(f"codes {codes.shape} do not hold {rows_per_sample} rows for each "
                         f"of {len(sample_scale)} samples")
    out = np.empty(codes.shape, dtype=np.float32)
    _dequantize_rows_nb(np.ascontiguousarray(codes, dtype=np.int8),
                        np.ascontiguousarray(sample_scale, dtype=np.float32),
                        rows_per_sample, out)
    return out


def dequantize_rows_reference(codes: np.ndarray, sample_scale: np.ndarray,
                              rows_per_sample: int = 1) -> np.ndarray:
    """Plain-numpy twin of `dequantize_rows`."""
    row_scale = np.repeat(sample_scale.astype(np.float32), rows_per_sample)
    return codes.astype(np.float32) * row_scale.reshape(-1, 1)


@numba.njit(cache=True, nogil=True)
def _quantize_nb(flat, codes, scales):
    bits, peak_bits = flat.view(np.int32), np.empty(1, np.int32)
    for b in range(flat.shape[0]):
        row, out = flat[b], codes[b]
        # max |x| as an integer max over the sign-cleared float32 bits (`quant.peak_magnitude`:
        # vectorises where a float max does not, 3.6x faster, the same peak)
        top = peak_bits_nb(bits[b])
        peak_bits[0] = top
        peak = peak_bits.view(np.float32)[0]
        if top > np.int32(0x7F800000):  # a NaN: numpy's max is NaN, which gives scale 1
            peak = np.float32(np.nan)
        scale = peak / np.float32(QMAX) if peak > 0 else np.float32(1.0)
        scales[b] = scale
        for k in range(row.size):
            q = np.rint(row[k] / scale)
            out[k] = min(max(q, np.float32(-QMAX)), np.float32(QMAX))


def quantize_per_sample(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric int8 codes of each sample of `x` (B, ...) and the per-sample scales (B,).

    Finite inputs: a NaN gets an undefined code (the update checks its loss for NaN).
    """
    flat = np.ascontiguousarray(x, dtype=np.float32).reshape(x.shape[0], -1)
    codes = np.empty(flat.shape, dtype=np.int8)
    scales = np.empty(x.shape[0], dtype=np.float32)
    _quantize_nb(flat, codes, scales)
    return codes.reshape(x.shape), scales


def quantize_per_sample_reference(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plain-numpy twin of `quantize_per_sample`."""
    flat = np.asarray(x, dtype=np.float32).reshape(x.shape[0], -1)
    peak = np.max(np.abs(flat), axis=1) if flat.shape[1] else np.zeros(x.shape[0], np.float32)
    scale = np.where(peak > 0, peak / np.float32(QMAX), np.float32(1.0)).astype(np.float32)
    codes = np.rint(flat / scale[:, None])
    return np.clip(codes, -QMAX, QMAX).astype(np.int8).reshape(x.shape), scale


@numba.njit(cache=True, nogil=True, inline="always")
def _relu_rows(acc, b, pixels, scale, bias, positive, relu):
    # one sample's GEMM rows (pixel, channel), flat: dequantize, bias, x > 0,
    # np.maximum(x, 0); unsigned offsets (no wraparound checks: the loop vectorises)
    n = bias.size
    for p in range(pixels):
        row, here = (u64(b) * u64(pixels) + u64(p)) * u64(n), u64(p) * u64(n)
        for ch in range(n):
            y = np.float32(acc[row + u64(ch)]) * scale + bias[ch]
            positive[row + u64(ch)] = y > 0
            relu[here + u64(ch)] = np.float32(0.0) if y < 0 else y


@numba.njit(cache=True, nogil=True, inline="always")
def _pool_rows(relu, n, width, kernel, b, out, idx, best, arg):
    # max-pool of one sample's flat (pixel, channel) rows, all channels at once, with
    # numpy's argmax rules (`functional._pool_windows`: the first maximum, the first NaN
    # wins); unsigned offsets as in `_relu_rows`
    oh, ow = out.shape[2], out.shape[3]
    of, xf = out[b].reshape(-1), idx[b].reshape(-1)
    for i in range(oh):
        for j in range(ow):
            first = u64(i * kernel * width + j * kernel) * u64(n)
            for ch in range(n):
                best[ch] = relu[first + u64(ch)]
                arg[ch] = 0
            for r in range(kernel):
                for s in range(kernel):
                    p = u64((i * kernel + r) * width + j * kernel + s) * u64(n)
                    for ch in range(n):
                        v, top = relu[p + u64(ch)], best[ch]
                        win = (v > top) | ((v != v) & (top == top))
                        best[ch] = v if win else top
                        arg[ch] = r * kernel + s if win else arg[ch]
            for ch in range(n):
                at = u64(ch) * u64(oh * ow) + u64(i * ow + j)
                of[at] = best[ch]
                xf[at] = arg[ch]


@numba.njit(cache=True, nogil=True)
def _relu_nb(acc, row_scale, w_scale, bias, positive, out):
    batch, n, pixels = out.shape
    relu = np.empty(pixels * n, np.float32)  # one sample, in L1
    for b in range(batch):
        _relu_rows(acc, b, pixels, row_scale[b] * w_scale, bias, positive, relu)
        plane = out[b].reshape(-1)
        for p in range(pixels):
            for ch in range(n):
                plane[u64(ch) * u64(pixels) + u64(p)] = relu[u64(p) * u64(n) + u64(ch)]


@numba.njit(cache=True, nogil=True)
def _relu_pool_nb(acc, row_scale, w_scale, bias, width, kernel, positive, out, idx):
    batch, n, pixels = out.shape[0], out.shape[1], acc.size // bias.size // out.shape[0]
    relu = np.empty(pixels * n, np.float32)  # one sample, in L1
    best, arg = np.empty(n, np.float32), np.empty(n, np.intp)
    for b in range(batch):
        _relu_rows(acc, b, pixels, row_scale[b] * w_scale, bias, positive, relu)
        if kernel == 2:  # the policies' pool, unrolled at compile time
            _pool_rows(relu, n, width, 2, b, out, idx, best, arg)
        else:
            _pool_rows(relu, n, width, kernel, b, out, idx, best, arg)


def dequantize_relu_pool(acc: np.ndarray, x_scale: np.ndarray, w_scale: float,
                         bias: np.ndarray, out_hw: tuple[int, int], pool: int = 0
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A GEMM layer's output stage with its ReLU, and the max-pool after it, in one pass.

    `acc`, `x_scale`, `w_scale` and `bias` are those of `dequantize_accumulators`, the layer's
    output is (B, N, *out_hw). Returns the output (ReLU'd, then max-pooled with kernel `pool`
    if `pool` > 0), the ReLU's x > 0 mask (B, N, *out_hw) and the pool's winner indices (None
    without a pool): what `dequantize_accumulators`, `np.maximum(y, 0)`, `y > 0` and
    `functional.maxpool_forward` give, without the float tensors in between. The mask is a
    view of the GEMM's (sample, pixel, channel) layout, in which the kernel writes it.
    """
    batch = len(x_scale)
    height, width = out_hw
    if (acc.ndim != 2 or acc.shape[0] != batch * height * width
            or bias.shape != (acc.shape[1],) or pool < 0):
        raise ValueError(f"accumulators {acc.shape}, {batch} x-scales x {out_hw} pixels, bias "
                         f"{bias.shape} and pool {pool} do not match")
    n = acc.shape[1]
    args = (np.ascontiguousarray(acc, dtype=np.int32).reshape(-1), x_scale.astype(np.float32),
            np.float32(w_scale), np.ascontiguousarray(bias, dtype=np.float32))
    positive = np.empty(acc.shape, dtype=np.bool_)
    mask = positive.reshape(batch, height, width, n).transpose(0, 3, 1, 2)
    if not pool:
        out = np.empty((batch, n, height * width), dtype=np.float32)
        _relu_nb(*args, positive.reshape(-1), out)
        return out.reshape(batch, n, height, width), mask, None
    out = np.empty((batch, n, height // pool, width // pool), dtype=np.float32)
    idx = np.empty(out.shape, dtype=np.intp)
    if out.size:
        _relu_pool_nb(*args, width, pool, positive.reshape(-1), out, idx)
    else:
        _relu_nb(*args, positive.reshape(-1),
                 np.empty((batch, n, height * width), dtype=np.float32))
    return out, mask, idx


def dequantize_relu_pool_reference(acc: np.ndarray, x_scale: np.ndarray, w_scale: float,
                                   bias: np.ndarray, out_hw: tuple[int, int], pool: int = 0
                                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Plain-numpy twin of `dequantize_relu_pool`."""
    y = dequantize_accumulators_reference(acc, x_scale, w_scale, bias, out_hw[0] * out_hw[1])
    y = y.reshape(len(x_scale), -1, *out_hw)
    relu = np.maximum(y, 0)
    if not pool:
        return relu, y > 0, None
    out, idx = maxpool_forward_reference(relu, pool)
    return out, y > 0, idx
