"""Milliseconds per `render()` frame of the registered env with render_mode="rgb_array".

    python benchmarks/bench_render.py [--frames N] [--world medium]

One frame per step along random flights (resets included, each a new layout), after a
warm-up of a few frames. Reports the median and the mean per frame.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from berry_edge.nav.env import UavNavEnv


def frame_times(world: str, frames: int) -> list[float]:
    env = UavNavEnv(world, render_mode="rgb_array")
    actions = np.random.default_rng(0).integers(0, 25, frames + 5)
    env.reset(seed=0)
    times = []
    for k, a in enumerate(actions):
        start = time.perf_counter()
        env.render()
        if k >= 5:                                 # warm-up
            times.append(time.perf_counter() - start)
        if any(env.step(int(a))[2:4]):
            env.reset()
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--world", default="medium")
    args = parser.parse_args()
    times = frame_times(args.world, args.frames)
    print(f"render rgb_array, {args.world}, {len(times)} frames: median "
          f"{1e3 * statistics.median(times):.2f} ms, mean {1e3 * statistics.mean(times):.2f} ms")


if __name__ == "__main__":
    main()
