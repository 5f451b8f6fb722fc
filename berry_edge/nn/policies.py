"""The two named policy architectures of the paper, as architecture specs.

Observation (shared with the navigation world): a 1 x 48 x 48 depth image in [0, 1] and a
4-vector (sin/cos of the goal bearing, distance/15, altitude/5) fed to the first FC layer.

- C3F2 (docs/training-notes.md, Network and DQN: 1.10 M parameters, the paper's 1.1 MB of int8):
  conv 5x5/2 16 ch -> pool 2 -> conv 3x3 32 ch -> pool 2 -> conv 3x3 pad 1 64 ch -> 1024 + goal ->
  FC 1024 -> FC 25. About 95% of the parameters are in the first FC layer, as in PEDRA's network.
- C5F4: the same stem with two more 3x3 convolutions (one before the second pool, one after
  the 64-channel conv) and two more FC layers (1024 -> 1024 -> 64), 2.24 M parameters:
  2.03x the C3F2 (the paper: about 1.98x). The paper gives no layer list, only "5 Conv and 4
  FC layers" and the ratio, so these layers are the project's choice; they are kept (not
  resized to 1.98x) because the shipped and training C5F4 policies use them. Its systolic
  cost, not its parameter count, sets its compute power and latency in the flight chain
  (berry_edge.nav.flight.Compute): 2.11x the C3F2's energy per inference, 1.99x its cycles.
"""

from __future__ import annotations

from typing import Any

OBS_SHAPE = {"depth": [1, 48, 48], "goal": [4]}
N_ACTIONS = 25


def _conv(out: int, kernel: int, stride: int = 1, padding: int = 0) -> list[dict[str, Any]]:
    return [{"type": "conv2d", "out": out, "kernel": kernel, "stride": stride,
             "padding": padding}, {"type": "relu"}]


def _fc(out: int, relu: bool = True) -> list[dict[str, Any]]:
    return [{"type": "linear", "out": out}] + ([{"type": "relu"}] if relu else [])


_POOL = [{"type": "maxpool2d", "kernel": 2}]
_HEAD = [{"type": "flatten"}, {"type": "concat", "key": "goal"}]


def c3f2() -> dict[str, Any]:
    layers = (_conv(16, 5, stride=2) + _POOL + _conv(32, 3) + _POOL + _conv(64, 3, padding=1)
              + _HEAD + _fc(1024) + _fc(N_ACTIONS, relu=False))
    return {"name": "c3f2", "input": "depth", "obs": OBS_SHAPE, "layers": layers}


def c5f4() -> dict[str, Any]:
    layers = (_conv(16, 5, stride=2) + _POOL + _conv(32, 3, padding=1) + _conv(32, 3) + _POOL
              + _conv(64, 3, padding=1) + _conv(64, 3, padding=1)
              + _HEAD + _fc(1024) + _fc(1024) + _fc(64) + _fc(N_ACTIONS, relu=False))
    return {"name": "c5f4", "input": "depth", "obs": OBS_SHAPE, "layers": layers}


ARCHITECTURES = {"c3f2": c3f2, "c5f4": c5f4}
"""Named architectures, each a function returning a fresh spec."""
