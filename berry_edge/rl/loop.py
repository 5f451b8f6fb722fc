"""The act / observe / reset / update skeleton that `train` and `learn` share.

`Lockstep` drives a `DQNAgent` over N environments stepped in lock-step (one batched
inference chooses the N actions). The caller writes its own loop around it, as CleanRL's
dqn.py reads, and keeps its own bookkeeping (metrics rows, energy, checkpoints):

    loop = Lockstep(agent, envs, seed)
    while loop.env_step < total_steps:
        for episode in loop.step(epsilon):   # episodes that ended in this step
            ...
        for update in loop.updates():        # the updates now due
            ...

Training maps: environment i runs the episodes labelled i, i + N, i + 2N, ... (map seed
`training_seed(seed, i, label)`), except that the first episode of every environment is
labelled `episodes` (0 in a fresh run). That is how the seeds have always been drawn, kept
so that a run seed gives the same numbers; with one environment the labels are simply
0, 1, 2, ... (and a resumed run continues at the label of its next episode).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from berry_edge.errors import BerryError
from berry_edge.rl.agent import DQNAgent
from berry_edge.rl.rollout import training_seed
from berry_edge.rl.update import UpdateStats


@dataclass(frozen=True)
class Episode:
    """One training episode that ended: its number in order of ending, the environment that
    flew it, its return and length, and the env's `info` after its last step."""

    number: int
    env: int
    episode_return: float
    length: int
    info: dict[str, Any]


@dataclass(frozen=True)
class Update:
    """One agent update and its wall time in milliseconds."""

    stats: UpdateStats
    ms: float


class Lockstep:
    """An agent acting epsilon-greedily in lock-step environments, with n-step replay and
    the updates its schedule owes. `env_step` and `episodes` start where a resumed run left
    off (between episodes)."""

    def __init__(self, agent: DQNAgent, envs: Sequence[Any], seed: int, env_step: int = 0,
                 episodes: int = 0):
        self.agent, self.envs, self.seed = agent, list(envs), seed
        self.env_step, self.episodes = env_step, episodes
        n = len(self.envs)
        self.label = [episodes + i for i in range(n)]
        self.obs = [env.reset(seed=training_seed(seed, i, episodes))[0]
                    for i, env in enumerate(self.envs)]
        self.returns, self.lengths = [0.0] * n, [0] * n
        self.infos: list[dict[str, Any]] = [{}] * n
        self.actions: list[list[int]] = [[] for _ in range(n)]
        """The actions of each environment's episode under way (what `restore` re-flies)."""

    def step(self, epsilon: float) -> list[Episode]:
        """One action in every environment; returns the episodes that ended (their
        environments are reset to the next training map)."""
        actions = self.agent.act(self.obs, epsilon)
        ended = []
        for i, env in enumerate(self.envs):
            action = int(actions[i])
            next_obs, reward, terminated, truncated, info = env.step(action)
            self.agent.observe(i, self.obs[i], action, reward, next_obs, terminated, truncated)
            self.returns[i] += reward
            self.lengths[i] += 1
            self.actions[i].append(action)
            self.infos[i] = info
            if terminated or truncated:
                ended.append(self._end(i))
                self.label[i] += len(self.envs)
                next_obs = self.envs[i].reset(
                    seed=training_seed(self.seed, i, self.label[i]))[0]
            self.obs[i] = next_obs
        self.env_step += len(self.envs)
        return ended

    def updates(self) -> Iterator[Update]:
        """The updates due after the env steps taken so far, one at a time."""
        for _ in range(self.agent.due_updates(self.env_step)):
            started = time.perf_counter()
            stats = self.agent.update()
            yield Update(stats, 1e3 * (time.perf_counter() - started))

    def cut_episodes(self) -> list[Episode]:
        """Ends the episodes under way where they are (the run's steps are used up) and
        returns those that took at least one step."""
        return [self._end(i) for i in range(len(self.envs)) if self.lengths[i]]

    def _end(self, i: int) -> Episode:
        episode = Episode(self.episodes, i, self.returns[i], self.lengths[i], self.infos[i])
        self.episodes += 1
        self.returns[i], self.lengths[i], self.actions[i] = 0.0, 0, []
        return episode

    # -- resume mid-episode --------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        """What `restore` needs to continue where the loop is, in the middle of episodes."""
        out = {"loop/counters": np.array([self.env_step, self.episodes], np.int64),
               "loop/label": np.array(self.label, np.int64),
               "loop/returns": np.array(self.returns, np.float64)}
        for i, obs in enumerate(self.obs):
            out[f"loop/actions/{i}"] = np.array(self.actions[i], np.int64)
            out |= {f"loop/obs/{i}/{k}": v for k, v in obs.items()}
        return out

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Continues from `state`: each environment re-flies its episode under way from the
        episode's map seed with the saved actions (the environments are deterministic; the
        observation reached is checked against the saved one), rebuilding the agent's
        pending n-step transitions on the way (those completed are in the restored replay)."""
        self.env_step, self.episodes = (int(x) for x in state["loop/counters"])
        self.label = [int(x) for x in state["loop/label"]]
        self.returns = [float(x) for x in state["loop/returns"]]
        for i, env in enumerate(self.envs):
            obs = env.reset(seed=training_seed(self.seed, i, self.label[i]))[0]
            pending = self.agent.nsteps[i]
            pending.pending.clear()
            self.actions[i] = [int(a) for a in state[f"loop/actions/{i}"]]
            for action in self.actions[i]:
                next_obs, reward, terminated, truncated, self.infos[i] = env.step(action)
                pending.push(obs, action, reward, next_obs, terminated, truncated)
                obs = next_obs
            if not all(np.array_equal(obs[k], state[f"loop/obs/{i}/{k}"]) for k in obs):
                raise BerryError(f"environment {i} does not reach the saved observation when "
                                 "its episode is re-flown: the checkpoint is not of this code")
            self.obs[i], self.lengths[i] = obs, len(self.actions[i])
