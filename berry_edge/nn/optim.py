"""Optimizers over flat parameter dicts ({name: array}), updating the arrays in place.

The state (Adam moments, step count) is keyed by parameter name; on the accelerator it lives
with the float master weights in the protected nominal-voltage domain (ARCHITECTURE §3).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


def clip_grad_norm(grads: Mapping[str, np.ndarray], max_norm: float) -> float:
    """Scales all gradients in place so their global L2 norm is <= max_norm; returns the norm."""
    norm = float(np.sqrt(sum(float(np.vdot(g, g)) for g in grads.values())))
    if norm > max_norm:
        for g in grads.values():
            g *= max_norm / (norm + 1e-12)
    return norm


class SGD:
    """Plain SGD with optional momentum."""

    def __init__(self, lr: float = 1e-2, momentum: float = 0.0) -> None:
        self.lr, self.momentum = lr, momentum
        self.velocity: dict[str, np.ndarray] = {}

    def step(self, params: Mapping[str, np.ndarray], grads: Mapping[str, np.ndarray]) -> None:
        for name, p in params.items():
            g = grads[name]
            if self.momentum:
                v = self.velocity.setdefault(name, np.zeros_like(p))
                v *= self.momentum
                v += g
                g = v
            p -= self.lr * g


class Adam:
    """Adam (Kingma & Ba) with bias correction, in PyTorch's form (eps added to sqrt(v_hat));
    eps as in TRAINING-NOTES (1e-4)."""

    def __init__(self, lr: float = 2.5e-4, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-4) -> None:
        self.lr, self.betas, self.eps = lr, betas, eps
        self.t = 0
        self.m: dict[str, np.ndarray] = {}
        self.v: dict[str, np.ndarray] = {}

    def step(self, params: Mapping[str, np.ndarray], grads: Mapping[str, np.ndarray]) -> None:
        self.t += 1
        b1, b2 = self.betas
        c1, c2 = 1.0 - b1 ** self.t, np.sqrt(1.0 - b2 ** self.t)
        for name, p in params.items():
            g = grads[name]
            m = self.m.setdefault(name, np.zeros_like(p))
            v = self.v.setdefault(name, np.zeros_like(p))
            m *= b1
            m += (1.0 - b1) * g
            v *= b2
            v += (1.0 - b2) * (g * g)
            p -= (self.lr / c1) * m / (np.sqrt(v) / c2 + self.eps)
