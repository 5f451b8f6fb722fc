"""The Lockstep skeleton of train and learn: map seeds, episode bookkeeping, update schedule."""

import numpy as np
from conftest import TINY_ARCH

from berry_edge.accelerator import Accelerator
from berry_edge.nn.network import Network
from berry_edge.rl.agent import DQNAgent
from berry_edge.rl.config import DQNConfig
from berry_edge.rl.loop import Lockstep
from berry_edge.rl.rollout import training_seed


class FixedLengthEnv:
    """Episodes of `length` steps with reward 1 per step; records the seeds it is reset with."""

    def __init__(self, length: int):
        self.length, self.seeds, self.t = length, [], 0

    def _obs(self):
        rng = np.random.default_rng(self.seeds[-1] + self.t)
        return {"depth": rng.random((1, 48, 48), dtype=np.float32),
                "goal": rng.standard_normal(4).astype(np.float32)}

    def reset(self, seed):
        self.seeds.append(seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        done = self.t == self.length
        return self._obs(), 1.0, done, False, {"success": done, "t": self.t}


def _agent(num_envs: int) -> DQNAgent:
    acc = Accelerator()
    acc.load(Network(TINY_ARCH, seed=0).astype(np.float32))
    cfg = DQNConfig(learning_starts=8, batch_size=4, buffer_size=200, train_frequency=2)
    return DQNAgent(acc, cfg, seed=0, num_envs=num_envs)


def test_episodes_map_seeds_and_updates_over_lockstep_envs():
    envs = [FixedLengthEnv(3), FixedLengthEnv(4)]
    agent = _agent(2)
    loop = Lockstep(agent, envs, seed=7)
    ended, updates = [], 0
    for _ in range(12):
        ended += loop.step(epsilon=0.5)
        updates += sum(1 for _ in loop.updates())
    assert loop.env_step == 24
    assert updates == agent.updates == (24 - 8) // 2
    # env 0 ends at steps 3, 6, 9, 12; env 1 at 4, 8, 12 (in env order within a step)
    assert [(e.env, e.length) for e in ended] == [(0, 3), (1, 4), (0, 3), (1, 4), (0, 3),
                                                  (0, 3), (1, 4)]
    assert [e.number for e in ended] == list(range(7)) and loop.episodes == 7
    assert all(e.episode_return == e.length and e.info["success"] for e in ended)
    # env i runs the maps labelled i + 2k, its first one labelled 0
    assert envs[0].seeds == [training_seed(7, 0, label) for label in (0, 2, 4, 6, 8)]
    assert envs[1].seeds == [training_seed(7, 1, label) for label in (0, 3, 5, 7)]


def test_cut_episodes_end_the_running_ones_and_a_resumed_loop_continues_the_labels():
    env = FixedLengthEnv(5)
    loop = Lockstep(_agent(1), [env], seed=3, env_step=40, episodes=9)
    assert env.seeds == [training_seed(3, 0, 9)]
    assert loop.step(0.0) == [] and loop.step(0.0) == []
    cut = loop.cut_episodes()
    assert [(e.number, e.length, e.info["t"]) for e in cut] == [(9, 2, 2)]
    assert loop.episodes == 10 and loop.env_step == 42
    assert loop.cut_episodes() == []  # nothing under way any more
