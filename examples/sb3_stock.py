"""Stock Stable-Baselines3 PPO or DQN on berry_edge/UavNav-v0's Dict observation, saved as a
zip that `berry-edge policy import` deploys, evaluated on the 200 report missions of
`berry-edge evaluate --policy P --ber 0 --maps 100 --episodes 2`.

    pip install torch --index-url https://download.pytorch.org/whl/cpu   (no CUDA wheels)
    pip install ".[sb3]"
    python examples/sb3_stock.py ppo --out runs/sb3       (runs/sb3/ppo.zip)
    python examples/sb3_stock.py dqn --out runs/sb3       (runs/sb3/dqn.zip)
    berry-edge policy import runs/sb3/ppo.zip --out ppo.npz --missions 200

Both use `MultiInputPolicy` on the registered env (uint8 depth, so SB3 builds NatureCNN on
it; the goal is flattened and concatenated), the one model layout the accelerator runs
(examples/sb3_dqn.py flattens the observation and does not import). What is ours:

- PPO: SB3's defaults except `activation_fn=nn.ReLU` in the MLP head, since SB3's
  actor-critic default Tanh is not a layer the accelerator runs; 4 environments. PPO
  collects whole rollouts (n_steps 2048 x 4 envs), so a budget is rounded up to them.
- DQN: SB3's `DQN` class as shipped (single-step, not Double DQN) with the hyperparameters
  of the project's classical recipe where SB3 has them (`DQN_RECIPE`), rather than SB3's
  defaults, which are set for Atari budgets of millions of steps (a target copy every
  10,000 steps, exploration over the first 10 %). SB3 refuses n-step returns on a Dict
  observation, so the recipe's 3-step returns are left out; the MLP head is SB3's default.
- Both: every training episode on its own map from the project's training seeds (below the
  selection and report seeds, `TrainingMaps`), and the weights kept are the best on the 100
  selection missions, flown every `--eval-every` env steps and at the end, as the project's
  own training keeps them. The run is fixed by `--seed` (torch on one thread, CPU).

The script prints the success rate of the kept model on the report missions with its 95 %
Wilson interval, and the wall time; it quotes no figures itself. The budget options shrink a
run to a smoke test (tests/test_examples.py).
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn

import berry_edge
from berry_edge.constants import REPORT_SEED_BASE, SELECTION_SEED_BASE
from berry_edge.rl.rollout import training_seed
from berry_edge.stats import wilson

REPORT_MISSIONS = 200
"""`--maps 100 --episodes 2`: mission seeds REPORT_SEED_BASE + i, i < 200."""
SELECTION_MISSIONS = 100
PPO_ENVS = 4
DQN_RECIPE: dict[str, Any] = {
    "learning_rate": 2.5e-4, "batch_size": 32, "gamma": 0.98, "train_freq": 4,
    "gradient_steps": 1, "target_update_interval": 4 * 1_000, "exploration_fraction": 0.4,
    "exploration_initial_eps": 1.0, "exploration_final_eps": 0.05, "max_grad_norm": 10.0,
    "policy_kwargs": {"optimizer_kwargs": {"eps": 1e-4}}}
"""berry_edge/rl/config.py's classical recipe in SB3's terms: Adam lr 2.5e-4 eps 1e-4,
batch 32, gamma 0.98, one update per 4 env steps, a hard target copy every 1,000 updates,
epsilon 1 -> 0.05 over 40 % of the steps, gradient-norm clip 10 (SB3's DQN loss is Huber,
as the recipe's). The buffer holds the whole run and updates start at `--learning-starts`."""


class TrainingMaps(gym.Wrapper):
    """Every training episode of environment `env_index` on its own map from the project's
    training seed range (below the selection and report seeds)."""

    def __init__(self, env: gym.Env, run_seed: int, env_index: int):
        super().__init__(env)
        self.run_seed, self.env_index, self.episode = run_seed, env_index, 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Any, dict[str, Any]]:
        self.episode += 1
        return self.env.reset(seed=training_seed(self.run_seed, self.env_index, self.episode),
                              options=options)


def make_env(world: str) -> gym.Env:
    """The registered env as SB3 sees it by default: uint8 depth, the goal vector."""
    return gym.make(berry_edge.ENV_ID, world=world)


