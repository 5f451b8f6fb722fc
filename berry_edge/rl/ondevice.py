"""On-device learning: one UAV keeps learning on its faulty accelerator while it flies.

One UAV carries die `die` of `chip` running at `vdd`. It warm-starts from the shipped offline
BERRY policy and keeps learning while it flies, on the faulty accelerator itself:

- every action is chosen by an inference whose weights are read through the die's persistent
  fault map (both networks live in the weight SRAM) and whose activations pass the faulty
  activation SRAM;
- every update is one TD pass on that same faulty hardware (Double DQN, n-step, Huber): the
  Q values, the Double-DQN argmax and the target values all use the weights as the faulty
  cells return them; gradients flow through those weights straight-through
  (`Accelerator.backward`) into the float master weights, which live with Adam's state in
  the protected nominal-voltage domain;
- after each step the new int8 codes are written back through the fault map, so stuck bits
  stay stuck. No random bit errors are added: the chip's own faults are the perturbation.

With the guard (`berry_edge.rl.guard`) the updates owed wait while a window of missions is
open and run when it closes. This module is the learner (`OnDeviceLearner`) and what its
schedule and energy are; the run around it (run directory, metrics, checkpoints, signals)
is `berry_edge.experiments.learning`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from berry_edge.accelerator import Accelerator
from berry_edge.nav.actions import LEG_LENGTH_M
from berry_edge.nav.world import World
from berry_edge.rl.agent import DQNAgent
from berry_edge.rl.config import LearnConfig
from berry_edge.rl.guard import PolicyGuard
from berry_edge.rl.loop import Episode, Lockstep, Update


def legs_to_goal(world: str) -> int:
    """The fewest legs of a mission that reaches its goal in `world`: from the nearest start
    the world draws to within its goal radius, LEG_LENGTH_M at most per leg."""
    w = World.load(world)
    return max(1, math.ceil((w.start_goal_m[0] - w.goal_radius_m) / LEG_LENGTH_M - 1e-9))


def first_window_steps(cfg: LearnConfig) -> int:
    """With the guard (`cfg.guard_window` > 0): the fewest learning steps after which its
    first window can close if every mission reaches its goal (no update runs before); 0
    without the guard."""
    return cfg.guard_window * legs_to_goal(cfg.world) if cfg.guard_window else 0


def update_energy_j(acc: Accelerator, batch: int, vdd_volts: float) -> tuple[float, float]:
    """Accelerator energy of one inference (batch 1) and of one update: three forward passes
    of the batch (Q on s', target on s', Q on s) plus the backward pass, counted as two more
    (the dX and dW GEMMs), from the closed-form systolic model."""
    inference = acc.cost(1).energy_j(vdd_volts)
    update = 5 * acc.cost(batch).energy_j(vdd_volts)
    return inference, update


def make_guard(cfg: LearnConfig) -> PolicyGuard | None:
    """The guard `cfg` asks for (None: `guard_window` 0, the unguarded learner)."""
    return (PolicyGuard(cfg.guard_window, cfg.guard_confidence, cfg.guard_rollback_confidence)
            if cfg.guard_window else None)


class OnDeviceLearner:
    """The learning UAV: `agent` on its die flying one environment, from `env_step` and
    `episodes` on (between episodes, where a resumed run starts), with `guard` gating its
    updates. A step is `fly`, then, if `window_closes`, `learn`."""

    def __init__(self, agent: DQNAgent, env: Any, seed: int, guard: PolicyGuard | None,
                 env_step: int = 0, episodes: int = 0) -> None:
        self.agent, self.guard = agent, guard
        self.loop = Lockstep(agent, [env], seed, env_step, episodes)

    @property
    def env_step(self) -> int:
        return self.loop.env_step

    @property
    def episodes(self) -> int:
        return self.loop.episodes

    def fly(self, epsilon: float) -> list[Episode]:
        """One leg, epsilon-greedy; returns the missions that ended (the guard counts their
        outcomes in its open window)."""
        ended = self.loop.step(epsilon)
        if self.guard is not None:
            for episode in ended:
                self.guard.record(episode.info["success"])
        return ended

    def window_closes(self) -> bool:
        """Whether the updates owed run now: always without the guard, with it when its
        window has its missions and updates are owed."""
        return self.guard is None or self.guard.due(self.agent.due_updates(self.env_step))

    def learn(self) -> Iterator[Update]:
        """The updates owed, one at a time (`window_closes` said they run now). With the
        guard, the window closes first (the incumbent adopted or rolled back to) and the
        next one opens after them."""
        if self.guard is not None:
            self.guard.close(self.agent.acc)
        yield from self.loop.updates()
        if self.guard is not None:
            self.guard.open(self.env_step, self.agent.updates)

    def cut_episodes(self) -> list[Episode]:
        """The missions under way, ended where they are (the run's steps are used up)."""
        return self.loop.cut_episodes()

    def weights_finite(self) -> bool:
        """Whether the Q master weights are all finite (a step can overflow before a loss
        shows it)."""
        return all(np.isfinite(w).all() for w in self.agent.acc.nets["q"].params().values())

    def state(self) -> dict[str, np.ndarray]:
        """What `restore` needs: the agent's arrays and, with the guard, its windows and
        its incumbent's weights."""
        arrays = self.agent.state()
        if self.guard is not None:
            guard_counters, guard_arrays = self.guard.state()
            arrays["guard"] = np.array(json.dumps(guard_counters))
            arrays |= guard_arrays
        return arrays

    def restore(self, state: dict[str, Any]) -> None:
        """The agent and the guard as `state` (`state()`) holds them."""
        self.agent.restore(state)
        if self.guard is not None:
            self.guard.restore(json.loads(str(state["guard"])), state)

    def finish(self) -> dict[str, Any] | None:
        """Ends learning: with the guard, the incumbent's weights go back on the device (the
        policy deployed) and its summary is returned; None without the guard."""
        if self.guard is None:
            return None
        self.guard.finish(self.agent.acc)
        return self.guard.summary()
