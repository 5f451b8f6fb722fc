"""The emulated accelerator: int8 Q and target networks in a bit-level weight SRAM.

Memory map (docs/architecture.md §3). Faulty at vdd:
- weight SRAM: the int8 codes of every conv / linear weight of the Q network, then of the
  target network, row-major, from `weight_offset` on (`Accelerator.layout`);
- activation SRAM (its own cells of the same die, just after the weight SRAM): the int8
  input of each conv / linear layer. The device runs a batch one sample after the other
  through one buffer, so every sample of a batch sees the same faulty cells.
Protected (nominal-voltage domain, never faulty): the float master weights and the biases,
the per-layer weight scales, the per-sample activation scales, the optimizer state and the
PE-local int32 accumulators.

One layer on the device: quantize its float input per sample (symmetric, max|x|/127,
rounding) -> int8 codes -> activation SRAM -> im2col -> int8 x int8 -> int32 GEMM
(`berry_edge.hw.kernels`) with the weight codes read back from the weight SRAM -> dequantize
(x_scale * w_scale), add the bias; ReLU, max-pool, flatten and the goal concatenation run in
the output stage before the next requantization (so the goal shares the features' scale).
The last layer's dequantized outputs are the Q-values. What each layer kind does, and what it
keeps for the backward pass, is one table: `berry_edge.accelerator.steps.STEPS` (a GEMM's
ReLU and max-pool run fused in its output stage: `steps.forward_layers`).

Every use outside the tests builds the device from a `DeviceSpec`
(`berry_edge.accelerator.spec`) with `Accelerator.from_spec(spec, network)`, which also
loads the network. The three uses and their calls::

    acc = Accelerator.from_spec(DeviceSpec(), qnet)  # (a) offline BERRY: fault-free SRAM
    q, cache = acc.forward(obs, "q")                # clean pass
    qp, cache_p = acc.forward(obs, "q", errors=FreshBitErrors(p, seed, pass_key=update))
    grads = acc.backward(cache, dq)                 # grads of the float master weights
    ...optimizer step on qnet.params()...; acc.write_back("q")

    acc = Accelerator.from_spec(DeviceSpec("chip2", 0.70, die=0), qnet)  # (b) on-device
    # learning: target = copy; every read/write-back goes through the fault map
    q, cache = acc.forward(obs); grads = acc.backward(cache, dq); step; acc.write_back()
    acc.sync_target()      # hard target copy: master weights copied, target codes rewritten

    for die in range(k):                            # (c) many fault maps: one die each
        acc = Accelerator.from_spec(spec.on_die(die), qnet, inference=True)
        acc.q_values(obs)

Unsigned activation decoding (off by default as in the paper): activations that are
non-negative by design (ReLU outputs, what max-pool and flatten make of them, and the
observation inputs named in `nonnegative_inputs`, e.g. a depth image) have codes 0..127, so
their bit 7 is always 0. The decoder then reads them as 7-bit magnitudes and ignores bit 7,
so neither a stuck cell nor a random flip of that bit can turn a feature into a large
negative value. Which elements are decoded this way is fixed by the architecture
(`unsigned_decode_masks`), not by the data; the 7-bit codes keep the signed
path's resolution.

`errors` takes any `berry_edge.hw.biterrors.Corruptor`: it is called once per buffer read
(each GEMM's input codes, then its weight codes) with the codes as read and the `Site` they
come from (network, buffer, layer), and acts on top of the persistent faults. Offline BERRY
uses `FreshBitErrors`, random bit-error maps `PersistentBitErrors`.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from berry_edge.accelerator.spec import DeviceSpec
from berry_edge.accelerator.steps import (
    LayerCache,
    PassContext,
    forward_layers,
    unsigned_decode_masks,
)
from berry_edge.errors import BerryError
from berry_edge.hw import quant
from berry_edge.hw.biterrors import Corruptor
from berry_edge.hw.chip import Chip
from berry_edge.hw.protection import NO_PROTECTION, Protection
from berry_edge.hw.sram import SRAM, cell_bytes
from berry_edge.hw.systolic import DEFAULT_ARRAY, ArrayConfig, NetworkCost, network_cost
from berry_edge.hw.writeverify import (
    WriteVerifyStats,
    check_steering,
    nearest_codes,
    steer_masters,
    write_verify,
)
from berry_edge.nav.env import nonnegative_observations
from berry_edge.nn.network import Network, Obs
from berry_edge.runio import arrays_under

NETWORKS = ("q", "target")


@dataclass(frozen=True)
class QuantConfig:
    """Weight quantization settings: per-tensor symmetric int8 with rounding.

    `clip` is an absolute weight clip (RandBET's w_max); `clip_std` clips each layer at
    clip_std x its standard deviation. Both None: no clipping (scale = max|w| / 127).
    """

    clip: float | None = None
    clip_std: float | None = None

    def layer_clip(self, w: np.ndarray) -> float | None:
        clips = [c for c in (self.clip, None if self.clip_std is None
                             else self.clip_std * float(np.std(w))) if c is not None]
        return min(clips) if clips else None

    def to_dict(self) -> dict[str, Any]:
        return {"bits": 8, "scheme": "per-tensor-symmetric", "clip": self.clip,
                "clip_std": self.clip_std}


@dataclass
class ForwardCache:
    """What `Accelerator.backward` needs from one `forward`: network `which` and one typed
    cache per layer, in layer order (`berry_edge.accelerator.steps`)."""

    which: str
    layers: list[LayerCache] = field(default_factory=list)


class Accelerator:
    """A systolic int8 accelerator on die `die` of `chip` (None: fault-free) at `vdd`.

    vdd is in multiples of V_min (the chip's nominal supply if None). `activation_faults`
    False keeps the activation SRAM fault-free (the paper faults activations too).
    `unsigned_activations` turns on the unsigned decoding of non-negative activations (see
    the module docstring). `nonnegative_inputs` names the observation keys that are >= 0
    (e.g. `berry_edge.nav.env.nonnegative_observations()`); it defaults to none, so a network
    input stays signed unless named. The decode masks are built by `load`. `protection` adds
    SECDED ECC to the weight and/or activation SRAM and write-verify to the weight writes
    (`berry_edge.hw.protection`). With write-verify, `steer_masters` > 0 moves the master
    weights of every byte whose cells could not hold the intended code that fraction of the
    way to the value the cells hold, at each write-back (`hw.writeverify.steer_masters`).
    """

    def __init__(self, chip: Chip | None = None, vdd: float | None = None, die: int = 0, *,
                 array: ArrayConfig = DEFAULT_ARRAY, quant_config: QuantConfig | None = None,
                 weight_offset: int = 0, activation_faults: bool = True,
                 unsigned_activations: bool = False,
                 nonnegative_inputs: Collection[str] = (),
                 protection: Protection = NO_PROTECTION, steer_masters: float = 0.0) -> None:
        if weight_offset < 0:
            raise BerryError(f"weight offset must be >= 0, got {weight_offset}")
        check_steering(steer_masters, protection.write_verify)
        self.chip, self.die, self.array = chip, int(die), array
        self.quant_config = quant_config if quant_config is not None else QuantConfig()
        self.weight_offset = int(weight_offset)
        self.activation_faults = activation_faults
        self.unsigned_activations = unsigned_activations
        self.nonnegative_inputs = tuple(nonnegative_inputs)
        self.protection = protection
        self.steer_masters = steer_masters
        self.write_verify_stats = WriteVerifyStats()
        self._act_stuck: tuple[np.ndarray, np.ndarray] | None = None
        self.decode_masks: dict[int, np.ndarray] = {}
        self.gemm_number: dict[int, int] = {}
        self._vdd = vdd if vdd is not None else (chip.nominal_rel if chip else None)
        self.nets: dict[str, Network] = {}
        self.layout: dict[str, dict[int, tuple[int, tuple[int, ...]]]] = {}
        self.scales: dict[str, dict[int, float]] = {}
        self.weight_sram: SRAM | None = None
        self.act_sram: SRAM | None = None
        self._weight_reads: dict[tuple[str, int], tuple[int, np.ndarray]] = {}

    @classmethod
    def from_spec(cls, spec: DeviceSpec, qnet: Network, target: Network | None = None, *,
                  inference: bool = False) -> Accelerator:
        """The device `spec` describes with `qnet` (and `target`) loaded (`load`). It runs
        the UAV's policies, so the observation inputs that are >= 0 by design
        (`nav.env.nonnegative_observations`) are those the unsigned decoding reads as
        magnitudes."""
        acc = cls(spec.load_chip(), spec.vdd_rel, spec.die,
                  activation_faults=spec.activation_faults,
                  unsigned_activations=spec.unsigned_activations,
                  nonnegative_inputs=nonnegative_observations(), protection=spec.protection,
                  steer_masters=spec.steer_masters)
        acc.load(qnet, target, inference=inference)
        return acc

    # -- memory ----------------------------------------------------------------------------
    @property
    def vdd(self) -> float | None:
        return self._vdd

    @vdd.setter
    def vdd(self, value: float) -> None:
        """Changes the supply of both SRAMs (newly faulty cells take their stuck values)."""
        self._vdd = value
        for sram in (self.weight_sram, self.act_sram):
            if sram is not None:
                sram.vdd = value

    def load(self, qnet: Network, target: Network | None = None, *,
             inference: bool = False) -> None:
        """Takes `qnet` (and `target`, default a copy) as the master weights and writes the
        int8 codes of both into the weight SRAM. The networks are used, not copied: an
        optimizer step on `qnet.params()` followed by `write_back()` updates the device.
        The codes are written with `qnet.weight_scales` where the network has them (a policy
        learned with steered masters), each layer's own scale otherwise.

        `inference=True` deploys the Q network alone (evaluation): the target's region of
        the weight SRAM and the activation buffer keep their addresses and cells, but the
        target is neither copied, generated nor written, so the Q network reads exactly what
        it reads after a full load, for half the fault map. (With ECC on the weights and a Q
        region ending inside a code word, that word's check bits depend on the target's
        bytes, so the full load is made.)"""
        if target is not None and (target.arch["layers"] != qnet.arch["layers"]
                                   or target.arch["obs"] != qnet.arch["obs"]):
            raise BerryError("Q and target networks must have the same architecture")
        self.gemm_number = {i: k for k, i in enumerate(qnet.gemm_layers())}
        sizes = [int(qnet.layers[i].params["W"].size) for i in self.gemm_number]
        weight_ecc = "secded72" if self.protection.weight_ecc else None
        q_end = self.weight_offset + sum(sizes)
        q_only = inference and (weight_ecc is None or q_end % 8 == 0)
        self.nets = {"q": qnet} if q_only else {
            "q": qnet, "target": target if target is not None else qnet.clone()}
        self.layout = {}
        addr = self.weight_offset
        for which in self.nets:
            self.layout[which] = {}
            for i, size in zip(self.gemm_number, sizes, strict=True):
                self.layout[which][i] = (addr, qnet.layers[i].params["W"].shape)
                addr += size
        full_cells = cell_bytes(self.weight_offset + len(NETWORKS) * sum(sizes), weight_ecc)
        act_bytes = max(int(np.prod(qnet.shapes[i])) for i in self.gemm_number)
        die_args = {"chip": self.chip, "vdd": self._vdd, "die": self.die,
                    "uncorrectable": self.protection.uncorrectable}
        self.weight_sram = SRAM(addr, **die_args, ecc=weight_ecc)
        self._weight_reads = {}
        act_ecc = "secded72" if self.protection.activation_ecc else None
        if self.activation_faults:  # the activation buffer's cells follow the weights'
            self.act_sram = SRAM(act_bytes, **die_args, ecc=act_ecc, origin=full_cells)
        else:
            self.act_sram = SRAM(act_bytes, ecc=act_ecc)
        self._act_stuck = (self.act_sram.march_test(0, act_bytes)
                           if self.protection.activation_remap and self.act_sram.chip else None)
        self.decode_masks = (unsigned_decode_masks(qnet, self.nonnegative_inputs)
                             if self.unsigned_activations else {})
        self.scales = {}
        for which in self.nets:  # a learned policy's codes keep the scales they were held with
            self.write_back(which, self.nets[which].weight_scales)

    def write_back(self, which: str = "q", scales: dict[int, float] | None = None) -> None:
        """Re-quantizes the master weights of `which` (new scales from the clean weights, or
        the given per-layer `scales`) and writes the codes to the weight SRAM, where faulty
        cells keep their stuck bits (with write-verify: settled on the nearest codes the
        cells hold, its cost summed in `write_verify_stats`, and the masters steered toward
        them by `steer_masters`). Weights restored from a snapshot (a resumed learner, the
        guard's incumbent) come with the scales they were written with, and are not steered
        again: steered masters would give other scales than the masters they were steered
        from, and a second steering step would move them on."""
        self._check_loaded(which)
        net = self.nets[which]
        steer = self.steer_masters if scales is None else 0.0
        self.scales[which] = {}
        for i, (addr, _) in self.layout[which].items():
            w = net.layers[i].params["W"]
            q = (quant.quantize(w, clip=self.quant_config.layer_clip(w)) if scales is None
                 else quant.quantize(w, scale=scales[i]))
            if self.protection.write_verify:
                held, stats = write_verify(self.weight_sram, addr, q.codes)
                self.write_verify_stats.add(stats)
                if steer:
                    steer_masters(w, q, held, steer)
            else:
                self.weight_sram.write(addr, q.codes)
            self.scales[which][i] = q.scale
        # the scales a later load of this network must write with; set only when they
        # change, so that deploying a shared read-only policy (evaluation) leaves it as is
        kept = None if scales is None else dict(scales)
        if net.weight_scales != kept:
            net.weight_scales = kept

    def weights_state(self) -> dict[str, np.ndarray]:
        """A copy of both networks' master weights ("q/NAME", "target/NAME") and the per-layer
        scales their codes were written with ("scales/q", "scales/target": (layer, scale)
        rows), for a checkpoint or a snapshot."""
        out = {f"{which}/{k}": v.copy() for which in NETWORKS
               for k, v in self.nets[which].params().items()}
        for which in NETWORKS:
            out[f"scales/{which}"] = quant.scale_rows(self.scales[which])
        return out

    def restore_weights(self, state: Mapping[str, np.ndarray]) -> None:
        """Both networks' master weights from a `weights_state` (other keys ignored), their
        codes written back with the scales they had (states saved before the scales were:
        new ones)."""
        for which in NETWORKS:
            self.nets[which].set_params(arrays_under(state, f"{which}/"))
            saved = state.get(f"scales/{which}")
            self.write_back(which, None if saved is None else quant.scales_of_rows(saved))

    def sync_target(self) -> None:
        """Hard target update: target master weights <- Q's, then target codes rewritten."""
        self._check_loaded("target")
        self.nets["target"].set_params(self.nets["q"].params())
        self.write_back("target")

    def read_weights(self, which: str, index: int) -> np.ndarray:
        """The int8 codes of layer `index` of `which` as the weight SRAM returns them now
        (read-only). Without ECC a read is a plain copy of the cells, so the copy is kept
        until the SRAM's contents change (`SRAM.version`): the passes of an update and the
        missions of an evaluation read the same codes many times. With ECC every read
        decodes (and counts what it corrects)."""
        addr, shape = self.layout[which][index]
        sram = self.weight_sram
        kept = self._weight_reads.get((which, index))
        if kept is not None and kept[0] == sram.version and sram.ecc is None:
            return kept[1]
        codes = sram.read(addr, int(np.prod(shape))).view(np.int8).reshape(shape)
        codes.flags.writeable = False
        if sram.ecc is None:
            self._weight_reads[(which, index)] = (sram.version, codes)
        return codes

    def through_activation_sram(self, codes: np.ndarray, decode_mask: np.ndarray | None = None
                                ) -> np.ndarray:
        """Each sample of a batch of int8 codes written to and read back from the activation
        buffer at address 0 (`SRAM.round_trip`). With the activation remap, each code is
        first replaced by the nearest one the buffer's cells hold; where the decoder ignores
        bit 7 (`decode_mask`), the nearest among 0..127, whatever the cell holds in bit 7."""
        sram = self.act_sram
        if sram is None or sram.chip is None:
            return codes
        flat = codes.reshape(codes.shape[0], -1).view(np.uint8)
        if self._act_stuck is not None:
            n = flat.shape[1]
            mask, value = self._act_stuck[0][:n], self._act_stuck[1][:n]
            if decode_mask is not None:  # the decoder reads c & 0x7f there: pick among
                ignored = ~decode_mask.reshape(-1)  # 0..127, as if bit 7 were stuck at 0
                mask, value = mask | ignored, value & ~ignored
            rows = flat.shape[0]
            flat = nearest_codes(flat.view(np.int8), np.tile(mask, rows),
                                 np.tile(value, rows)).view(np.uint8).reshape(rows, n)
        return sram.round_trip(flat).view(np.int8).reshape(codes.shape)

    def _check_loaded(self, which: str) -> None:
        if which not in NETWORKS:
            raise ValueError(f"which must be 'q' or 'target', got {which!r}")
        if not self.nets:
            raise RuntimeError("no network loaded: call Accelerator.load(qnet) first")
        if which not in self.nets:
            raise RuntimeError(f"the {which} network is not on the device "
                               "(loaded with inference=True)")

    # -- compute ---------------------------------------------------------------------------
    def forward(self, obs: Obs, which: str = "q", errors: Corruptor | None = None
                ) -> tuple[np.ndarray, ForwardCache]:
        """Q-values (B, n_actions) float32 of network `which` on the device, and the cache
        for `backward`. Weights are read from the weight SRAM at every call; `errors`, if
        given, corrupts every buffer read on top of the persistent faults."""
        self._check_loaded(which)
        net = self.nets[which]
        ctx = PassContext(self, which, net, obs, net.check_obs(obs), errors)
        cache = ForwardCache(which)
        x = np.asarray(obs[net.arch["input"]], dtype=np.float32)
        while len(cache.layers) < len(net.layers):
            x, layer_caches = forward_layers(ctx, len(cache.layers), x)
            cache.layers += layer_caches
        return x, cache

    def q_values(self, obs: Obs, which: str = "q") -> np.ndarray:
        """Forward pass without keeping the cache (evaluation, target values)."""
        return self.forward(obs, which)[0]

    def backward(self, cache: ForwardCache, dq: np.ndarray) -> dict[str, np.ndarray]:
        """Gradients of the loss wrt the float master weights of `cache.which`.

        This is where the protected domain meets the faulty one: gradients flow through the
        dequantized weights and activations that were actually used (codes as read, with
        their faults and injected bit errors, times their scales) and are applied to the
        float master weights unchanged: a straight-through estimator for the rounding, the
        clipping and the corruption. Keys match `Network.params()` ("<layer>.W", "<layer>.b").
        Nothing before the first GEMM has parameters, so the pass stops there.
        """
        grads: dict[str, np.ndarray] = {}
        dy = np.asarray(dq, dtype=np.float32)
        first = min(self.gemm_number)
        for layer_cache in reversed(cache.layers[first:]):
            dy = layer_cache.backward(dy, grads, need_dx=layer_cache.index != first)
        return grads

    # -- accounting ------------------------------------------------------------------------
    def cost(self, batch: int = 1, which: str = "q") -> NetworkCost:
        """Systolic counts of one forward pass of `which` over `batch` samples."""
        self._check_loaded(which)
        return network_cost(self.nets[which].gemm_shapes(batch), self.array)

    def summary(self) -> Mapping[str, Any]:
        """Where things are: SRAM sizes, faulty cells and the vdd."""
        return {"chip": self.chip.name if self.chip else None, "die": self.die,
                "vdd": self._vdd, "unsigned_activations": self.unsigned_activations,
                "protection": asdict(self.protection),
                "weight_sram_bytes": self.weight_sram.size if self.weight_sram else 0,
                "activation_sram_bytes": self.act_sram.size if self.act_sram else 0,
                "weight_faulty_cells": self.weight_sram.faulty_cells if self.weight_sram else 0}
