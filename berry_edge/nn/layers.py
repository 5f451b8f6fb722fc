"""Layers with hand-written backprop, in the style of numpy-ml.

Each layer owns `params` and `grads` (dicts with the same keys; empty for parameter-free
layers), caches in `forward` what `backward` needs, and `backward(dy)` fills `grads` and
returns the gradient wrt its input. Layers compute in the dtype of their parameters: float32
for training, float64 for the gradient checks (`Layer.astype`).
"""

from __future__ import annotations

import numpy as np

from berry_edge.nn import functional as F
from berry_edge.nn.gemm import matmul, matmul_nt


class Layer:
    """Base class: a parameter-free identity. Subclasses override forward/backward."""

    kind = "layer"

    def __init__(self) -> None:
        self.params: dict[str, np.ndarray] = {}
        self.grads: dict[str, np.ndarray] = {}
        self._cache: tuple = ()

    def forward(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def backward(self, dy: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def output_shape(self, shape: tuple[int, ...]) -> tuple[int, ...]:
        """Per-sample output shape for a per-sample input shape (no batch axis)."""
        return shape

    def gemm_dims(self, shape: tuple[int, ...], batch: int) -> tuple[int, int, int] | None:
        """(M, K, N) of this layer as one matrix product over a batch of inputs of
        per-sample `shape`, or None for a layer that is not a matrix product."""
        return None

    def astype(self, dtype: type) -> Layer:
        """Casts the parameters (and zeroes the gradients) in place; returns self."""
        for key, value in self.params.items():
            self.params[key] = value.astype(dtype)
            self.grads[key] = np.zeros_like(self.params[key])
        return self

    def _init_grads(self) -> None:
        self.grads = {k: np.zeros_like(v) for k, v in self.params.items()}


def _he_uniform(rng: np.random.Generator | None, shape: tuple[int, ...],
                fan_in: int) -> np.ndarray:
    """He-uniform weights; zeros without `rng` (weights about to be overwritten: a loaded
    checkpoint, a copy)."""
    if rng is None:
        return np.zeros(shape, dtype=np.float32)
    bound = np.sqrt(6.0 / fan_in)
    return rng.uniform(-bound, bound, size=shape).astype(np.float32)


class Conv2d(Layer):
    """2-D convolution, weights W (O, C, R, S), bias b (O,), square kernel, stride, padding."""

    kind = "conv2d"

    def __init__(self, in_channels: int, out_channels: int, kernel: int, stride: int = 1,
                 padding: int = 0, rng: np.random.Generator | None = None) -> None:
        super().__init__()
        self.kernel, self.stride, self.padding = kernel, stride, padding
        fan_in = in_channels * kernel * kernel
        self.params = {
            "W": _he_uniform(rng, (out_channels, in_channels, kernel, kernel), fan_in),
            "b": np.zeros(out_channels, dtype=np.float32),
        }
        self._init_grads()

    def output_shape(self, shape: tuple[int, ...]) -> tuple[int, ...]:
        _, h, w = shape
        out = self.params["W"].shape[0]
        return (out, F.conv_output_size(h, self.kernel, self.stride, self.padding),
                F.conv_output_size(w, self.kernel, self.stride, self.padding))

    def gemm_dims(self, shape: tuple[int, ...], batch: int) -> tuple[int, int, int]:
        """im2col: one row per output pixel, one column per weight of a filter."""
        w = self.params["W"]
        _, oh, ow = self.output_shape(shape)
        return batch * oh * ow, w[0].size, w.shape[0]

    def forward(self, x: np.ndarray) -> np.ndarray:
        w = self.params["W"]
        cols = F.im2col(x, self.kernel, self.stride, self.padding)
        y = matmul(cols, w.reshape(w.shape[0], -1).T) + self.params["b"]
        _, oh, ow = self.output_shape(x.shape[1:])
        self._cache = (cols, x.shape)
        return F.gemm_rows_to_nchw(y, x.shape[0], oh, ow)

    def backward(self, dy: np.ndarray) -> np.ndarray:
        cols, x_shape = self._cache
        dx, self.grads["W"], self.grads["b"] = F.conv_backward(
            dy, cols, self.params["W"], x_shape, self.stride, self.padding)
        return dx


class Linear(Layer):
    """y = x @ W.T + b with W (out, in): the row-major weight layout of the accelerator."""

    kind = "linear"

    def __init__(self, in_features: int, out_features: int,
                 rng: np.random.Generator | None = None) -> None:
        super().__init__()
        self.params = {
            "W": _he_uniform(rng, (out_features, in_features), in_features),
            "b": np.zeros(out_features, dtype=np.float32),
        }
        self._init_grads()

    def output_shape(self, shape: tuple[int, ...]) -> tuple[int, ...]:
        return (self.params["W"].shape[0],)

    def gemm_dims(self, shape: tuple[int, ...], batch: int) -> tuple[int, int, int]:
        out, inputs = self.params["W"].shape
        return batch, inputs, out

    def forward(self, x: np.ndarray) -> np.ndarray:
        self._cache = (x,)
        return matmul_nt(x, self.params["W"]) + self.params["b"]

    def backward(self, dy: np.ndarray) -> np.ndarray:
        (x,) = self._cache
        dx, self.grads["W"], self.grads["b"] = F.linear_backward(dy, x, self.params["W"])
        return dx


class ReLU(Layer):
    kind = "relu"

    def forward(self, x: np.ndarray) -> np.ndarray:
        self._cache = (x > 0,)
        return np.maximum(x, 0)

    def backward(self, dy: np.ndarray) -> np.ndarray:
        (mask,) = self._cache
        return dy * mask


class MaxPool2d(Layer):
    """Non-overlapping max-pool (stride = kernel)."""

    kind = "maxpool2d"

    def __init__(self, kernel: int) -> None:
        super().__init__()
        self.kernel = kernel

    def output_shape(self, shape: tuple[int, ...]) -> tuple[int, ...]:
        c, h, w = shape
        return (c, h // self.kernel, w // self.kernel)

    def forward(self, x: np.ndarray) -> np.ndarray:
        y, idx = F.maxpool_forward(x, self.kernel)
        self._cache = (idx, x.shape)
        return y

    def backward(self, dy: np.ndarray) -> np.ndarray:
        idx, x_shape = self._cache
        return F.maxpool_backward(dy, idx, x_shape, self.kernel)


class Flatten(Layer):
    kind = "flatten"

    def output_shape(self, shape: tuple[int, ...]) -> tuple[int, ...]:
        return (int(np.prod(shape)),)

    def forward(self, x: np.ndarray) -> np.ndarray:
        self._cache = (x.shape,)
        return x.reshape(x.shape[0], -1)

    def backward(self, dy: np.ndarray) -> np.ndarray:
        (shape,) = self._cache
        return dy.reshape(shape)


class Concat(Layer):
    """Appends a second observation vector (e.g. the goal) to flat features.

    `forward(x, extra)` takes the extra input explicitly; the gradient wrt `extra` is not
    needed (it is an observation) and is dropped.
    """

    kind = "concat"

    def __init__(self, key: str, size: int) -> None:
        super().__init__()
        self.key, self.size = key, size

    def output_shape(self, shape: tuple[int, ...]) -> tuple[int, ...]:
        return (shape[0] + self.size,)

    def forward(self, x: np.ndarray, extra: np.ndarray | None = None) -> np.ndarray:
        if extra is None:
            raise ValueError(f"concat layer needs the observation '{self.key}'")
        self._cache = (x.shape[1],)
        return np.concatenate([x, extra.astype(x.dtype, copy=False)], axis=1)

    def backward(self, dy: np.ndarray) -> np.ndarray:
        (n,) = self._cache
        return dy[:, :n]
