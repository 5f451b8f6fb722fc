"""The fused output stage of a GEMM layer followed by a ReLU (and a max-pool): one pass.

`dequantize_relu_pool` turns a layer's int32 GEMM rows into its ReLU'd (and max-pooled)
float32 output, with the ReLU's mask and the pool's winners for the backward pass: what
`hw.requant.dequantize_accumulators`, `np.maximum(y, 0)`, `y > 0` and
`nn.functional.maxpool_forward` compute one after the other, without the float tensors in
between (the first convolution of C3F2: 0.61 -> 0.25 ms). `gemm_relu_pool` runs the layer's int8
GEMM and this stage in one numba call, `conv_relu_pool` a convolution's im2col too: each
call of a `nogil` kernel hands the GIL over,
and in BERRY's two passes on two threads every hand-over may wait for the other thread.
Numba kernels next to their plain-numpy twins, the unfused chains, which tests hold
bit-equal.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import uint64 as u64

from berry_edge.hw.kernels import gemm_int8, gemm_int8_reference, gemm_int8_vnni_into, use_vnni
from berry_edge.hw.requant import dequantize_accumulators_reference
from berry_edge.nn import functional as F
from berry_edge.nn.functional import maxpool_forward_reference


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


def _channels_first(positive: np.ndarray, batch: int, height: int, width: int) -> np.ndarray:
    """The ReLU mask, written in the GEMM's (sample, pixel, channel) rows, as a (B, N, H, W)
    view."""
    return positive.reshape(batch, height, width, -1).transpose(0, 3, 1, 2)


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
    mask = _channels_first(positive, batch, height, width)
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


@numba.njit(cache=True, nogil=True)
def _gemm_relu_pool_nb(a, bt, acc, row_scale, w_scale, bias, width, pool, positive, out, idx):
    gemm_int8_vnni_into(a, bt, acc)
    flat = acc.reshape(-1)
    if pool:
        _relu_pool_nb(flat, row_scale, w_scale, bias, width, pool, positive, out, idx)
    else:
        _relu_nb(flat, row_scale, w_scale, bias, positive,
                 out.reshape(out.shape[0], out.shape[1], -1))


_NO_INDEX = np.empty((0, 0, 0, 0), dtype=np.intp)
"""The pool-index argument of the kernels when there is no pool."""


def _stage_buffers(batch: int, n: int, height: int, width: int, pool: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The int32 accumulators, the ReLU mask, the output and (with a pool) its argmax
    indices of a fused layer with `n` output channels on a height x width map."""
    m = batch * height * width
    acc = np.empty((m, n), dtype=np.int32)
    positive = np.empty((m, n), dtype=np.bool_)
    if not pool:
        return acc, positive, np.empty((batch, n, height, width), dtype=np.float32), None
    out = np.empty((batch, n, height // pool, width // pool), dtype=np.float32)
    return acc, positive, out, np.empty(out.shape, dtype=np.intp)


def gemm_relu_pool(a: np.ndarray, bt: np.ndarray, x_scale: np.ndarray, w_scale: float,
                   bias: np.ndarray, out_hw: tuple[int, int], pool: int = 0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """`dequantize_relu_pool` of the int8 GEMM `hw.kernels.gemm_int8(a, bt)`, in one numba
    call where the VNNI kernel runs (else the two calls)."""
    m, k = a.shape
    n = bt.shape[0]
    batch = len(x_scale)
    height, width = out_hw
    if (pool < 0 or m != batch * height * width or bt.ndim != 2 or bt.shape[1] != k
            or a.dtype != np.int8 or bt.dtype != np.int8 or bias.shape != (n,)
            or not (m and n and k and use_vnni(m, k, n))
            or (pool and min(height, width) < pool)):
        return dequantize_relu_pool(gemm_int8(a, bt), x_scale, w_scale, bias, out_hw, pool)
    acc, positive, out, idx = _stage_buffers(batch, n, height, width, pool)
    _gemm_relu_pool_nb(np.ascontiguousarray(a), np.ascontiguousarray(bt), acc,
                       x_scale.astype(np.float32), np.float32(w_scale),
                       np.ascontiguousarray(bias, dtype=np.float32), width, pool,
                       positive.reshape(-1), out, _NO_INDEX if idx is None else idx)
    return out, _channels_first(positive, batch, height, width), idx


def gemm_relu_pool_reference(a: np.ndarray, bt: np.ndarray, x_scale: np.ndarray,
                             w_scale: float, bias: np.ndarray, out_hw: tuple[int, int],
                             pool: int = 0
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Plain-numpy twin of `gemm_relu_pool`."""
    return dequantize_relu_pool_reference(gemm_int8_reference(a, bt), x_scale, w_scale, bias,
                                          out_hw, pool)


@numba.njit(cache=True, nogil=True)
def _conv_relu_pool_nb(xp, kernel, stride, oh, ow, cols, bt, acc, row_scale, w_scale, bias,
                       pool, positive, out, idx):
    F.im2col_into(xp, kernel, stride, oh, ow, cols)
    _gemm_relu_pool_nb(cols, bt, acc, row_scale, w_scale, bias, ow, pool, positive, out, idx)


def conv_relu_pool(codes: np.ndarray, kernel: int, stride: int, padding: int, bt: np.ndarray,
                   x_scale: np.ndarray, w_scale: float, bias: np.ndarray, pool: int = 0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """A convolution's im2col rows of its int8 input `codes` (B, C, H, W), then
    `gemm_relu_pool` of them with the weights `bt` (O, C*R*S): (cols, *that result), in one
    numba call where the numba im2col and the VNNI kernel run (else in turn)."""
    batch = codes.shape[0]
    oh, ow = F.conv_output_hw(codes.shape, kernel, stride, padding)
    m, k, n = batch * oh * ow, codes.shape[1] * kernel * kernel, bt.shape[0]
    if (kernel not in F.UNROLLED_KERNELS or codes.dtype != np.int8 or bt.dtype != np.int8
            or bt.shape != (n, k) or bias.shape != (n,) or len(x_scale) != batch
            or pool < 0 or (pool and min(oh, ow) < pool)
            or not (m and n and k and use_vnni(m, k, n))):
        cols = F.im2col(codes, kernel, stride, padding)
        return (cols, *gemm_relu_pool(cols, bt, x_scale, w_scale, bias, (oh, ow), pool))
    cols = np.empty((m, k), dtype=np.int8)
    acc, positive, out, idx = _stage_buffers(batch, n, oh, ow, pool)
    _conv_relu_pool_nb(np.ascontiguousarray(F.pad_spatial(codes, padding)), kernel, stride, oh, ow,
                       cols, np.ascontiguousarray(bt), acc, x_scale.astype(np.float32),
                       np.float32(w_scale), np.ascontiguousarray(bias, dtype=np.float32),
                       pool, positive.reshape(-1), out, _NO_INDEX if idx is None else idx)
    return cols, out, _channels_first(positive, batch, oh, ow), idx


def conv_relu_pool_reference(codes: np.ndarray, kernel: int, stride: int, padding: int,
                             bt: np.ndarray, x_scale: np.ndarray, w_scale: float,
                             bias: np.ndarray, pool: int = 0
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Plain-numpy twin of `conv_relu_pool`."""
    cols = F.im2col_reference(codes, kernel, stride, padding)
    out_hw = F.conv_output_hw(codes.shape, kernel, stride, padding)
    return (cols, *gemm_relu_pool_reference(cols, bt, x_scale, w_scale, bias, out_hw, pool))
