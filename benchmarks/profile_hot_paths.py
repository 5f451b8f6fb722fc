"""cProfile of a BERRY update or of an evaluation task, top lines by own time.

    python benchmarks/profile_hot_paths.py update [--policy c3f2] [--n 30]
    python benchmarks/profile_hot_paths.py evaluate [--maps 10]

`update`: n BERRY updates (batch 32, p = 1 %, weights and activations perturbed, weight clip
at 3 std) through `berry_edge.rl.update.dqn_update` on random batches, after 3 warm-up
updates; the profile is the main thread's (the perturbed pass runs on a second thread when
there are two cores). `evaluate`: `run_task` of c3f2-berry on chip 2 at 0.70 Vmin, maps
1..n with 2 missions each, after one warm-up task. Both print their rate first.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported

import argparse
import cProfile
import pstats
import time

import numpy as np
from bench_update import make_batch


def profile_update(policy: str, n: int) -> cProfile.Profile:
    from berry_edge.accelerator import FAULT_FREE, Accelerator
    from berry_edge.nn.network import Network
    from berry_edge.nn.optim import Adam
    from berry_edge.nn.policies import ARCHITECTURES
    from berry_edge.rl.update import BerryPass, dqn_update

    rng = np.random.default_rng(0)

    def batch() -> dict:
        b = make_batch(rng)
        return {"obs": b["s"], "next_obs": b["s2"], "action": b["a"], "ret": b["r"],
                "discount": (0.98 ** 3 * (1 - b["done"])).astype(np.float32)}

    batches = [batch() for _ in range(4)]
    acc = Accelerator.from_spec(FAULT_FREE, Network(ARCHITECTURES[policy](), seed=0))
    opt = Adam()
    kw = {"delta": 1.0, "max_grad_norm": 10.0, "weight_clip_std": 3.0,
          "berry": BerryPass(0.01, activations=True), "seed": 1}
    for i in range(3):
        dqn_update(acc, opt, batches[i % 4], update=i, **kw)
    profile = cProfile.Profile()
    start = time.perf_counter()
    profile.enable()
    for i in range(n):
        dqn_update(acc, opt, batches[i % 4], update=100 + i, **kw)
    profile.disable()
    print(f"{policy}: {n / (time.perf_counter() - start):.1f} updates/s (under the profiler)")
    return profile


def profile_evaluate(maps: int) -> cProfile.Profile:
    from berry_edge.accelerator import DeviceSpec
    from berry_edge.experiments.evaluate import Case, run_task

    case = Case(policy="c3f2-berry", device=DeviceSpec("chip2", 0.70), episodes=2)
    run_task(case, 0)
    profile = cProfile.Profile()
    start = time.process_time()
    profile.enable()
    missions = sum(len(run_task(case, k)) for k in range(1, maps + 1))
    profile.disable()
    print(f"{missions} missions, {missions / (time.process_time() - start):.1f} per CPU second "
          "(under the profiler)")
    return profile


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("update", "evaluate"))
    parser.add_argument("--policy", default="c3f2")
    parser.add_argument("--n", type=int, default=30, help="updates")
    parser.add_argument("--maps", type=int, default=10)
    parser.add_argument("--top", type=int, default=15)
    args = parser.parse_args()
    profile = (profile_update(args.policy, args.n) if args.what == "update"
               else profile_evaluate(args.maps))
    pstats.Stats(profile).sort_stats("tottime").print_stats(args.top)


if __name__ == "__main__":
    main()
