"""Every hyperparameter of a run, in typed configs written resolved into the run directory.

`DQNConfig` holds what offline training and on-device learning share; `TrainConfig`
(`berry-edge train`) and `LearnConfig` (`berry-edge learn`) add their own, among them the
device the run takes place on (`device`, a `DeviceSpec`). Defaults follow the feasibility
study's measured recipe (docs/training-notes.md): Double DQN with 3-step returns, batch 32,
one update per 4 env steps.

A config is recorded flat (`to_dict`, the run's config.json): the device's fields a run
takes (`DEVICE_FIELDS`) stand under their own names, in the places they had before the
device had its own type (`DEVICE_PLACES`), so every config.json written since reads back
(`from_dict`) and a new one is laid out as an old one was.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

from berry_edge.accelerator.spec import DEVICE_FIELDS, FAULT_FREE, DeviceSpec
from berry_edge.errors import BerryError
from berry_edge.runio import RunKind, write_text_atomic


@dataclass
class DQNConfig:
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
    """Env steps of acting before the first update."""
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
    """Fraction of the run's steps over which epsilon falls linearly from start to end."""
    weight_clip_std: float | None = None
    """Per-layer clip of the master weights to +-k x the layer's std after every step
    (None: off). The feasibility study found it does most of the work against bit errors."""

    _positive = ("n_step", "batch_size", "buffer_size", "train_frequency", "target_update")
    DEVICE_FIELDS: ClassVar[tuple[str, ...]] = ()
    """The fields of the run's `device` it takes and records (none: a config without one)."""
    DEVICE_PLACES: ClassVar[dict[str, tuple[str, ...]]] = {}
    """Where the record puts the `DEVICE_FIELDS`: each group right after the own field
    named, "device" meaning `device`'s place (empty: all of them there)."""

    def validate(self) -> Self:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in self._positive and value < 1:
                raise BerryError(f"{f.name} must be >= 1, got {value}")
        if self.learning_starts < self.batch_size:
            raise BerryError("learning_starts must be at least the batch size")
        for name in ("epsilon_start", "epsilon_end", "exploration_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise BerryError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        device = getattr(self, "device", None)
        others = [name for name in (device.changed() if device else ())
                  if name not in self.DEVICE_FIELDS]
        if others:  # config.json would not record it, so a resumed run would lose it
            raise BerryError(f"{DEVICE_FIELDS[others[0]].metadata['flag']} is not an option "
                             f"of this run (it takes {', '.join(self.DEVICE_FIELDS)})")
        return self

    def epsilon_at(self, env_step: int, total_steps: int) -> float:
        span = max(1.0, self.exploration_fraction * total_steps)
        frac = min(1.0, env_step / span)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)

    @classmethod
    def flat_fields(cls) -> list[dataclasses.Field]:
        """The fields as the config is recorded: its own but `device`, with the
        `DEVICE_FIELDS` of its device in their `DEVICE_PLACES`."""
        places = cls.DEVICE_PLACES or {"device": cls.DEVICE_FIELDS}
        out = []
        for f in dataclasses.fields(cls):
            out += [f] if f.name != "device" else []
            out += [DEVICE_FIELDS[n] for n in places.get(f.name, ())]
        return out

    def to_dict(self) -> dict[str, Any]:
        """The config as config.json records it: flat, in `flat_fields` order."""
        return {f.name: getattr(self.device if f.name in self.DEVICE_FIELDS else self, f.name)
                for f in self.flat_fields()}

    def save(self, path: Path) -> None:
        write_text_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        """A config from its record (`to_dict`), validated; a field it lacks keeps its
        default (the device's too)."""
        unknown = sorted(set(data) - {f.name for f in cls.flat_fields()})
        if unknown:
            raise BerryError(f"unknown config key '{unknown[0]}'")
        own = {k: v for k, v in data.items() if k not in cls.DEVICE_FIELDS}
        if cls.DEVICE_FIELDS:
            default = next(f.default for f in dataclasses.fields(cls) if f.name == "device")
            own["device"] = dataclasses.replace(
                default, **{k: data[k] for k in cls.DEVICE_FIELDS if k in data})
        return cls(**own).validate()


