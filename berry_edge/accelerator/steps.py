"""What each layer kind does on the device, in one table: forward, cache, backward, sign.

`STEPS[kind]` is the only dispatch on layer kind in the accelerator. A step's `forward`
computes one layer of a device pass and returns the next activation with a typed cache
(one small dataclass per kind, holding exactly what that layer's backward needs); the
cache's `backward` takes dloss/dy and returns dloss/dx, writing the layer's gradients of the
float master weights into `grads`. `nonnegative` says which outputs are >= 0 by design,
given which inputs are (the unsigned activation decoding).

The GEMM layers (conv2d and linear, `Network.gemm_layers`) are where the silicon is: their
input is quantized per sample to int8, stored in and read back from the activation SRAM,
their weight codes are read from the weight SRAM, bit errors may act on both
(`berry_edge.hw.biterrors.Corruptor`), the int8 x int8 -> int32 GEMM runs in the numba
kernels and the accumulators are dequantized with the bias added. ReLU, max-pool, flatten
and the goal concatenation run in the output stage before the next requantization (so the
goal shares the features' scale). A GEMM's ReLU, and a convolution's max-pool after it, run
in the GEMM's output stage in one pass, with the GEMM (and a convolution's im2col) in the
same kernel call (`forward_layers`, `output_stage.conv_relu_pool` and `gemm_relu_pool`),
with the same numbers and caches as their own steps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from berry_edge.accelerator.output_stage import conv_relu_pool, gemm_relu_pool
from berry_edge.hw import quant
from berry_edge.hw.biterrors import ACTIVATIONS, WEIGHTS, Corruptor, Site
from berry_edge.hw.kernels import gemm_int8
from berry_edge.hw.requant import dequantize_accumulators, dequantize_rows, quantize_per_sample
from berry_edge.nn import functional as F
from berry_edge.nn.layers import Concat, Conv2d, Layer, Linear, MaxPool2d
from berry_edge.nn.network import Network, Obs

if TYPE_CHECKING:
    from berry_edge.accelerator.device import Accelerator

Grads = dict[str, np.ndarray]


class LayerCache(Protocol):
    """What one layer of a device pass keeps for the backward pass."""

    index: int

    def backward(self, dy: np.ndarray, grads: Grads, need_dx: bool = True) -> np.ndarray: ...


@dataclass(frozen=True)
class GemmCache:
    """A conv2d or linear layer: the int8 operands the GEMM actually used, and their scales.

    Gradients flow straight-through the dequantized operands as used (codes as read, with
    their faults and injected bit errors, times their scales)."""

    index: int
    a_codes: np.ndarray
    """Linear: the input codes, one row per sample. Conv: the im2col rows, one per output
    pixel."""
    a_scale: np.ndarray
    """The activation scale of each sample."""
    w_codes: np.ndarray
    w_scale: float
    x_shape: tuple[int, ...]

    def operands(self) -> tuple[np.ndarray, np.ndarray]:
        """The float activations and weights the GEMM used."""
        rows_per_sample = len(self.a_codes) // len(self.a_scale)
        return (dequantize_rows(self.a_codes, self.a_scale, rows_per_sample),
                quant.dequantize(self.w_codes, self.w_scale))


@dataclass(frozen=True)
class LinearCache(GemmCache):
    def backward(self, dy: np.ndarray, grads: Grads, need_dx: bool = True) -> np.ndarray:
        x_used, w_used = self.operands()
        i = self.index
        dx, grads[f"{i}.W"], grads[f"{i}.b"] = F.linear_backward(dy, x_used, w_used, need_dx)
        return dx


@dataclass(frozen=True)
class ConvCache(GemmCache):
    stride: int = 1
    padding: int = 0

    def backward(self, dy: np.ndarray, grads: Grads, need_dx: bool = True) -> np.ndarray:
        x_used, w_used = self.operands()
        i = self.index
        dx, grads[f"{i}.W"], grads[f"{i}.b"] = F.conv_backward(
            dy, x_used, w_used, self.x_shape, self.stride, self.padding, need_dx)
        return dx


@dataclass(frozen=True)
class ReluCache:
    index: int
    positive: np.ndarray
    """x > 0; after a fused output stage, a view of the GEMM's (sample, pixel, channel) rows."""

    def backward(self, dy: np.ndarray, grads: Grads, need_dx: bool = True) -> np.ndarray:
        return dy * self.positive


@dataclass(frozen=True)
class MaxPoolCache:
    index: int
    argmax: np.ndarray
    x_shape: tuple[int, ...]
    kernel: int
    channels_last: bool = False
    """dx laid out as the GEMM rows before it (after a fused output stage: the ReLU's mask
    is, so the ReLU's and the convolution's backward pass run over contiguous memory)."""

    def backward(self, dy: np.ndarray, grads: Grads, need_dx: bool = True) -> np.ndarray:
        return F.maxpool_backward(dy, self.argmax, self.x_shape, self.kernel,
                                  self.channels_last)


