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

from berry_edge.hw.quant import QMAX, peak_bits_nb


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
            # NaN -> 0 explicitly (-inf / inf too): a float-to-int cast of NaN is undefined
            # in LLVM, and AVX2 and AVX-512 code gave different codes
            q = np.float32(0.0) if q != q else min(max(q, np.float32(-QMAX)), np.float32(QMAX))
            out[k] = q


def quantize_per_sample(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric int8 codes of each sample of `x` (B, ...) and the per-sample scales (B,).

    A NaN quotient gets code 0: a NaN input, and -inf or inf in a sample whose peak is
    infinite (the update checks its loss for NaN).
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
    with np.errstate(invalid="ignore"):
        codes = np.clip(np.rint(flat / scale[:, None]), -QMAX, QMAX)
    codes = np.where(np.isnan(codes), np.float32(0.0), codes)
    return codes.astype(np.int8).reshape(x.shape), scale
