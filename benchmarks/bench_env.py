"""Env steps per second with the depth camera on one core (target >= 5,000).

    /work/venv/bin/python benchmarks/bench_env.py [--steps N] [--world medium]

Random actions, resets included (each episode is a new layout), after a warm-up that compiles
the camera's numba kernel. Also reports the camera alone and the scripted pilot's flights.
Pin to one core with `taskset -c 0` for a one-core figure.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from berry_edge.nav.env import UavNavEnv
from berry_edge.nav.planner import fly

TARGET = 5_000


def steps_per_second(world: str, steps: int) -> tuple[float, float]:
    env = UavNavEnv(world)
    actions = np.random.default_rng(0).integers(0, 25, steps)
    env.reset(seed=0)
    for a in actions[:200]:                        # warm-up
        if any(env.step(int(a))[2:4]):
            env.reset()
    env.reset(seed=1)
    episodes = 0
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
            episodes += 1
    elapsed = time.perf_counter() - start
    return steps / elapsed, steps / max(episodes, 1)


def camera_per_second(world: str, frames: int) -> float:
    env = UavNavEnv(world)
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(frames):
        env._observation()
    return frames / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--worlds", nargs="+", default=["sparse", "medium", "dense"])
    args = parser.parse_args()
    for world in args.worlds:
        rate, length = steps_per_second(world, args.steps)
        frames = camera_per_second(world, 5_000)
        start = time.perf_counter()
        pilot = [fly(UavNavEnv(world), seed) for seed in range(20)]
        pilot_steps = sum(e.steps for e in pilot)
        pilot_rate = pilot_steps / (time.perf_counter() - start)
        print(f"{world:7s} env {rate:7.0f} steps/s ({rate / TARGET:.2f}x the {TARGET} target; "
              f"random actions, mean episode {length:.1f} steps)  camera alone {frames:7.0f} "
              f"frames/s  scripted pilot {pilot_rate:5.0f} steps/s")


if __name__ == "__main__":
    main()
