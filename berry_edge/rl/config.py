"""Every hyperparameter of a training run, in one typed config written into the run directory.

Defaults follow the feasibility study's measured recipe (shared design notes, reproduced in
the README): Double DQN with 3-step returns on the medium world, C3F2, batch 32, one update
per 4 env steps over 8 lock-step environments.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from berry_edge.errors import BerryError


@dataclass
class TrainConfig:
    mode: str = "classical"
    """'classical' (plain DQN) or 'berry' (Algorithm 1: clean + perturbed pass, averaged)."""
    ber: float = 0.005
    """BErr_p of the perturbed pass in berry mode: each weight bit flips w.p. `ber`."""
    perturb_activations: bool = False
    """Berry mode: also flip activation bits at rate `ber` in the perturbed pass."""
    policy: str = "c3f2"
    """Architecture name (c3f2, c5f4) of a fresh network, ignored with `init_from`."""
    init_from: str | None = None
    """Warm start: a policy name or checkpoint path whose master weights start the run."""
    world: str = "medium"
    """World name or YAML path (sim/worlds)."""
    uav: str = "crazyflie"
    """Airframe name or YAML path (sim/uavs)."""
    steps: int = 100_000
    """Total environment steps, summed over the lock-step environments."""
    seed: int = 0
    """Seeds the network init, the exploration, the replay sampling and the training maps."""
    num_envs: int = 8
    """Lock-step environments (batched action selection)."""
    gamma: float = 0.98
    """Discount factor."""
    n_step: int = 3
    """n-step returns: transitions carry the discounted sum of n rewards."""
    lr: float = 2.5e-4
    """Adam learning rate."""
    adam_eps: float = 1e-4
    """Adam epsilon."""
    batch_size: int = 32
    """Minibatch size of one update."""
    buffer_size: int = 100_000
    """Replay capacity in transitions (depth images are stored as uint8)."""
    learning_starts: int = 5_000
    """Env steps of pure exploration before the first update."""
    train_frequency: int = 4
    """One update every this many env steps."""
    target_update: int = 1_000
    """Hard copy of the Q network into the target network every this many updates."""
    max_grad_norm: float = 10.0
    """Global gradient-norm clip."""
    huber_delta: float = 1.0
    """Huber loss threshold (TD errors beyond it are penalised linearly)."""
    epsilon_start: float = 1.0
    """Initial exploration rate (epsilon-greedy)."""
    epsilon_end: float = 0.05
    """Final exploration rate."""
    exploration_fraction: float = 0.4
    """Fraction of `steps` over which epsilon falls linearly from start to end."""
    weight_clip_std: float | None = None
    """Per-layer clip of the master weights to +-k x the layer's std after every step
    (None: off; `berry-edge train` turns it on at 3 in berry mode). The feasibility study
    found it does most of the work against bit errors."""
    eval_every: int = 2_500
    """Updates between held-out evaluations (the best one is kept as best.npz)."""
    eval_episodes: int = 100
    """Episodes of each held-out evaluation (selection maps, never used for training)."""
    checkpoint_every: int = 2_500
    """Updates between checkpoints of the run (last.npz)."""

    def validate(self) -> TrainConfig:
        if self.mode not in ("classical", "berry"):
            raise BerryError(f"mode must be classical or berry, got '{self.mode}'")
        if not 0.0 <= self.ber <= 1.0:
            raise BerryError(f"--ber must be in [0, 1], got {self.ber}")
        for name in ("steps", "num_envs", "n_step", "batch_size", "buffer_size",
                     "train_frequency", "target_update", "eval_every", "eval_episodes",
                     "checkpoint_every"):
            if getattr(self, name) < 1:
                raise BerryError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.learning_starts < self.batch_size:
            raise BerryError("learning_starts must be at least the batch size")
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise BerryError(f"unknown training config key '{unknown[0]}'")
        return cls(**data).validate()