@dataclass
class TrainConfig(DQNConfig):
    """`berry-edge train`: offline, on error-free hardware."""

    mode: str = "classical"
    """'classical' (plain DQN) or 'berry' (Algorithm 1: clean + perturbed pass, averaged)."""
    quantization_aware: bool = False
    """Act and take the clean pass through the int8 accelerator, with straight-through
    gradients (the classical policy shipped before 2026-12-22). False: the paper's way, a
    float DQN (`rl.float_pass`) deployed by post-training per-layer 8-bit quantization with
    rounding; in berry mode only the perturbed pass is quantized (Algorithm 1, line 15)."""
    ber: float = 0.005
    """BErr_p of the perturbed pass in berry mode: each weight bit flips w.p. `ber`."""
    perturb_activations: bool = True
    """Berry mode: also flip activation bits at rate `ber` in the perturbed pass (the paper
    injects errors into "both weights and activations")."""
    shared_activation_errors: bool = True
    """Berry mode: the perturbed pass's activation flips are one mask per layer shared by
    the batch, drawn afresh per update, as the persistent activation buffer a policy is
    deployed on faults every sample alike; False: fresh flips per sample (the variant the
    policies shipped before 2026-12-22 were trained with)."""
    selection: str = "auto"
    """How the held-out evaluations pick best.npz: 'error_free' (success on the selection
    maps), 'robust' (the mean of that and of the success on the same maps with persistent
    random bit-error maps at `ber`), or 'auto': robust in berry mode, error-free in
    classical mode. The paper states no rule; robust selection is this project's, so that a
    BERRY policy is picked for what BERRY trains for. A berry run also keeps the
    error-free pick as best-error-free.npz."""
    device: DeviceSpec = FAULT_FREE
    """The error-free device the run trains on. Its one option is the decoding: train with
    the unsigned decoding of activations that are >= 0 by design (bit 7 ignored; a no-op
    without activation errors)."""
    berry_warmup_updates: int = 0
    """Berry mode: classical updates (no perturbed pass, no weight clipping) before BERRY
    starts, in the same run, keeping the replay buffer and Adam's state. 0 (the default) is
    Algorithm 1 as written: errors from the first update. The policies shipped before
    2026-12-22 used 7,500 (the feasibility study had found BERRY from scratch learned
    worse)."""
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
    eval_every: int = 2_500
    """Updates between held-out evaluations (the best one is kept as best.npz)."""
    eval_episodes: int = 100
    """Episodes of each held-out evaluation (selection maps, never used for training)."""
    checkpoint_every: int = 2_500
    """Updates between checkpoints of the run (last.npz)."""

    _positive = (*DQNConfig._positive, "steps", "num_envs", "eval_every", "eval_episodes",
                 "checkpoint_every")
    DEVICE_FIELDS = ("unsigned_activations",)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        """A recorded config (config.json, a policy's metadata). One recorded before
        2026-12-22 lacks the fields added then, and ran as their `LEGACY_TRAIN_FIELDS`
        values (not today's defaults), which it gets."""
        if data and "quantization_aware" not in data:
            data = {**LEGACY_TRAIN_FIELDS, **data}
        return super().from_dict(data)

    @property
    def robust_selection(self) -> bool:
        """Whether best.npz is picked by the robust score (see `selection`)."""
        return self.selection == "robust" or (self.selection == "auto"
                                              and self.mode == "berry" and self.ber > 0)

    def validate(self) -> Self:
        if self.mode not in ("classical", "berry"):
            raise BerryError(f"mode must be classical or berry, got '{self.mode}'")
        if not 0.0 <= self.ber <= 1.0:
            raise BerryError(f"--ber must be in [0, 1], got {self.ber}")
        if self.seed < 0:
            raise BerryError(f"--seed must be >= 0, got {self.seed}")
        if self.berry_warmup_updates < 0:
            raise BerryError(f"berry_warmup_updates must be >= 0, got {self.berry_warmup_updates}")
        if self.selection not in ("auto", "error_free", "robust"):
            raise BerryError(f"selection must be auto, error_free or robust, got "
                             f"'{self.selection}'")
        if self.selection == "robust" and (self.mode != "berry" or not self.ber):
            raise BerryError("selection 'robust' needs --mode berry and a --ber > 0 (the "
                             "rate of the selection's bit-error maps)")
        if self.device.unsigned_activations and not (self.mode == "berry"
                                                      and self.perturb_activations):
            raise BerryError("--unsigned-activations changes training only with --mode berry "
                             "--perturb-activations (no activation bit is wrong otherwise)")
        return super().validate()


LEGACY_TRAIN_FIELDS = {"quantization_aware": True, "shared_activation_errors": False,
                       "selection": "error_free"}
"""How a training recorded before 2026-12-22 ran, in the fields added then."""


LEARN_DEVICE = DeviceSpec(chip="chip2", vdd_rel=0.70)
"""The main job's device: die 0 of chip 2 at 0.70 V_min."""


