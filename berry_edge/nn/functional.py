"""Forward and backward math of the layers, as plain functions over numpy arrays.

Both the float layers (`berry_edge.nn.layers`) and the accelerator's int8 forward
(`berry_edge.hw.accelerator`) use these, so the backward pass that trains on the device is
the very code the gradient checks cover. Tensors are NCHW; a convolution is an im2col GEMM
with M = batch x output pixels, K = C x R x S and N = output channels (ARCHITECTURE §2).
"""

from __future__ import annotations

import numpy as np


def conv_output_size(size: int, kernel: int, stride: int, padding: int) -> int:
    """Output length of one spatial axis: floor((size + 2*padding - kernel) / stride) + 1."""
    return (size + 2 * padding - kernel) // stride + 1


def im2col(x: np.ndarray, kernel: int, stride: int, padding: int) -> np.ndarray:
    """(B, C, H, W) -> (B*OH*OW, C*R*S) windows, rows in (b, oh, ow) order, any dtype."""
    b, c, h, w = x.shape
    oh = conv_output_size(h, kernel, stride, padding)
    ow = conv_output_size(w, kernel, stride, padding)
    if padding:
        x = np.pad(x, ((0, 0), (0, 0), (padding, padding), (padding, padding)))
    sb, sc, sh, sw = x.strides
    windows = np.lib.stride_tricks.as_strided(
        x, shape=(b, oh, ow, c, kernel, kernel),
        strides=(sb, sh * stride, sw * stride, sc, sh, sw), writeable=False)
    return np.ascontiguousarray(windows).reshape(b * oh * ow, c * kernel * kernel)


def col2im(cols: np.ndarray, x_shape: tuple[int, ...], kernel: int, stride: int,
           padding: int) -> np.ndarray:
    """Adjoint of `im2col`: sums each window's gradient back onto the input pixels."""
    b, c, h, w = x_shape
    oh = conv_output_size(h, kernel, stride, padding)
    ow = conv_output_size(w, kernel, stride, padding)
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
    that were used. Returns (dx or None, dw, db).
    """
    rows = nchw_to_gemm_rows(dy)
    dw = (rows.T @ cols).reshape(w.shape)
    db = rows.sum(axis=0)
    dx = None
    if need_dx:
        dcols = rows @ w.reshape(w.shape[0], -1)
        dx = col2im(dcols, x_shape, w.shape[2], stride, padding)
    return dx, dw, db


def linear_backward(dy: np.ndarray, x: np.ndarray, w: np.ndarray, need_dx: bool = True
                    ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """Gradients of y = x @ w.T + b for w of shape (out, in). Returns (dx or None, dw, db)."""
    dx = dy @ w if need_dx else None
    return dx, dy.T @ x, dy.sum(axis=0)


def maxpool_forward(x: np.ndarray, kernel: int) -> tuple[np.ndarray, np.ndarray]:
    """Non-overlapping max-pool (stride = kernel, remainder rows/columns dropped).

    Returns the pooled tensor and the flat index (0..kernel^2-1) of the winner of each
    window, for the backward pass. Works on any dtype (also on int8 codes: max commutes
    with a monotone quantizer).
    """
    b, c, h, w = x.shape
    oh, ow = h // kernel, w // kernel
    win = x[:, :, :oh * kernel, :ow * kernel].reshape(b, c, oh, kernel, ow, kernel)
    win = win.transpose(0, 1, 2, 4, 3, 5).reshape(b, c, oh, ow, kernel * kernel)
    idx = win.argmax(axis=-1)
    return np.take_along_axis(win, idx[..., None], axis=-1)[..., 0], idx


def maxpool_backward(dy: np.ndarray, idx: np.ndarray, x_shape: tuple[int, ...],
                     kernel: int) -> np.ndarray:
    """Routes each window's gradient to its winner; other inputs get zero."""
    b, c = x_shape[:2]
    oh, ow = dy.shape[2], dy.shape[3]
    win = np.zeros((b, c, oh, ow, kernel * kernel), dtype=dy.dtype)
    np.put_along_axis(win, idx[..., None], dy[..., None], axis=-1)
    win = win.reshape(b, c, oh, ow, kernel, kernel).transpose(0, 1, 2, 4, 3, 5)
    dx = np.zeros(x_shape, dtype=dy.dtype)
    dx[:, :, :oh * kernel, :ow * kernel] = win.reshape(b, c, oh * kernel, ow * kernel)
    return dx
