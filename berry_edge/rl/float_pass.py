"""The paper's clean pass: the float DQN itself, with no quantization and no SRAM.

In the paper's Algorithm 1 only the perturbed pass is quantized (line 15: per-layer 8-bit
quantization with rounding, then BErr_p); the clean pass (lines 11-13) and the actions
(line 6) use the float weights theta, and a classical DQN is a float DQN, deployed on the
int8 accelerator by post-training quantization. `FloatPasses` gives the update and the
acting the same `forward` / `backward` / `q_values` calls as `Accelerator`, computed by the
float master networks (`Network.forward` / `backward`, whose GEMMs sum in `nn.gemm`'s fixed
order), so `rl.update.td_pass` runs either way. The quantization-aware variant
(`TrainConfig.quantization_aware`) runs the clean pass on the accelerator instead.
"""

from __future__ import annotations

import numpy as np

from berry_edge.accelerator import Accelerator
from berry_edge.hw.biterrors import Corruptor
from berry_edge.nn.network import Obs


class FloatPasses:
    """Forward and backward passes of the float master networks loaded on `acc` ("q",
    "target"): the same objects the optimizer steps, so nothing is copied.

    A network caches its last forward for `backward` (each layer keeps what its backward
    needs), so `backward(cache, dq)` differentiates the last `forward` of `cache`'s network;
    `td_pass` runs the forward it differentiates last.
    """

    def __init__(self, acc: Accelerator) -> None:
        self.nets = acc.nets

    def forward(self, obs: Obs, which: str = "q", errors: Corruptor | None = None
                ) -> tuple[np.ndarray, str]:
        """Float Q-values of network `which`; the "cache" is the network's name."""
        if errors is not None:
            raise ValueError("the float pass has no SRAM to carry bit errors")
        return self.nets[which].forward(obs), which

    def q_values(self, obs: Obs, which: str = "q") -> np.ndarray:
        return self.nets[which].forward(obs)

    def backward(self, cache: str, dq: np.ndarray) -> dict[str, np.ndarray]:
        """Gradients of the master weights of network `cache` ("<layer>.W", "<layer>.b",
        the keys of `Network.params()`) from dloss/dQ of its last forward."""
        net = self.nets[cache]
        net.backward(np.asarray(dq, dtype=np.float32))
        return net.grads()