@dataclass(frozen=True)
class FlattenCache:
    index: int
    x_shape: tuple[int, ...]

    def backward(self, dy: np.ndarray, grads: Grads, need_dx: bool = True) -> np.ndarray:
        return dy.reshape(self.x_shape)


@dataclass(frozen=True)
class ConcatCache:
    """The gradient wrt the appended observation is not needed and is dropped."""

    index: int
    features: int

    def backward(self, dy: np.ndarray, grads: Grads, need_dx: bool = True) -> np.ndarray:
        return dy[:, :self.features]


@dataclass(frozen=True)
class PassContext:
    """One device pass: network `which` of `acc` on `obs`, with optional bit errors."""

    acc: Accelerator
    which: str
    net: Network
    obs: Obs
    batch: int
    errors: Corruptor | None = None

    def site(self, i: int, buffer: str) -> Site:
        return Site(self.which, buffer, self.acc.gemm_number[i], i)

    def input_codes(self, i: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Layer i's input as the GEMM reads it: per-sample int8 codes through the
        activation SRAM, then the bit errors, then the decoder; and the per-sample scales."""
        codes, scales = quantize_per_sample(x)
        mask = self.acc.decode_masks.get(i)
        codes = self.acc.through_activation_sram(codes, mask)
        if self.errors is not None:
            codes = self.errors(codes, self.site(i, ACTIVATIONS))
        if mask is not None:
            codes = (codes.view(np.uint8) & mask).view(np.int8)
        return codes, scales

    def weight_codes(self, i: int) -> np.ndarray:
        """Layer i's weight codes as the weight SRAM returns them, then the bit errors."""
        w = self.acc.read_weights(self.which, i)
        if self.errors is not None:
            w = self.errors(w, self.site(i, WEIGHTS))
        return w


def _conv_forward(ctx: PassContext, i: int, layer: Conv2d, x: np.ndarray
                  ) -> tuple[np.ndarray, ConvCache]:
    codes, xs = ctx.input_codes(i, x)
    w = ctx.weight_codes(i)
    ws = ctx.acc.scales[ctx.which][i]
    cols = F.im2col(codes, layer.kernel, layer.stride, layer.padding)
    out_shape = (ctx.batch, *ctx.net.shapes[i + 1])
    pixels = out_shape[2] * out_shape[3]
    acc_rows = gemm_int8(cols, w.reshape(w.shape[0], -1))
    y = dequantize_accumulators(acc_rows, xs, ws, layer.params["b"], pixels)
    return y.reshape(out_shape), ConvCache(i, cols, xs, w, ws, codes.shape, layer.stride,
                                           layer.padding)


def _linear_forward(ctx: PassContext, i: int, layer: Linear, x: np.ndarray
                    ) -> tuple[np.ndarray, LinearCache]:
    codes, xs = ctx.input_codes(i, x)
    w = ctx.weight_codes(i)
    ws = ctx.acc.scales[ctx.which][i]
    y = dequantize_accumulators(gemm_int8(codes, w), xs, ws, layer.params["b"])[:, :, 0]
    return y, LinearCache(i, codes, xs, w, ws, codes.shape)


_GEMMS = ("conv2d", "linear")


def fused_stage(net: Network, i: int) -> tuple[str, ...]:
    """The kinds of the layers after GEMM layer i that its output stage runs in one pass
    (`output_stage.conv_relu_pool`, `gemm_relu_pool`): its ReLU, and for a convolution the
    max-pool after it; () for a GEMM without a ReLU after it, or a layer that is not a GEMM."""
    kinds = [layer.kind for layer in net.layers[i:i + 3]]
    if kinds[0] not in _GEMMS or kinds[1:2] != ["relu"]:
        return ()
    return ("relu", "maxpool2d") if kinds[0] == "conv2d" and kinds[2:] == ["maxpool2d"] else (
        "relu",)


def forward_layers(ctx: PassContext, i: int, x: np.ndarray
                   ) -> tuple[np.ndarray, list[LayerCache]]:
    """Layer i of a device pass, and the ReLU and max-pool its output stage runs with it
    (`fused_stage`): the output of the last layer run, and one cache per layer run. The
    same numbers as running each layer's `STEPS` forward in turn."""
    layer = ctx.net.layers[i]
    fused = fused_stage(ctx.net, i)
    if not fused:
        y, cache = STEPS[layer.kind].forward(ctx, i, layer, x)
        return y, [cache]
    pool = ctx.net.layers[i + 2].kernel if len(fused) == 2 else 0
    codes, xs = ctx.input_codes(i, x)
    w = ctx.weight_codes(i)
    ws = ctx.acc.scales[ctx.which][i]
    gemm_cache: LayerCache
    if layer.kind == "conv2d":
        cols, y, positive, argmax = conv_relu_pool(
            codes, layer.kernel, layer.stride, layer.padding, w.reshape(w.shape[0], -1), xs,
            ws, layer.params["b"], pool)
        gemm_cache = ConvCache(i, cols, xs, w, ws, codes.shape, layer.stride, layer.padding)
    else:
        y, positive, argmax = gemm_relu_pool(codes, w, xs, ws, layer.params["b"], (1, 1))
        gemm_cache = LinearCache(i, codes, xs, w, ws, codes.shape)
    shape = (ctx.batch, *ctx.net.shapes[i + 1])
    caches: list[LayerCache] = [gemm_cache, ReluCache(i + 1, positive.reshape(shape))]
    if pool:
        caches.append(MaxPoolCache(i + 2, argmax, shape, pool, channels_last=True))
        return y, caches
    return y.reshape(shape), caches


def _relu_forward(ctx: PassContext, i: int, layer: Layer, x: np.ndarray
                  ) -> tuple[np.ndarray, ReluCache]:
    return np.maximum(x, 0), ReluCache(i, x > 0)


def _maxpool_forward(ctx: PassContext, i: int, layer: MaxPool2d, x: np.ndarray
                     ) -> tuple[np.ndarray, MaxPoolCache]:
    y, idx = F.maxpool_forward(x, layer.kernel)
    return y, MaxPoolCache(i, idx, x.shape, layer.kernel)


def _flatten_forward(ctx: PassContext, i: int, layer: Layer, x: np.ndarray
                     ) -> tuple[np.ndarray, FlattenCache]:
    return x.reshape(ctx.batch, -1), FlattenCache(i, x.shape)


def _concat_forward(ctx: PassContext, i: int, layer: Concat, x: np.ndarray
                    ) -> tuple[np.ndarray, ConcatCache]:
    extra = np.asarray(ctx.obs[layer.key], np.float32)
    return np.concatenate([x, extra], axis=1), ConcatCache(i, x.shape[1])


# -- which outputs are >= 0 by design, per sample (the unsigned activation decoding) --------
def _signed(net: Network, i: int, layer: Layer, nonneg: np.ndarray,
            nonnegative_inputs: tuple[str, ...]) -> np.ndarray:
    return np.zeros(net.shapes[i + 1], dtype=bool)


def _all_nonnegative(net: Network, i: int, layer: Layer, nonneg: np.ndarray,
                     nonnegative_inputs: tuple[str, ...]) -> np.ndarray:
    return np.ones(net.shapes[i + 1], dtype=bool)


def _pool_sign(net: Network, i: int, layer: MaxPool2d, nonneg: np.ndarray,
               nonnegative_inputs: tuple[str, ...]) -> np.ndarray:
    """A window's max is >= any of its inputs: >= 0 if one input is >= 0 by design."""
    return F.maxpool_forward(nonneg[None].astype(np.int8), layer.kernel)[0][0] > 0


def _flatten_sign(net: Network, i: int, layer: Layer, nonneg: np.ndarray,
                  nonnegative_inputs: tuple[str, ...]) -> np.ndarray:
    return nonneg.reshape(-1)


def _concat_sign(net: Network, i: int, layer: Concat, nonneg: np.ndarray,
                 nonnegative_inputs: tuple[str, ...]) -> np.ndarray:
    extra = np.full(net.arch["obs"][layer.key], layer.key in nonnegative_inputs)
    return np.concatenate([nonneg, extra.reshape(-1)])


@dataclass(frozen=True)
class Step:
    """How the device runs one layer kind."""

    forward: Callable[[PassContext, int, Any, np.ndarray], tuple[np.ndarray, LayerCache]]
    """(pass, layer index, the layer, its input) -> (its output, its cache)."""
    nonnegative: Callable[[Network, int, Any, np.ndarray, tuple[str, ...]], np.ndarray]
    """(network, layer index, the layer, which inputs are >= 0, non-negative observation
    keys) -> which outputs are >= 0 by design."""


STEPS: dict[str, Step] = {
    "conv2d": Step(_conv_forward, _signed),
    "linear": Step(_linear_forward, _signed),
    "relu": Step(_relu_forward, _all_nonnegative),
    "maxpool2d": Step(_maxpool_forward, _pool_sign),
    "flatten": Step(_flatten_forward, _flatten_sign),
    "concat": Step(_concat_forward, _concat_sign),
}


def unsigned_decode_masks(net: Network, nonnegative_inputs: tuple[str, ...] = ()
                          ) -> dict[int, np.ndarray]:
    """Per GEMM layer, a uint8 AND-mask over one sample's input codes: 0x7f where the input
    is non-negative by design (bit 7 ignored), 0xff elsewhere.

    Non-negative: the observation inputs named in `nonnegative_inputs`, ReLU outputs, a
    max-pool window with a non-negative input, and what flatten and concatenation carry
    along. A conv/linear output is signed.
    """
    nonnegative_inputs = tuple(nonnegative_inputs)
    nonneg = np.full(net.shapes[0], net.arch["input"] in nonnegative_inputs)
    gemms = set(net.gemm_layers())
    masks = {}
    for i, layer in enumerate(net.layers):
        if i in gemms:
            masks[i] = np.where(nonneg, 0x7F, 0xFF).astype(np.uint8)
        nonneg = STEPS[layer.kind].nonnegative(net, i, layer, nonneg, nonnegative_inputs)
    return masks
