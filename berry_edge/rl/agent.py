"""The DQN agent both loops share: epsilon-greedy acting, n-step replay, scheduled updates.

`berry-edge train` drives it over lock-step environments on error-free hardware;
`berry-edge learn` drives it with one UAV on a faulty chip. The agent owns everything a
resumed run needs (`state` / `restore`): master weights of both networks, Adam's moments,
the replay buffer, the random generator and the update counter.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from berry_edge.accelerator import Accelerator
from berry_edge.blas import one_blas_thread
from berry_edge.nn.optim import Adam
from berry_edge.rl.config import DQNConfig
from berry_edge.rl.float_pass import FloatPasses
from berry_edge.rl.replay import NStep, ReplayBuffer
from berry_edge.rl.rollout import Obs, stack
from berry_edge.rl.update import BerryPass, Passes, UpdateStats, dqn_update
from berry_edge.runio import arrays_under


class DQNAgent:
    """DQN on an `Accelerator` whose networks are already loaded."""

    def __init__(self, acc: Accelerator, cfg: DQNConfig, seed: int, num_envs: int = 1,
                 berry: BerryPass | None = None, berry_from_update: int = 0,
                 float_clean_pass: bool = False):
        """`berry`: BERRY's perturbed pass from update `berry_from_update` on (earlier
        updates are classical and unclipped); None: classical throughout.
        `float_clean_pass`: act and take the clean pass with the float networks (the
        paper's DQN, `rl.float_pass`); else on the accelerator (quantization-aware, and
        on-device learning)."""
        self.acc, self.cfg, self.seed = acc, cfg, seed
        self.berry, self.berry_from_update = berry, berry_from_update
        self.clean: Passes = FloatPasses(acc) if float_clean_pass else acc
        self.rng = np.random.default_rng([seed, 0xD0])  # exploration and replay sampling
        self.opt = Adam(lr=cfg.lr, eps=cfg.adam_eps)
        q = acc.nets["q"]
        self.replay = ReplayBuffer(cfg.buffer_size, tuple(q.arch["obs"]["depth"]),
                                   int(np.prod(q.arch["obs"]["goal"])))
        self.nsteps = [NStep(cfg.n_step, cfg.gamma) for _ in range(num_envs)]
        self.updates = 0

    def act(self, observations: list[Obs], epsilon: float) -> np.ndarray:
        """Epsilon-greedy actions for a batch of observations (one inference on the device)."""
        greedy = np.argmax(self.clean.q_values(stack(observations)), axis=1)
        explore = self.rng.random(len(observations)) < epsilon
        random = self.rng.integers(0, self.acc.nets["q"].n_outputs, len(observations))
        return np.where(explore, random, greedy)

    def observe(self, env: int, obs: Obs, action: int, reward: float, next_obs: Obs,
                terminated: bool, truncated: bool) -> None:
        for transition in self.nsteps[env].push(obs, action, reward, next_obs, terminated,
                                                truncated):
            self.replay.add(*transition)

    def due_updates(self, env_step: int) -> int:
        """Updates owed after `env_step` env steps: one per train_frequency past the start."""
        if env_step < self.cfg.learning_starts:
            return 0
        return max(0, (env_step - self.cfg.learning_starts) // self.cfg.train_frequency
                   - self.updates)

    @one_blas_thread()
    def update(self) -> UpdateStats:
        """One update, then the hard target copy when it is due."""
        c = self.cfg
        warm = self.berry is not None and self.updates < self.berry_from_update
        stats = dqn_update(self.acc, self.opt, self.replay.sample(c.batch_size, self.rng),
                           update=self.updates, delta=c.huber_delta,
                           max_grad_norm=c.max_grad_norm,
                           weight_clip_std=None if warm else c.weight_clip_std,
                           berry=None if warm else self.berry, seed=self.seed,
                           clean=self.clean)
        self.updates += 1
        if self.updates % c.target_update == 0:
            self.acc.sync_target()
        return stats

    # -- resume --------------------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        """Arrays that restore this agent exactly (between episodes: n-step buffers empty)."""
        out = self.acc.weights_state()
        out |= {f"adam_m/{k}": v for k, v in self.opt.m.items()}
        out |= {f"adam_v/{k}": v for k, v in self.opt.v.items()}
        r = self.replay
        out |= {f"replay/{k}": getattr(r, k)[:r.size] for k in ReplayBuffer.ARRAYS}
        out["counters"] = np.array([self.updates, self.opt.t, r.size, r.next_index], np.int64)
        out["rng"] = np.array(json.dumps(self.rng.bit_generator.state))
        return out

    def restore(self, state: dict[str, Any]) -> None:
        self.opt.m = {k: v.copy() for k, v in arrays_under(state, "adam_m/").items()}
        self.opt.v = {k: v.copy() for k, v in arrays_under(state, "adam_v/").items()}
        for k, v in arrays_under(state, "replay/").items():
            getattr(self.replay, k)[: len(v)] = v
        self.updates, self.opt.t, self.replay.size, self.replay.next_index = (
            int(x) for x in state["counters"])
        self.rng.bit_generator.state = json.loads(str(state["rng"]))
        self.acc.restore_weights(state)
