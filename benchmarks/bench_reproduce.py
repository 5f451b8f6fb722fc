"""Missions per second per core of one evaluation task, learning steps per second, and the
projected wall time of `berry-edge reproduce all` at the paper's budget with the shipped
policies.

    python benchmarks/bench_reproduce.py [--maps 6] [--learn-steps 1500] [--cores 2]

Times `run_task` (the unit of every table's grid) on one core at 2 and at 20 missions per
map, and one die's on-device run (`learn`, with its own evaluation of three policies), then
multiplies by the task counts of the paper-budget plan (500 maps x 2 missions per case, 10
dies x 4,000 / 6,000 steps x 2 voltages, 100 missions per row) and divides by the cores.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from berry_edge.accelerator import DeviceSpec
from berry_edge.experiments.evaluate import Case, run_task
from berry_edge.experiments.ondevice import learn
from berry_edge.experiments.reproduce import TABLES, Budget, Policies
from berry_edge.experiments.reproduce.runner import key_of
from berry_edge.rl.config import LearnConfig


def task_seconds(episodes: int, maps: int) -> float:
    """Wall time of one evaluation task (BERRY on chip 1 at 0.77 Vmin), mean over maps."""
    case = Case(policy="c3f2-berry", device=DeviceSpec("chip1", 0.7714), episodes=episodes)
    run_task(case, 1000)  # warm-up: numba, policy file, world
    started = time.perf_counter()
    for k in range(maps):
        run_task(case, k)
    return (time.perf_counter() - started) / maps


def learn_seconds(steps: int) -> float:
    cfg = LearnConfig(device=DeviceSpec("chip2", 0.7714), steps=steps, uav="tello",
                      eval_episodes=100)
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        learn(cfg, Path(tmp), progress=False)
        return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--maps", type=int, default=6)
    parser.add_argument("--learn-steps", type=int, default=1500)
    parser.add_argument("--cores", type=int, default=2)
    args = parser.parse_args()

    budget, policies = Budget(), Policies()
    plans = [t.plan(budget, policies) for t in TABLES.values()]
    cases = {key_of((c, 0)) for p in plans for c in p.cases.values()}
    learns = [cfg for p in plans for cfg in p.learns.values()]
    per_task = {e: task_seconds(e, args.maps) for e in (2, 20)}
    for e, t in per_task.items():
        print(f"evaluation task, {e} missions per map: {t:.3f} s = {e / t:.1f} missions/s "
              "per core")
    learned = learn_seconds(args.learn_steps)
    fixed = 3 * 100 * per_task[20] / 20  # the three evaluated rows of a die, 100 missions
    per_step = max(learned - fixed, 0.0) / args.learn_steps
    print(f"learn {args.learn_steps} steps + 3 x 100 missions: {learned:.1f} s "
          f"({1 / per_step:.0f} learning steps/s)")
    eval_s = len(cases) * budget.maps * per_task[budget.episodes]
    learn_s = sum(cfg.steps * per_step + fixed for cfg in learns)
    print(f"paper budget: {len(cases)} cases x {budget.maps} maps x {budget.episodes} missions "
          f"({len(cases) * budget.maps:,} tasks): {eval_s / 60:.0f} core-min; "
          f"{len(learns)} learning runs ({sum(c.steps for c in learns):,} steps): "
          f"{learn_s / 60:.0f} core-min; on {args.cores} cores: "
          f"{(eval_s + learn_s) / args.cores / 60:.0f} min")
    missing = sorted({n for p in plans for n in p.missing})
    print(f"not run for want of a policy: {', '.join(missing) or 'nothing'}")


if __name__ == "__main__":
    main()
