"""Missions per second of `berry-edge evaluate` vs an SB3-style lock-step float baseline.

    python benchmarks/bench_evaluate.py [--maps 100] [--episodes 2] [--policy c3f2-berry]

berry-edge flies the report missions (maps x episodes, e.g. the 200 of `evaluate --maps 100
--episodes 2`) through `berry_edge.experiments.evaluate.evaluate`, on one and on two worker
processes, for three deployments: error-free, random bit errors at p = 1 % (weights and
activations) and chip 2 at 0.70 Vmin (each die's persistent fault map generated per task).
The baseline drives the same greedy policy over the same missions in lock-step the way
Stable-Baselines3's `predict` over a vector of environments does: one process, 32 missions
at a time, a float32 forward of the same weights per step in PyTorch (the `bench` extra; in
numpy if PyTorch is absent), no fault emulation. Both fly the same UavNavEnv, so the ratio
is the cost of the emulated accelerator and of deploying the fault maps. Ratios are of
missions per second in the same run; "per core" divides by the processes used.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported

import argparse
import time
from collections.abc import Callable

import numpy as np

from berry_edge.accelerator import DeviceSpec
from berry_edge.experiments.evaluate import Case, evaluate, mission_seeds
from berry_edge.nav.env import UavNavEnv
from berry_edge.nn.summary import load_policy
from berry_edge.rl.rollout import fly_missions


def float_q_function(policy: str) -> tuple[str, Callable]:
    """The policy's float32 forward: PyTorch (one thread) if installed, else numpy."""
    net = load_policy(policy).astype(np.float32)
    try:
        import torch
    except ImportError:
        return "numpy float32", net.forward
    torch.set_num_threads(1)
    layers, shapes = [], net.shapes
    for i, (spec, layer) in enumerate(zip(net.arch["layers"], net.layers, strict=True)):
        kind = spec["type"]
        if kind in ("conv2d", "linear"):
            w, b = (torch.from_numpy(layer.params[k]) for k in ("W", "b"))
            if kind == "conv2d":
                mod = torch.nn.Conv2d(shapes[i][0], spec["out"], spec["kernel"],
                                      spec["stride"], spec["padding"])
            else:
                mod = torch.nn.Linear(shapes[i][0], spec["out"])
            mod.weight.data, mod.bias.data = w.clone(), b.clone()
            layers.append((kind, mod))
        elif kind == "maxpool2d":
            layers.append((kind, torch.nn.MaxPool2d(spec["kernel"])))
        else:
            layers.append((kind, spec.get("key")))

    def q(obs: dict[str, np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            x = torch.from_numpy(obs[net.arch["input"]])
            for kind, mod in layers:
                if kind == "relu":
                    x = torch.relu(x)
                elif kind == "flatten":
                    x = x.flatten(1)
                elif kind == "concat":
                    x = torch.cat([x, torch.from_numpy(obs[mod])], 1)
                else:
                    x = mod(x)
            return x.numpy()

    return f"PyTorch {torch.__version__} float32", q


def baseline(policy: str, seeds: list[int], world: str) -> tuple[str, float]:
    name, q = float_q_function(policy)
    fly_missions(q, lambda: UavNavEnv(world), seeds[:8])  # warm-up (camera kernel)
    start = time.perf_counter()
    fly_missions(q, lambda: UavNavEnv(world), seeds)
    return name, len(seeds) / (time.perf_counter() - start)


def ours(case: Case, maps: int, workers: int) -> float:
    evaluate(case, 2, workers=1)  # warm-up: numba caches, data files
    start = time.perf_counter()
    evaluate(case, maps, workers=workers)
    return maps * case.episodes / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--policy", default="c3f2-berry")
    args = parser.parse_args()
    base = Case(policy=args.policy, ber=0.0, episodes=args.episodes)
    seeds = [s for k in range(args.maps) for s in mission_seeds(base, k)]
    name, theirs = baseline(args.policy, seeds, base.world)
    print(f"baseline ({name}, lock-step, 1 process): {theirs:.1f} missions/s "
          f"over {len(seeds)} missions")
    cases = {"error-free": base, "random p = 1 %": Case(policy=args.policy, ber=0.01,
                                                       episodes=args.episodes),
             "chip2 0.70 Vmin": Case(policy=args.policy, device=DeviceSpec("chip2", 0.70),
                                     episodes=args.episodes)}
    for label, case in cases.items():
        for workers in (1, 2):
            rate = ours(case, args.maps, workers)
            print(f"berry-edge {label}, {workers} process(es): {rate:.1f} missions/s; "
                  f"per core {rate / workers / theirs:.2f}x the baseline")


if __name__ == "__main__":
    main()
