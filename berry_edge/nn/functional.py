"""Forward and backward math of the layers, as plain functions over numpy arrays.

Both the float layers (`berry_edge.nn.layers`) and the accelerator's int8 forward
(`berry_edge.accelerator`) use these, so the backward pass that trains on the device is
the very code the gradient checks cover. Tensors are NCHW; a convolution is an im2col GEMM
with M = batch x output pixels, K = C x R x S and N = output channels (docs/architecture.md §2).

The data movers (im2col, col2im, max-pool forward and backward) are numba loops, each next to
its plain-numpy twin (`*_reference`) that a test holds bit-equal: numpy's strided reshapes of
transposed views copied the data several times and were a third of an on-device update.
col2im adds the window contributions of a pixel in the same (r, s) order as its twin, so
even the float sums are identical. The wrappers check the shapes the loops rely on (a loop
does not), and float16, which numba lacks, takes the twin.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import uint64 as u64

from berry_edge.nn.gemm import matmul


def conv_output_size(size: int, kernel: int, stride: int, padding: int) -> int:
    """Output length of one spatial axis: floor((size + 2*padding - kernel) / stride) + 1."""
    return (size + 2 * padding - kernel) // stride + 1


def _numba_can(*arrays: np.ndarray) -> bool:
    return all(a.dtype != np.float16 for a in arrays)


def _check_shape(name: str, got: tuple[int, ...], want: tuple[int, ...]) -> None:
    if tuple(got) != tuple(want):
        raise ValueError(f"{name} has shape {tuple(got)}, expected {tuple(want)}")


def conv_output_hw(x_shape: tuple[int, ...], kernel: int, stride: int,
                   padding: int) -> tuple[int, int]:
    """(OH, OW) of a convolution over a (B, C, H, W) input."""
    return (conv_output_size(x_shape[2], kernel, stride, padding),
            conv_output_size(x_shape[3], kernel, stride, padding))


@numba.njit(cache=True, inline="always")
def _windows(xf, cf, b, c, h, w, oh, ow, kernel, stride):
    # unsigned offsets: numba then drops the negative-index wraparound of every access,
    # which kept LLVM from combining the unrolled byte copies (3.3x faster)
    o, k, uw, us = u64(0), u64(kernel), u64(w), u64(stride)
    for n in range(b):
        for i in range(oh):
            for j in range(ow):
                for ch in range(c):
                    base = ((u64(n) * u64(c) + u64(ch)) * u64(h) + u64(i) * us) * uw + u64(j) * us
                    for r in range(kernel):
                        for s in range(kernel):
                            cf[o + u64(r) * k + u64(s)] = xf[base + u64(r) * uw + u64(s)]
                    o += k * k


UNROLLED_KERNELS = (2, 3, 5)
"""Kernel sizes `im2col_into` copies with unrolled loops (others take the numpy twin)."""


@numba.njit(cache=True, nogil=True)
def im2col_into(x, kernel, stride, oh, ow, cols):
    """The windows of `im2col` written into `cols` (B*OH*OW, C*K*K), for numba callers:
    x already padded (`pad_spatial`) and C-contiguous, kernel in `UNROLLED_KERNELS`."""
    # The window loops only run fast with the kernel size a
    # compile-time constant (LLVM unrolls them): one inlined copy per size, no dispatch cost
    b, c, h, w = x.shape
    xf, cf = x.reshape(-1), cols.reshape(-1)
    if kernel == 2:
        _windows(xf, cf, b, c, h, w, oh, ow, 2, stride)
    elif kernel == 3:
        _windows(xf, cf, b, c, h, w, oh, ow, 3, stride)
    else:
        _windows(xf, cf, b, c, h, w, oh, ow, 5, stride)


def im2col(x: np.ndarray, kernel: int, stride: int, padding: int) -> np.ndarray:
    """(B, C, H, W) -> (B*OH*OW, C*R*S) windows, rows in (b, oh, ow) order, any dtype.

    A numba copy for kernel sizes 2, 3 and 5 (2-3x numpy's on the policies' shapes); other
    sizes take the numpy twin, which beat a numba loop over a variable kernel size.
    """
    if kernel not in UNROLLED_KERNELS or not _numba_can(x):
        return im2col_reference(x, kernel, stride, padding)
    oh, ow = conv_output_hw(x.shape, kernel, stride, padding)
    cols = np.empty((x.shape[0] * oh * ow, x.shape[1] * kernel * kernel), dtype=x.dtype)
    if cols.size:
        im2col_into(np.ascontiguousarray(pad_spatial(x, padding)), kernel, stride, oh, ow, cols)
    return cols


def pad_spatial(x: np.ndarray, padding: int) -> np.ndarray:
    """x zero-padded on both spatial axes (what np.pad gives, without its Python overhead)."""
    if not padding:
        return x
    b, c, h, w = x.shape
    out = np.zeros((b, c, h + 2 * padding, w + 2 * padding), dtype=x.dtype)
    out[:, :, padding:padding + h, padding:padding + w] = x
    return out


def im2col_reference(x: np.ndarray, kernel: int, stride: int, padding: int) -> np.ndarray:
    """Plain-numpy twin of `im2col` (pad, strided window view, copy)."""
    b, c, _, _ = x.shape
    oh, ow = conv_output_hw(x.shape, kernel, stride, padding)
    x = np.pad(x, ((0, 0), (0, 0), (padding, padding), (padding, padding)))
    sb, sc, sh, sw = x.strides
    windows = np.lib.stride_tricks.as_strided(
        x, shape=(b, oh, ow, c, kernel, kernel),
        strides=(sb, sh * stride, sw * stride, sc, sh, sw), writeable=False)
    return np.ascontiguousarray(windows).reshape(b * oh * ow, c * kernel * kernel)


@numba.njit(cache=True, nogil=True)
def _col2im_nb(cols, kernel, stride, padding, oh, ow, dx):
    b, c, h, w = dx.shape
    # every pixel sums its windows in (r, s) order, as the twin does
    for r in range(kernel):
        for s in range(kernel):
            for n in range(b):
                for i in range(oh):
                    y = i * stride + r - padding
                    if y < 0 or y >= h:
                        continue
                    for j in range(ow):
                        z = j * stride + s - padding
                        if z < 0 or z >= w:
                            continue
                        row = (n * oh + i) * ow + j
                        for ch in range(c):
                            dx[n, ch, y, z] += cols[row, (ch * kernel + r) * kernel + s]


def col2im(cols: np.ndarray, x_shape: tuple[int, ...], kernel: int, stride: int,
           padding: int) -> np.ndarray:
    """Adjoint of `im2col`: sums each window's gradient back onto the input pixels."""
    if not _numba_can(cols):
        return col2im_reference(cols, x_shape, kernel, stride, padding)
    oh, ow = conv_output_hw(x_shape, kernel, stride, padding)
    _check_shape("cols", cols.shape, (x_shape[0] * oh * ow, x_shape[1] * kernel * kernel))
    dx = np.zeros(x_shape, dtype=cols.dtype)
    _col2im_nb(np.ascontiguousarray(cols), kernel, stride, padding, oh, ow, dx)
    return dx