def fly(model: BaseAlgorithm, env: gym.Env, seeds: range) -> list[dict[str, Any]]:
    """The final info of one greedy mission per seed."""
    ends = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(int(action))
            done = terminated or truncated
        ends.append(info)
    return ends


class KeepBestOnSelectionMaps(BaseCallback):
    """Every `every` env steps (a multiple of the number of envs) and at the end, flies the
    selection missions greedily and keeps the best weights (the first of equals)."""

    def __init__(self, env: gym.Env, every: int, missions: int = SELECTION_MISSIONS):
        super().__init__()
        self.env, self.every, self.missions = env, every, missions
        self.best, self.weights = -1.0, None
        self.last = 0

    def _on_step(self) -> bool:
        if self.num_timesteps // self.every > self.last // self.every:
            self._evaluate()
        return True

    def _on_training_end(self) -> None:
        if self.num_timesteps != self.last:
            self._evaluate()

    def _evaluate(self) -> None:
        self.last = self.num_timesteps
        seeds = range(SELECTION_SEED_BASE, SELECTION_SEED_BASE + self.missions)
        rate = float(np.mean([i["success"] for i in fly(self.model, self.env, seeds)]))
        print(f"step {self.num_timesteps}: {100 * rate:.0f} % on the selection maps", flush=True)
        if rate > self.best:
            self.best, self.weights = rate, copy.deepcopy(self.model.policy.state_dict())


def build(args: argparse.Namespace) -> BaseAlgorithm:
    """The untrained model of `args.algo` on its training envs, seeded by `args.seed`."""
    if args.algo == "ppo":
        envs = DummyVecEnv([lambda i=i: Monitor(TrainingMaps(make_env(args.world), args.seed, i))
                            for i in range(PPO_ENVS)])
        return PPO("MultiInputPolicy", envs, n_steps=args.ppo_n_steps,
                   policy_kwargs={"activation_fn": nn.ReLU}, seed=args.seed, device="cpu")
    env = Monitor(TrainingMaps(make_env(args.world), args.seed, 0))
    return DQN("MultiInputPolicy", env, buffer_size=args.steps,
               learning_starts=args.learning_starts, seed=args.seed, device="cpu",
               **copy.deepcopy(DQN_RECIPE))


def success_line(ends: list[dict[str, Any]]) -> str:
    """The success rate of the missions that ended in `ends`, with its Wilson interval."""
    successes = sum(bool(i["success"]) for i in ends)
    low, high = wilson(successes, len(ends))
    return (f"success on the {len(ends)} report missions: {100 * successes / len(ends):.1f} % "
            f"({successes}/{len(ends)}, 95 % Wilson interval {100 * low:.1f}-{100 * high:.1f})")


def positive(text: str) -> int:
    """An argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("algo", choices=("ppo", "dqn"))
    parser.add_argument("--steps", type=positive, default=60_000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--world", default="medium")
    parser.add_argument("--eval-every", type=positive, default=10_000,
                        help="env steps between selection evaluations")
    parser.add_argument("--learning-starts", type=positive, default=5_000,
                        help="DQN: env steps before the first update")
    parser.add_argument("--ppo-n-steps", type=positive, default=2048,
                        help="PPO: steps per env per rollout (SB3's default 2048)")
    parser.add_argument("--selection-missions", type=positive, default=SELECTION_MISSIONS)
    parser.add_argument("--report-missions", type=positive, default=REPORT_MISSIONS,
                        help="report missions flown at the end (seeds REPORT_SEED_BASE + i)")
    parser.add_argument("--out", type=Path, default=Path("runs/sb3"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    model = build(args)
    keep_best = KeepBestOnSelectionMaps(make_env(args.world), args.eval_every,
                                        args.selection_missions)
    model.learn(args.steps, callback=keep_best)
    model.policy.load_state_dict(keep_best.weights)
    model.save(args.out / f"{args.algo}.zip")
    ends = fly(model, make_env(args.world),
               range(REPORT_SEED_BASE, REPORT_SEED_BASE + args.report_missions))
    minutes = (time.perf_counter() - started) / 60
    print(f"{args.algo.upper()}: SB3 {stable_baselines3.__version__}, torch {torch.__version__}, "
          f"{model.num_timesteps} steps, seed {args.seed}, {minutes:.1f} min")
    print(success_line(ends))


if __name__ == "__main__":
    main()
