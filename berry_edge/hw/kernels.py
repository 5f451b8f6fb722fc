"""int8 x int8 -> int32 GEMM kernels of the emulated systolic array, with numpy twins.

A layer is one GEMM: A (M, K) int8 activations (im2col rows for a convolution) times the
weights B^T given as (N, K) int8 (a convolution's (O, C*R*S) or a linear layer's (out, in),
i.e. the row-major order the weights have in the weight SRAM) -> C (M, N) int32.

Arithmetic is exactly that of a fault-free PE array with int32 accumulators: products are
formed in int32 and summed modulo 2^32 (two's complement wrap, like `np.int32` in numpy).
Integer addition is associative, so the order in which the systolic array folds K and N does
not change a single bit: the kernel is free to use the loop order that runs fastest here.
Cycle and access counts of the array are computed in closed form (`berry_edge.hw.systolic`).

Numba typing note: numba widens int8 * int8 to int64; the explicit `np.int32(...)` casts
keep the accumulator 32-bit, which LLVM then vectorizes (vpmaddwd / vpdpwssd on x86).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _dot_int8(x: np.ndarray, y: np.ndarray) -> np.int32:
    acc = np.int32(0)
    for k in range(x.shape[0]):
        acc = np.int32(acc + np.int32(x[k]) * np.int32(y[k]))
    return acc


@numba.njit(cache=True)
def _gemm_int8_numba(a: np.ndarray, bt: np.ndarray, out: np.ndarray) -> None:
    # Weight-row outer loop: one weight row stays in L1 while every activation row streams
    # past it (weight-stationary, as on the array). Single-threaded on purpose: on this
    # 2-core machine `parallel=True` (OpenMP layer) was no faster and its spinning threads
    # slowed the float32 BLAS of the backward pass that runs right after.
    m, n = a.shape[0], bt.shape[0]
    for j in range(n):
        bj = bt[j]
        for i in range(m):
            out[i, j] = _dot_int8(a[i], bj)


def _check(a: np.ndarray, bt: np.ndarray) -> None:
    if a.dtype != np.int8 or bt.dtype != np.int8:
        raise TypeError(f"int8 operands expected, got {a.dtype} and {bt.dtype}")
    if a.ndim != 2 or bt.ndim != 2 or a.shape[1] != bt.shape[1]:
        raise ValueError(f"GEMM shapes do not match: A {a.shape}, B^T {bt.shape}")


def gemm_int8(a: np.ndarray, bt: np.ndarray) -> np.ndarray:
    """C = A @ B (int32, wrapping) for A (M, K) int8 and B^T (N, K) int8; numba kernel."""
    _check(a, bt)
    out = np.empty((a.shape[0], bt.shape[0]), dtype=np.int32)
    _gemm_int8_numba(np.ascontiguousarray(a), np.ascontiguousarray(bt), out)
    return out


def gemm_int8_reference(a: np.ndarray, bt: np.ndarray) -> np.ndarray:
    """Plain-numpy twin of `gemm_int8` (int32 matmul, same wrap-around): the test oracle."""
    _check(a, bt)
    return a.astype(np.int32) @ bt.astype(np.int32).T