def col2im_reference(cols: np.ndarray, x_shape: tuple[int, ...], kernel: int, stride: int,
                     padding: int) -> np.ndarray:
    """Plain-numpy twin of `col2im`."""
    b, c, h, w = x_shape
    oh, ow = conv_output_hw(x_shape, kernel, stride, padding)
    windows = cols.reshape(b, oh, ow, c, kernel, kernel)
    dx = np.zeros((b, c, h + 2 * padding, w + 2 * padding), dtype=cols.dtype)
    for r in range(kernel):
        for s in range(kernel):
            dx[:, :, r:r + stride * oh:stride, s:s + stride * ow:stride] += (
                windows[:, :, :, :, r, s].transpose(0, 3, 1, 2))
    if padding:
        dx = dx[:, :, padding:-padding, padding:-padding]
    return dx


def gemm_rows_to_nchw(y: np.ndarray, batch: int, oh: int, ow: int) -> np.ndarray:
    """(B*OH*OW, N) GEMM output -> (B, N, OH, OW)."""
    return y.reshape(batch, oh, ow, -1).transpose(0, 3, 1, 2)


def nchw_to_gemm_rows(dy: np.ndarray) -> np.ndarray:
    """(B, N, OH, OW) -> (B*OH*OW, N), the inverse of `gemm_rows_to_nchw`."""
    return np.ascontiguousarray(dy.transpose(0, 2, 3, 1)).reshape(-1, dy.shape[1])


