"""Flying seeded missions in lock-step with batched greedy inference on the accelerator.

Mission seeds partition the seed space (`berry_edge.constants`: training seeds below
SELECTION_SEED_BASE, selection maps from it, report maps from REPORT_SEED_BASE), so a map
used for training is never used to pick a checkpoint or to report a result.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from berry_edge.constants import SELECTION_SEED_BASE
from berry_edge.errors import BerryError
from berry_edge.hw.hashing import derive_key
from berry_edge.nav.env import UavNavEnv
from berry_edge.nn.network import Network
from berry_edge.nn.summary import load_policy

Obs = dict[str, np.ndarray]
QFunction = Callable[[Obs], np.ndarray]


def training_seed(run_seed: int, env_index: int, episode: int) -> int:
    """The map seed of one training episode (always below SELECTION_SEED_BASE)."""
    return derive_key(run_seed, env_index, episode, 0x7EA1) % SELECTION_SEED_BASE


def check_policy_fits(policy: str, world: str, uav: str) -> Network:
    """Loads `policy` and checks that it reads the observations `world` gives (loading the
    world and the airframe on the way): one clear line if not."""
    net = load_policy(policy)
    space = UavNavEnv(world, uav).observation_space
    given = {key: list(box.shape) for key, box in space.items()}
    if net.arch["obs"] != given:
        raise BerryError(f"policy {policy} expects observations {net.arch['obs']}, "
                         f"world {world} gives {given}")
    return net


def stack(observations: Sequence[Obs]) -> Obs:
    """A list of single observations -> one batched observation."""
    return {k: np.stack([o[k] for o in observations]) for k in observations[0]}


def fly_missions(q_function: QFunction, make_env: Callable[[], Any], seeds: Sequence[int],
                 parallel: int = 32) -> list[dict[str, Any]]:
    """Flies one greedy episode per seed, `parallel` at a time with batched inference.

    Returns the final `info` of each episode (plus `seed`, `steps` and `return`), in the order
    of `seeds`. The result depends only on the seeds and the Q function, not on `parallel`.
    """
    results: list[dict[str, Any] | None] = [None] * len(seeds)
    envs = [make_env() for _ in range(min(parallel, len(seeds)))]
    queue = iter(range(len(seeds)))
    slots: list[dict[str, Any]] = []
    for env in envs:
        i = next(queue, None)
        if i is None:
            break
        obs, _ = env.reset(seed=int(seeds[i]))
        slots.append({"env": env, "index": i, "obs": obs, "return": 0.0, "steps": 0})
    while slots:
        actions = np.argmax(q_function(stack([s["obs"] for s in slots])), axis=1)
        still = []
        for slot, action in zip(slots, actions, strict=True):
            obs, reward, terminated, truncated, info = slot["env"].step(int(action))
            slot["return"] += reward
            slot["steps"] += 1
            slot["obs"] = obs
            if terminated or truncated:
                results[slot["index"]] = {**info, "seed": int(seeds[slot["index"]]),
                                          "steps": slot["steps"], "return": slot["return"]}
                i = next(queue, None)
                if i is None:
                    continue
                slot.update(index=i, obs=slot["env"].reset(seed=int(seeds[i]))[0],
                            steps=0, **{"return": 0.0})
            still.append(slot)
        slots = still
    return results  # type: ignore[return-value]
