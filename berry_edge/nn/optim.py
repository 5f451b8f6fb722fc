"""Optimizers over flat parameter dicts ({name: array}), updating the arrays in place.

The state (Adam moments, step count) is keyed by parameter name; on the accelerator it lives
with the float master weights in the protected nominal-voltage domain (docs/architecture.md §3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numba import njit


def clip_grad_norm(grads: Mapping[str, np.ndarray], max_norm: float) -> float:
    """Scales all gradients in place so their global L2 norm is <= max_norm; returns the norm
    (summed in float64 in `sum_squares`' fixed order, gradient by gradient in dict order)."""
    norm = math.sqrt(sum(sum_squares(g) for g in grads.values()))
    if norm > max_norm:
        for g in grads.values():
            g *= max_norm / (norm + 1e-12)
    return norm


_LANES = 8


def sum_squares(x: np.ndarray) -> float:
    """sum(x^2) in float64 in `lane_sum`'s fixed order. BLAS's dot product sums in an order
    of its CPU kernel's choosing; this order is the same on every CPU."""
    return lane_sum(x, 0.0, square=True)


def lane_sum(x: np.ndarray, center: float = 0.0, square: bool = False) -> float:
    """sum(v) over the elements of x, v = x - center (squared if `square`), in float64 in a
    fixed order: element i goes to lane i % 8 of the first 8 * (n // 8) (each lane summed in
    index order), the lanes are folded by halves (lane l += lane l + w for w = 4, 2, 1), then
    the tail is added in order."""
    flat = np.ascontiguousarray(x).reshape(-1)
    if flat.dtype not in (np.float32, np.float64):
        return lane_sum_reference(flat, center, square)
    return float(_lane_sum_nb(flat, float(center), square))


@njit(cache=True, nogil=True, inline="always")
def _term(x, center, square):  # pragma: no cover - numba
    v = np.float64(x) - center
    return v * v if square else v


@njit(cache=True, nogil=True)
def _lane_sum_nb(x, center, square):  # pragma: no cover - numba
    # eight named accumulators, not an array: LLVM keeps them in registers (5x faster)
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
    full = x.size - x.size % _LANES
    for i in range(0, full, _LANES):
        s0 += _term(x[i], center, square)
        s1 += _term(x[i + 1], center, square)
        s2 += _term(x[i + 2], center, square)
        s3 += _term(x[i + 3], center, square)
        s4 += _term(x[i + 4], center, square)
        s5 += _term(x[i + 5], center, square)
        s6 += _term(x[i + 6], center, square)
        s7 += _term(x[i + 7], center, square)
    s0, s1, s2, s3 = s0 + s4, s1 + s5, s2 + s6, s3 + s7
    s0, s1 = s0 + s2, s1 + s3
    total = s0 + s1
    for i in range(full, x.size):
        total += _term(x[i], center, square)
    return total


def lane_sum_reference(x: np.ndarray, center: float = 0.0, square: bool = False) -> float:
    """Plain-numpy twin of `lane_sum` (the lanes as the columns of an (n // 8, 8) array,
    which numpy sums down each column row by row)."""
    v = np.asarray(x, dtype=np.float64).reshape(-1) - center
    if square:
        v = v * v
    full = v.size - v.size % _LANES
    lanes = np.zeros(_LANES)
    for row in v[:full].reshape(-1, _LANES):
        lanes += row
    width = _LANES
    while width > 1:
        width //= 2
        lanes[:width] += lanes[width:2 * width]
    total = float(lanes[0])
    for value in v[full:]:
        total += float(value)
    return total


def std(x: np.ndarray) -> float:
    """The population standard deviation of x (ddof 0), two passes in `lane_sum`'s order:
    the mean, then the mean squared deviation from it."""
    n = np.size(x)
    if n == 0:
        return math.nan
    mean = lane_sum(x) / n
    return math.sqrt(lane_sum(x, mean, square=True) / n)


class SGD:
    """Plain SGD with optional momentum."""

    def __init__(self, lr: float = 1e-2, momentum: float = 0.0) -> None:
        self.lr, self.momentum = lr, momentum
        self.velocity: dict[str, np.ndarray] = {}

    def step(self, params: Mapping[str, np.ndarray], grads: Mapping[str, np.ndarray]) -> None:
        for name, p in params.items():
            g = grads[name]
            if self.momentum:
                if name not in self.velocity:
                    self.velocity[name] = np.zeros_like(p)
                v = self.velocity[name]
                v *= self.momentum
                v += g
                g = v
            p -= self.lr * g


class Adam:
    """Adam (Kingma & Ba) with bias correction, in PyTorch's form (eps added to sqrt(v_hat));
    eps as in docs/training-notes.md, Network and DQN (1e-4)."""

    def __init__(self, lr: float = 2.5e-4, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-4) -> None:
        self.lr, self.betas, self.eps = lr, betas, eps
        self.t = 0
        self.m: dict[str, np.ndarray] = {}
        self.v: dict[str, np.ndarray] = {}

    def step(self, params: Mapping[str, np.ndarray], grads: Mapping[str, np.ndarray]) -> None:
        self.t += 1
        b1, b2 = self.betas
        step_size = self.lr / (1.0 - b1 ** self.t)
        c2 = float(np.sqrt(1.0 - b2 ** self.t))
        for name, p in params.items():
            if name not in self.m:  # (setdefault would allocate the zeros at every step)
                self.m[name], self.v[name] = np.zeros_like(p), np.zeros_like(p)
            m, v = self.m[name], self.v[name]
            update = adam_update_nb if p.dtype == np.float32 else adam_update_reference
            update(p.reshape(-1), np.ascontiguousarray(grads[name], p.dtype).reshape(-1),
                   m.reshape(-1), v.reshape(-1), b1, b2, step_size, c2, self.eps)


def adam_update_reference(p: np.ndarray, g: np.ndarray, m: np.ndarray, v: np.ndarray,
                          b1: float, b2: float, step_size: float, c2: float,
                          eps: float) -> None:
    """One Adam step on flat arrays, in place, in the parameters' precision:
    m = b1 m + (1-b1) g; v = b2 v + (1-b2) g^2; p -= step_size m / (sqrt(v) / c2 + eps)."""
    t = p.dtype.type
    m *= t(b1)
    m += t(1.0 - b1) * g
    v *= t(b2)
    v += t(1.0 - b2) * (g * g)
    p -= t(step_size) * m / (np.sqrt(v) / t(c2) + t(eps))


@njit(cache=True, nogil=True, error_model="numpy")
def adam_update_nb(p, g, m, v, b1, b2, step_size, c2, eps):  # pragma: no cover - numba
    """Numba twin of `adam_update_reference` for float32 parameters (one fused pass instead
    of seven array passes over the 1.1 M weights). numpy's error model drops the
    division-by-zero check (the denominator is >= eps > 0), so the loop vectorises: 5x
    faster, the same IEEE quotients and square roots."""
    fb1, fb2 = np.float32(b1), np.float32(b2)
    ob1, ob2 = np.float32(1.0 - b1), np.float32(1.0 - b2)
    fs, fc2, fe = np.float32(step_size), np.float32(c2), np.float32(eps)
    for i in range(p.size):
        gi = g[i]
        mi = m[i] * fb1
        mi += ob1 * gi
        vi = v[i] * fb2
        vi += ob2 * (gi * gi)
        m[i] = mi
        v[i] = vi
        p[i] -= fs * mi / (np.sqrt(vi) / fc2 + fe)
