"""Elementwise sin, cos, tan and arctan with the same bits on every x86-64 CPU with AVX2.

numpy's ufuncs for these (and exp, log, power, ...) choose a SIMD implementation by CPU when
numpy is imported, and its AVX-512 and AVX2 loops are different approximations, so the last
bits of a result may depend on the CPU. The C library's scalar functions, which Python's
`math` calls, take one code path on every CPU with AVX2 (glibc's libm picks its FMA variant
wherever FMA and AVX2 are both present, and every AVX2 CPU has FMA). These helpers apply them
element by element; the world, the camera, the planner and the flight chain use them wherever
a value reaches a published number (docs/architecture.md §9). The arrays here are small (a
camera's 48 columns, a step's 25 actions), where the Python loop costs microseconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np


def _elementwise(fn: Callable[[float], float], x: np.ndarray | float) -> np.ndarray:
    values = np.asarray(x, dtype=np.float64)
    out = np.fromiter(map(fn, values.ravel().tolist()), dtype=np.float64, count=values.size)
    return out.reshape(values.shape)


def sin(x: np.ndarray | float) -> np.ndarray:
    """math.sin of every element (float64)."""
    return _elementwise(math.sin, x)


def cos(x: np.ndarray | float) -> np.ndarray:
    """math.cos of every element (float64)."""
    return _elementwise(math.cos, x)


def tan(x: np.ndarray | float) -> np.ndarray:
    """math.tan of every element (float64)."""
    return _elementwise(math.tan, x)


def arctan(x: np.ndarray | float) -> np.ndarray:
    """math.atan of every element (float64)."""
    return _elementwise(math.atan, x)


def dot3(a: np.ndarray, b: np.ndarray) -> float:
    """a[0] b[0] + a[1] b[1] + a[2] b[2], summed left to right in float64 (numpy's `@` on
    vectors calls BLAS, whose kernel and rounding follow the CPU)."""
    return float(a[0]) * float(b[0]) + float(a[1]) * float(b[1]) + float(a[2]) * float(b[2])