def conv_backward(dy: np.ndarray, cols: np.ndarray, w: np.ndarray, x_shape: tuple[int, ...],
                  stride: int, padding: int, need_dx: bool = True
                  ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """Gradients of a convolution given its output gradient `dy` (B, O, OH, OW).

    `cols` are the im2col windows of the input that was used, `w` (O, C, R, S) the weights
    that were used. Returns (dx or None, dw, db); the GEMMs sum in `gemm.matmul`'s fixed
    order.
    """
    rows = nchw_to_gemm_rows(dy)
    dw = matmul(rows.T, cols).reshape(w.shape)
    db = rows.sum(axis=0)
    dx = None
    if need_dx:
        dcols = matmul(rows, w.reshape(w.shape[0], -1))
        dx = col2im(dcols, x_shape, w.shape[2], stride, padding)
    return dx, dw, db


def linear_backward(dy: np.ndarray, x: np.ndarray, w: np.ndarray, need_dx: bool = True
                    ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """Gradients of y = x @ w.T + b for w of shape (out, in). Returns (dx or None, dw, db);
    the GEMMs sum in `gemm.matmul`'s fixed order."""
    dx = matmul(dy, w) if need_dx else None
    return dx, matmul(dy.T, x), dy.sum(axis=0)


@numba.njit(cache=True, nogil=True, inline="always")
def _pool_windows(x, kernel, out, idx):
    b, c, oh, ow = out.shape
    for n in range(b):
        for ch in range(c):
            for i in range(oh):
                for j in range(ow):
                    best = x[n, ch, i * kernel, j * kernel]
                    arg = 0
                    for r in range(kernel):
                        for s in range(kernel):
                            v = x[n, ch, i * kernel + r, j * kernel + s]
                            # numpy's argmax: the first maximum, and the first NaN wins;
                            # selects, not branches (2.2x faster: no mispredictions)
                            win = (v > best) | ((v != v) & (best == best))
                            best = v if win else best
                            arg = r * kernel + s if win else arg
                    out[n, ch, i, j] = best
                    idx[n, ch, i, j] = arg


@numba.njit(cache=True, nogil=True)
def _maxpool_nb(x, kernel, out, idx):
    # the policies' 2x2 pool with the kernel size a compile-time constant, so LLVM unrolls
    # the window (as im2col does), 2x faster; other sizes take the generic loop
    if kernel == 2:
        _pool_windows(x, 2, out, idx)
    else:
        _pool_windows(x, kernel, out, idx)


def maxpool_forward(x: np.ndarray, kernel: int) -> tuple[np.ndarray, np.ndarray]:
    """Non-overlapping max-pool (stride = kernel, remainder rows/columns dropped).

    Returns the pooled tensor and the flat index (0..kernel^2-1) of the winner of each
    window, for the backward pass. Works on any dtype (also on int8 codes: max commutes
    with a monotone quantizer).
    """
    if not _numba_can(x):
        return maxpool_forward_reference(x, kernel)
    b, c, h, w = x.shape
    out = np.empty((b, c, h // kernel, w // kernel), dtype=x.dtype)
    idx = np.empty(out.shape, dtype=np.intp)
    if out.size:
        _maxpool_nb(x, kernel, out, idx)
    return out, idx


def maxpool_forward_reference(x: np.ndarray, kernel: int) -> tuple[np.ndarray, np.ndarray]:
    """Plain-numpy twin of `maxpool_forward`."""
    b, c, h, w = x.shape
    oh, ow = h // kernel, w // kernel
    win = x[:, :, :oh * kernel, :ow * kernel].reshape(b, c, oh, kernel, ow, kernel)
    win = win.transpose(0, 1, 2, 4, 3, 5).reshape(b, c, oh, ow, kernel * kernel)
    idx = win.argmax(axis=-1)
    return np.take_along_axis(win, idx[..., None], axis=-1)[..., 0], idx


@numba.njit(cache=True, nogil=True)
def _maxpool_backward_nb(dy, idx, kernel, dx):
    b, c, oh, ow = dy.shape
    for n in range(b):
        for ch in range(c):
            for i in range(oh):
                for j in range(ow):
                    k = idx[n, ch, i, j]
                    dx[n, ch, i * kernel + k // kernel, j * kernel + k % kernel] = dy[n, ch, i, j]


def maxpool_backward(dy: np.ndarray, idx: np.ndarray, x_shape: tuple[int, ...],
                     kernel: int, channels_last: bool = False) -> np.ndarray:
    """Routes each window's gradient to its winner; other inputs get zero. `channels_last`:
    dx (B, C, H, W) is a view of a (B, H, W, C) array (the layout of a GEMM's rows)."""
    if not _numba_can(dy):
        return maxpool_backward_reference(dy, idx, x_shape, kernel)
    b, c, h, w = x_shape
    _check_shape("dy", dy.shape, (b, c, h // kernel, w // kernel))
    _check_shape("idx", idx.shape, dy.shape)
    if idx.size and not 0 <= idx.min() <= idx.max() < kernel * kernel:
        raise IndexError(f"max-pool winner indices must be in [0, {kernel * kernel})")
    if channels_last:
        dx = np.zeros((b, h, w, c), dtype=dy.dtype).transpose(0, 3, 1, 2)
    else:
        dx = np.zeros(x_shape, dtype=dy.dtype)
    _maxpool_backward_nb(dy, idx, kernel, dx)
    return dx


def maxpool_backward_reference(dy: np.ndarray, idx: np.ndarray, x_shape: tuple[int, ...],
                               kernel: int) -> np.ndarray:
    """Plain-numpy twin of `maxpool_backward`."""
    b, c = x_shape[:2]
    oh, ow = dy.shape[2], dy.shape[3]
    win = np.zeros((b, c, oh, ow, kernel * kernel), dtype=dy.dtype)
    np.put_along_axis(win, idx[..., None], dy[..., None], axis=-1)
    win = win.reshape(b, c, oh, ow, kernel, kernel).transpose(0, 1, 2, 4, 3, 5)
    dx = np.zeros(x_shape, dtype=dy.dtype)
    dx[:, :, :oh * kernel, :ow * kernel] = win.reshape(b, c, oh * kernel, ow * kernel)
    return dx
