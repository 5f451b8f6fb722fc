"""How much of the paper a `reproduce` run flies: the paper's budget or a smoke budget."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

from berry_edge.accelerator.spec import FAULT_FREE, DeviceSpec
from berry_edge.errors import BerryError

PAPER_MAPS = 500
"""The paper's fault maps per case (reference/platforms.csv, fault_maps_per_case)."""
PAPER_LEARN_STEPS = (4000, 6000)
"""The on-device table's learning steps."""


@dataclass(frozen=True)
class Budget:
    """Maps and missions per evaluated case, and the on-device runs (dies, steps, missions).

    The smoke budget (`quick`) flies a few maps and learns for a tenth of the paper's steps;
    every output of such a run says so (`label`)."""

    maps: int = PAPER_MAPS
    episodes: int = 2
    dies: int = 10
    learn_steps: tuple[int, ...] = PAPER_LEARN_STEPS
    """Steps actually learned for each of the paper's PAPER_LEARN_STEPS rows."""
    learn_episodes: int = 100
    """Missions flown per row and die after learning (LearnConfig.eval_episodes)."""
    learning_starts: int = 1000
    quick: bool = False
    device: DeviceSpec = FAULT_FREE
    """The device options every case and learning run starts from (`DEVICE_FIELDS`; the
    tables set the chip, the vdd and the die)."""
    DEVICE_FIELDS: ClassVar[tuple[str, ...]] = ("unsigned_activations",)

    @classmethod
    def smoke(cls, **changes: object) -> Budget:
        """The --quick budget: 4 maps x 2 missions, 2 dies, a tenth of the learning steps."""
        return replace(cls(maps=4, episodes=2, dies=2, learn_steps=(400, 600),
                           learn_episodes=10, learning_starts=100, quick=True), **changes)

    def validate(self) -> Budget:
        for name in ("maps", "episodes", "dies", "learn_episodes"):
            if getattr(self, name) < 1:
                raise BerryError(f"--{name.replace('_', '-')} must be >= 1, "
                                 f"got {getattr(self, name)}")
        if len(self.learn_steps) != len(PAPER_LEARN_STEPS) or min(self.learn_steps) < 1:
            raise BerryError(f"learn steps must be {len(PAPER_LEARN_STEPS)} positive counts")
        return self

    @property
    def label(self) -> str:
        """One line that every output carries."""
        steps = "/".join(map(str, self.learn_steps))
        text = (f"{self.maps} maps x {self.episodes} missions per case; on-device: "
                f"{self.dies} dies, {steps} learning steps, {self.learn_episodes} missions "
                "per row and die")
        if self.device.unsigned_activations:
            text += "; unsigned activation decoding"
        if self.quick:
            return f"SMOKE RUN (--quick, not the paper's budget): {text}"
        return text
