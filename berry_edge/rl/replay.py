"""Uniform experience replay with n-step returns, depth images stored as uint8.

A C3F2 observation is a 48 x 48 depth image plus a 4-vector; at float32 100 k transitions
(observation and next observation) would take 1.8 GB, as uint8 depth they take 0.5 GB. The
image is quantized to 1/255 of the camera range, finer than anything the int8 network sees.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from berry_edge.errors import BerryError
from berry_edge.nav.env import decode_depth, encode_depth

Obs = dict[str, np.ndarray]


class ReplayBuffer:
    """A ring buffer of (obs, action, n-step return, next obs, discount) transitions.

    `discount` is gamma^k for a transition that bootstraps after k steps and 0 for one that
    ended in a terminal state, so the TD target is R + discount * Q_target(next).
    """

    ARRAYS = ("depth", "next_depth", "goal", "next_goal", "action", "ret", "discount")
    """The arrays that hold the transitions (what a checkpoint saves)."""

    def __init__(self, capacity: int, depth_shape: tuple[int, ...], goal_size: int):
        self.capacity, self.size, self.next_index = capacity, 0, 0
        try:
            self._allocate(capacity, depth_shape, goal_size)
        except MemoryError:
            raise BerryError(f"buffer_size {capacity:,}: the replay buffer does not fit in "
                             "memory (give a smaller buffer_size)") from None

    def _allocate(self, capacity: int, depth_shape: tuple[int, ...], goal_size: int) -> None:
        self.depth = np.zeros((capacity, *depth_shape), np.uint8)
        self.next_depth = np.zeros((capacity, *depth_shape), np.uint8)
        self.goal = np.zeros((capacity, goal_size), np.float32)
        self.next_goal = np.zeros((capacity, goal_size), np.float32)
        self.action = np.zeros(capacity, np.int64)
        self.ret = np.zeros(capacity, np.float32)
        self.discount = np.zeros(capacity, np.float32)

    def add(self, obs: Obs, action: int, ret: float, next_obs: Obs, discount: float) -> None:
        i = self.next_index
        self.depth[i] = encode_depth(obs["depth"])
        self.goal[i] = obs["goal"]
        self.next_depth[i] = encode_depth(next_obs["depth"])
        self.next_goal[i] = next_obs["goal"]
        self.action[i], self.ret[i], self.discount[i] = action, ret, discount
        self.next_index = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        idx = rng.integers(0, self.size, batch)
        return {
            "obs": {"depth": decode_depth(self.depth[idx]), "goal": self.goal[idx]},
            "next_obs": {"depth": decode_depth(self.next_depth[idx]),
                         "goal": self.next_goal[idx]},
            "action": self.action[idx], "ret": self.ret[idx], "discount": self.discount[idx],
        }


class NStep:
    """Turns one environment's 1-step transitions into n-step ones.

    `push` returns the transitions that became complete: one per step once n are pending,
    and all pending ones when the episode ends (terminated: no bootstrap; truncated: they
    bootstrap from the final observation, since a timeout is not a terminal state).
    """

    def __init__(self, n: int, gamma: float):
        self.n, self.gamma = n, gamma
        self.pending: deque[tuple[Obs, int, float]] = deque()

    def push(self, obs: Obs, action: int, reward: float, next_obs: Obs, terminated: bool,
             truncated: bool) -> list[tuple[Obs, int, float, Obs, float]]:
        self.pending.append((obs, action, reward))
        out = []
        if terminated or truncated:
            while self.pending:
                out.append(self._emit(next_obs, terminated))
        elif len(self.pending) == self.n:
            out.append(self._emit(next_obs, False))
        return out

    def _emit(self, next_obs: Obs, terminated: bool) -> tuple[Obs, int, float, Obs, float]:
        ret = 0.0
        for k, (_, _, r) in enumerate(self.pending):
            ret += self.gamma ** k * r
        discount = 0.0 if terminated else self.gamma ** len(self.pending)
        obs, action, _ = self.pending.popleft()
        return obs, action, ret, next_obs, discount
