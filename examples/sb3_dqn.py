"""Stable-Baselines3 DQN on berry_edge/UavNav-v0 with the project's recipe, evaluated on the
200 report missions of `berry-edge evaluate --policy P --ber 0 --maps 100 --episodes 2`.

    pip install torch --index-url https://download.pytorch.org/whl/cpu   (no CUDA wheels)
    pip install ".[sb3]"
    python examples/sb3_dqn.py --steps 60000 --out runs/sb3-dqn   (the policy: best.zip)

The recipe is the one `berry-edge train --mode classical` uses (berry_edge/rl/config.py):
Double DQN, 3-step returns, gamma 0.98, Adam lr 2.5e-4 eps 1e-4, Huber loss, gradient-norm
clip 10, batch 32, one update per 4 env steps, updates from 5,000 steps, a hard target copy
every 1,000 updates, epsilon 1 -> 0.05 over 40 % of the steps, the C3F2 network (float32
here, no int8 and no accelerator), one environment instead of 8 lock-step ones (the same
one update per 4 env steps), and the checkpoint kept is the best on 100 held-out selection
maps, evaluated every 10,000 steps. Stock SB3 DQN is not Double DQN (its target takes the
max of the target network); DoubleDQN below changes only that line. SB3's n-step replay
takes one Box observation, so the Dict observation (float32 depth, as the project's networks
see it) is flattened and the network splits it again.

The script prints the success rate on the report missions with its 95 % Wilson interval, and
the mean flight time and energy of the successful missions; it quotes no figures itself.
`--report-missions`, `--selection-missions` and `--learning-starts` shrink a run to a smoke
test (tests/test_examples.py).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
import torch.nn.functional as F
from gymnasium.wrappers import FlattenObservation
from stable_baselines3 import DQN
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

import berry_edge
from berry_edge.constants import REPORT_SEED_BASE
from berry_edge.nav.camera import HEIGHT, WIDTH

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling script, run or loaded
from sb3_stock import (
    REPORT_MISSIONS,
    SELECTION_MISSIONS,
    KeepBestOnSelectionMaps,
    TrainingMaps,
    fly,
    positive,
    success_line,
)

DEPTH_SIZE = HEIGHT * WIDTH


def make_env(world: str) -> gym.Env:
    """The registered env with the float32 depth in [0, 1] the project's networks see (the
    registered default is uint8), flattened to one Box."""
    return FlattenObservation(gym.make(berry_edge.ENV_ID, world=world, depth_format="float32"))


class C3F2(BaseFeaturesExtractor):
    """The C3F2 stem on the flattened observation (depth image, then the goal 4-vector):
    conv 5x5/2 16 -> pool 2 -> conv 3x3 32 -> pool 2 -> conv 3x3 pad 1 64 -> 1024 features,
    with the goal appended. SB3's Q head (net_arch=[1024]) adds FC 1024 -> FC 25."""

    def __init__(self, observation_space: gym.spaces.Box):
        super().__init__(observation_space, features_dim=64 * 4 * 4 + 4)
        self.stem = nn.Sequential(
            nn.Conv2d(1, 16, 5, stride=2), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(16, 32, 3), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(32, 64, 3, padding=1), nn.ReLU(), nn.Flatten())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        depth = obs[:, :DEPTH_SIZE].reshape(-1, 1, HEIGHT, WIDTH)
        return torch.cat([self.stem(depth), obs[:, DEPTH_SIZE:]], dim=1)


class DoubleDQN(DQN):
    """SB3 DQN with the Double-DQN target: the online network picks the next action, the
    target network values it."""

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = data.discounts if data.discounts is not None else self.gamma
            with torch.no_grad():
                best = self.q_net(data.next_observations).argmax(dim=1, keepdim=True)
                next_q = torch.gather(self.q_net_target(data.next_observations), 1, best)
                target = data.rewards + (1 - data.dones) * discounts * next_q
            q = torch.gather(self.q_net(data.observations), 1, data.actions.long())
            loss = F.smooth_l1_loss(q, target)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=positive, default=60_000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--world", default="medium")
    parser.add_argument("--eval-every", type=positive, default=10_000,
                        help="env steps between selection evaluations")
    parser.add_argument("--learning-starts", type=positive, default=5_000,
                        help="env steps before the first update")
    parser.add_argument("--selection-missions", type=positive, default=SELECTION_MISSIONS)
    parser.add_argument("--report-missions", type=positive, default=REPORT_MISSIONS,
                        help="report missions flown at the end (seeds REPORT_SEED_BASE + i)")
    parser.add_argument("--out", type=Path, default=Path("runs/sb3-dqn"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    env = TrainingMaps(make_env(args.world), args.seed, 0)
    model = DoubleDQN(
        "MlpPolicy", env, learning_rate=2.5e-4, buffer_size=args.steps,
        learning_starts=args.learning_starts, batch_size=32, gamma=0.98, train_freq=4,
        gradient_steps=1, n_steps=3, target_update_interval=4 * 1_000, exploration_fraction=0.4,
        exploration_initial_eps=1.0, exploration_final_eps=0.05, max_grad_norm=10.0,
        policy_kwargs={"features_extractor_class": C3F2, "net_arch": [1024],
                       "optimizer_kwargs": {"eps": 1e-4}},
        seed=args.seed, device="cpu")
    keep_best = KeepBestOnSelectionMaps(make_env(args.world), args.eval_every,
                                        args.selection_missions)
    model.learn(args.steps, callback=keep_best)
    model.policy.load_state_dict(keep_best.weights)
    model.save(args.out / "best.zip")
    ends = fly(model, make_env(args.world), range(REPORT_SEED_BASE,
                                                  REPORT_SEED_BASE + args.report_missions))
    ok = [i for i in ends if i["success"]]
    minutes = (time.perf_counter() - started) / 60
    print(f"SB3 {stable_baselines3.__version__}, torch {torch.__version__}, {args.steps} steps, "
          f"seed {args.seed}, {minutes:.1f} min")
    print(success_line(ends))
    print(f"{'successful' if ok else 'all'} missions: "
          f"{np.mean([i['flight_time_s'] for i in ok or ends]):.2f} s, "
          f"{np.mean([i['flight_energy_J'] for i in ok or ends]):.2f} J on average")


if __name__ == "__main__":
    main()
