"""The machine that runs a network on the emulated silicon: forward, backward, write-back, cost.

It sits above both `berry_edge.hw` (chips, SRAM, kernels, accounting) and `berry_edge.nn`
(layers, networks), so imports run one way::

    cli -> experiments -> rl -> accelerator -> (nn, nav) -> hw

`Accelerator` (in `device`) holds the memory map and the passes and is built from a
`DeviceSpec` (in `spec`: chip, vdd, die, decoding, protection); `steps` says, in one table,
what each layer kind does on the device and what it keeps for the backward pass.
"""

from berry_edge.accelerator.device import NETWORKS, Accelerator, ForwardCache, QuantConfig
from berry_edge.accelerator.spec import FAULT_FREE, DeviceSpec
from berry_edge.accelerator.steps import unsigned_decode_masks

__all__ = ["FAULT_FREE", "NETWORKS", "Accelerator", "DeviceSpec", "ForwardCache",
           "QuantConfig", "unsigned_decode_masks"]