@dataclass
class LearnConfig(DQNConfig):
    """`berry-edge learn`: one UAV learning on its device, die `die` of `chip` at `vdd_rel`.

    The DQN defaults are a fine-tuning recipe (the warm start already flies): small constant
    exploration, a lower learning rate, a short replay warm-up.
    """

    device: DeviceSpec = LEARN_DEVICE
    """The die the UAV carries, at its supply in multiples of V_min, with the decoding and
    the protection it learns with; every row of the final table has its decoding, the rows
    at vdd its protection too. The activation SRAM faults too by default, as in the paper.
    Steering (`steer_masters`) acts on the learner's write-backs only."""
    init_from: str = "c3f2-berry"
    """Warm start: the shipped offline BERRY policy (or any policy name / checkpoint)."""
    baseline: str = "c3f2-classical"
    """The table's baseline row: this policy at the nominal supply."""
    world: str = "medium"
    """World name or YAML path."""
    uav: str = "crazyflie"
    """Airframe name or YAML path."""
    steps: int = 6_000
    """On-device learning steps (legs flown while learning)."""
    seed: int = 0
    """Seeds exploration, replay sampling and the learning missions."""
    eval_episodes: int = 100
    """Missions flown by each policy in the final table (the same for every row)."""
    checkpoint_every_episodes: int = 10
    """Episodes between checkpoints (a checkpoint is always taken between episodes)."""
    dies: int = 1
    """Dies learning side by side (die, die + 1, ...), each its own UAV and run; the table
    is their mean with the spread (`berry_edge.experiments.ondevice_dies`)."""
    guard_window: int = 25
    """Missions per window of the self-judging learner (`berry_edge.rl.guard`): weights
    frozen per window, the best kept by a one-sided test on the UAV's own missions, rollback
    when significantly worse; 0: off (learn and deploy the last weights, the paper's
    learner). On by default because an unguarded learner can leave a die worse than the
    offline policy it started from (docs/results.md, over many dies)."""
    guard_confidence: float = 0.9
    """One-sided confidence at which the guard adopts a window's weights as better."""
    guard_rollback_confidence: float = 0.99
    """One-sided confidence at which the guard rolls back from a window's weights as worse
    (stronger than adopting: learning often dips before it recovers, and 25 missions
    resolve only about +-19 points)."""
    lr: float = 1e-4
    buffer_size: int = 20_000
    learning_starts: int = 1_000
    target_update: int = 250
    epsilon_start: float = 0.05
    epsilon_end: float = 0.05
    weight_clip_std: float | None = 3.0

    _positive = (*DQNConfig._positive, "steps", "eval_episodes", "checkpoint_every_episodes")
    DEVICE_PLACES: ClassVar[dict[str, tuple[str, ...]]] = {
        "device": ("chip", "vdd_rel", "die"),
        "checkpoint_every_episodes": ("activation_faults", "unsigned_activations"),
        "guard_rollback_confidence": ("write_verify", "steer_masters", "remap_activations")}
    DEVICE_FIELDS = tuple(name for group in DEVICE_PLACES.values() for name in group)

    def on_die(self, die: int) -> LearnConfig:
        """The single-die run of die `die` (one of a job over many dies)."""
        return dataclasses.replace(self, device=self.device.on_die(die), dies=1)

    def validate(self) -> Self:
        if self.device.chip is None or self.device.vdd_rel is None:
            raise BerryError("on-device learning needs a --chip and a --vdd")
        if self.seed < 0:
            raise BerryError(f"--seed must be >= 0, got {self.seed}")
        if self.dies < 1:
            raise BerryError(f"--dies must be >= 1, got {self.dies}")
        if self.guard_window < 0:
            raise BerryError(f"guard_window must be >= 0, got {self.guard_window}")
        for name in ("guard_confidence", "guard_rollback_confidence"):
            if not 0.5 <= getattr(self, name) < 1.0:
                raise BerryError(f"{name} must be in [0.5, 1), got {getattr(self, name)}")
        return super().validate()


COMMANDS = {"train": TrainConfig, "learn": LearnConfig}
"""The command whose run directories each config is the config.json of."""


def command_of(config: dict[str, Any]) -> str | None:
    """The one command whose config has every key of `config` (a run directory's
    config.json), or None if none or both do (as for `{}`)."""
    fits = [name for name, kind in COMMANDS.items()
            if set(config) <= {f.name for f in kind.flat_fields()}]
    return fits[0] if len(fits) == 1 else None


TRAIN_RUN = RunKind("train", "training", TrainConfig, command_of)
"""A `berry-edge train` run directory (`berry_edge.runio.RunDir`)."""
LEARN_RUN = RunKind("learn", "learning", LearnConfig, command_of)
"""A `berry-edge learn` run directory, of one die or of a job over many dies."""
