"""A sequential Q network built from a small architecture spec (plain data).

The spec is what a checkpoint stores, so small test nets and the named policies (C3F2,
C5F4 in `berry_edge.nn.policies`) share all the code. Example::

    {"name": "tiny", "input": "depth",
     "obs": {"depth": [1, 12, 12], "goal": [4]},
     "layers": [{"type": "conv2d", "out": 4, "kernel": 3, "stride": 2, "padding": 1},
                {"type": "relu"}, {"type": "maxpool2d", "kernel": 2},
                {"type": "flatten"}, {"type": "concat", "key": "goal"},
                {"type": "linear", "out": 25}]}

An optional "outputs" says what the outputs are: "q_values" (the default: a DQN's) or
"logits" (an actor-critic policy's actor, imported: `experiments.policy_import`); the greedy
action is their argmax either way, and only Q-values can be learned on (`learn`).

Observations are dicts of batched float32 arrays ({"depth": (B,1,H,W), "goal": (B,4)}).
Parameters are exposed as one flat dict {"<layer index>.<W|b>": array} for the optimizers.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import numpy as np

from berry_edge.errors import BerryError
from berry_edge.hw.systolic import GemmShape
from berry_edge.nn.layers import Concat, Conv2d, Flatten, Layer, Linear, MaxPool2d, ReLU

Obs = Mapping[str, np.ndarray]

_FIELDS = {
    "conv2d": {"out", "kernel", "stride", "padding"},
    "linear": {"out"},
    "relu": set(),
    "maxpool2d": {"kernel"},
    "flatten": set(),
    "concat": {"key"},
}

OUTPUT_KINDS = ("q_values", "logits")


def _positive_int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise BerryError(f"{where} must be a positive integer, got {value!r}")
    return int(value)


def validate_arch(arch: Mapping[str, Any]) -> dict[str, Any]:
    """Checks an architecture spec and returns a normalised deep copy (defaults filled in)."""
    if not isinstance(arch, Mapping):
        raise BerryError("architecture spec must be a mapping")
    missing = {"name", "input", "obs", "layers"} - set(arch)
    if missing:
        raise BerryError(f"architecture spec lacks {', '.join(sorted(missing))}")
    out = copy.deepcopy(dict(arch))
    if out.get("outputs", OUTPUT_KINDS[0]) not in OUTPUT_KINDS:
        raise BerryError(f"architecture 'outputs' must be one of {', '.join(OUTPUT_KINDS)}, "
                         f"got {out['outputs']!r}")
    obs = out["obs"]
    if not isinstance(obs, Mapping) or out["input"] not in obs:
        raise BerryError(f"architecture 'obs' must contain the input '{out['input']}'")
    out["obs"] = {k: [_positive_int(d, f"obs.{k}") for d in v] for k, v in obs.items()}
    if len(out["obs"][out["input"]]) != 3:
        raise BerryError(f"input '{out['input']}' must have shape (C, H, W)")
    layers = []
    for i, spec in enumerate(out["layers"]):
        kind = spec.get("type") if isinstance(spec, Mapping) else None
        if kind not in _FIELDS:
            raise BerryError(f"layer {i}: unknown type {kind!r} (one of {', '.join(_FIELDS)})")
        unknown = set(spec) - _FIELDS[kind] - {"type"}
        if unknown:
            raise BerryError(f"layer {i} ({kind}): unknown field(s) {', '.join(sorted(unknown))}")
        spec = dict(spec)
        if kind == "conv2d":
            spec.setdefault("stride", 1)
            spec.setdefault("padding", 0)
            if spec["padding"] != 0:
                _positive_int(spec["padding"], f"layer {i} padding")
        for field in ("out", "kernel", "stride"):
            if field in spec:
                _positive_int(spec[field], f"layer {i} {field}")
        if kind == "concat" and spec.get("key") not in out["obs"]:
            raise BerryError(f"layer {i}: concat key {spec.get('key')!r} is not an observation")
        layers.append(spec)
    out["layers"] = layers
    return out


class Network:
    """The float network of an architecture: layers, parameters, forward and backward."""

    def __init__(self, arch: Mapping[str, Any], seed: int | None = 0) -> None:
        """He-uniform weights drawn from `seed`; `seed=None` leaves them zero, for a network
        whose parameters are set right after (a checkpoint, a copy)."""
        self.arch = validate_arch(arch)
        self.weight_scales: dict[int, float] | None = None
        """Per matrix-product layer, the scale an accelerator writes its int8 codes with
        when it loads this network, if not the one its masters give: a policy learned on a
        device whose masters were steered toward the codes the cells hold keeps the scales
        those codes had (`nn.checkpoint`). None: each layer's own scale."""
        rng = np.random.default_rng(seed) if seed is not None else None
        shape = tuple(self.arch["obs"][self.arch["input"]])
        self.layers: list[Layer] = []
        self.shapes: list[tuple[int, ...]] = [shape]
        for i, spec in enumerate(self.arch["layers"]):
            layer = self._build(spec, shape, rng)
            try:
                shape = layer.output_shape(shape)
            except ValueError as exc:
                raise BerryError(f"layer {i} ({spec['type']}) cannot take input {shape}") from exc
            if min(shape) < 1:
                raise BerryError(f"layer {i} ({spec['type']}) leaves an empty output {shape}")
            self.layers.append(layer)
            self.shapes.append(shape)
        if len(shape) != 1:
            raise BerryError(f"network must end in a flat output, got shape {shape}")

    def _build(self, spec: Mapping[str, Any], shape: tuple[int, ...],
               rng: np.random.Generator | None) -> Layer:
        kind = spec["type"]
        if kind == "conv2d":
            if len(shape) != 3:
                raise BerryError(f"conv2d needs a (C, H, W) input, got {shape}")
            return Conv2d(shape[0], spec["out"], spec["kernel"], spec["stride"],
                          spec["padding"], rng)
        if kind == "linear":
            if len(shape) != 1:
                raise BerryError(f"linear needs a flat input, got {shape} (add a flatten)")
            return Linear(shape[0], spec["out"], rng)
        if kind == "maxpool2d":
            return MaxPool2d(spec["kernel"])
        if kind == "concat":
            if len(shape) != 1:
                raise BerryError(f"concat needs a flat input, got {shape}")
            extra = self.arch["obs"][spec["key"]]
            return Concat(spec["key"], int(np.prod(extra)))
        return {"relu": ReLU, "flatten": Flatten}[kind]()

    @property
    def name(self) -> str:
        return str(self.arch["name"])

    @property
    def outputs(self) -> str:
        """What the outputs are: "q_values" or "logits" (see the module docstring)."""
        return str(self.arch.get("outputs", OUTPUT_KINDS[0]))

    @property
    def n_outputs(self) -> int:
        return self.shapes[-1][0]

    def params(self) -> dict[str, np.ndarray]:
        """Flat {"<i>.<key>": array} of every parameter (the arrays themselves, not copies)."""
        return {f"{i}.{k}": v for i, layer in enumerate(self.layers)
                for k, v in layer.params.items()}

    def grads(self) -> dict[str, np.ndarray]:
        return {f"{i}.{k}": v for i, layer in enumerate(self.layers)
                for k, v in layer.grads.items()}

    def gemm_shapes(self, batch: int = 1) -> list[GemmShape]:
        """Every matrix-product layer (conv2d, linear) as one GEMM over `batch` samples, in
        order; named "<layer index>:<kind>"."""
        out = []
        for i, layer in enumerate(self.layers):
            dims = layer.gemm_dims(self.shapes[i], batch)
            if dims is not None:
                out.append(GemmShape(f"{i}:{layer.kind}", *dims))
        return out

    def gemm_layers(self) -> list[int]:
        """Indices of the matrix-product layers (those whose weights an accelerator holds)."""
        return [i for i, layer in enumerate(self.layers)
                if layer.gemm_dims(self.shapes[i], 1) is not None]

    def n_params(self) -> int:
        return int(sum(v.size for v in self.params().values()))

    def set_params(self, values: Mapping[str, np.ndarray]) -> None:
        """Copies values into the parameters (same names and shapes, cast to their dtype)."""
        own = self.params()
        if set(values) != set(own):
            raise BerryError("parameter names do not match the architecture "
                             f"(expected {len(own)}, got {len(values)})")
        for name, p in own.items():
            v = np.asarray(values[name])
            if v.shape != p.shape:
                raise BerryError(f"parameter {name} has shape {v.shape}, expected {p.shape}")
            p[...] = v

    def astype(self, dtype: type) -> Network:
        for layer in self.layers:
            layer.astype(dtype)
        return self

    def clone(self) -> Network:
        """An independent copy (same architecture, copied parameters)."""
        twin = Network(self.arch, seed=None)
        twin.astype(next(iter(self.params().values())).dtype)
        twin.set_params(self.params())
        twin.weight_scales = None if self.weight_scales is None else dict(self.weight_scales)
        return twin

    def check_obs(self, obs: Obs) -> int:
        """Validates a batched observation against the architecture; returns the batch size."""
        batch = None
        for key, shape in self.arch["obs"].items():
            if key not in obs:
                raise BerryError(f"observation lacks '{key}'")
            arr = obs[key]
            if arr.ndim != len(shape) + 1 or tuple(arr.shape[1:]) != tuple(shape):
                raise BerryError(f"observation '{key}' has shape {arr.shape}, "
                                 f"expected (B, {', '.join(map(str, shape))})")
            if batch is not None and arr.shape[0] != batch:
                raise BerryError("observation parts have different batch sizes")
            batch = arr.shape[0]
        return int(batch or 0)

    def forward(self, obs: Obs) -> np.ndarray:
        """Q-values (B, n_outputs) in the parameters' dtype; caches for `backward`."""
        self.check_obs(obs)
        dtype = next(iter(self.params().values())).dtype
        x = np.asarray(obs[self.arch["input"]], dtype=dtype)
        for layer in self.layers:
            x = layer.forward(x, obs[layer.key]) if isinstance(layer, Concat) else layer.forward(x)
        return x

    def backward(self, dq: np.ndarray) -> None:
        """Fills every layer's `grads` from dloss/dQ of the last `forward`."""
        dy = dq
        for layer in reversed(self.layers):
            dy = layer.backward(dy)
