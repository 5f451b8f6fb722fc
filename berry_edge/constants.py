"""Constants that modules of different layers share, in the one module all of them may import.

A base module (docs/architecture.md §1): it imports nothing from berry_edge, so `hw`, `nav`,
`rl`, `experiments`, the CLI and the scripts outside the package read the same value, and
none has to keep a copy equal to another's.

**Mission seeds** partition the seed space, so a map used for training is never used to pick
a checkpoint or to report a result:

- training episodes: seeds in [0, SELECTION_SEED_BASE), hashed from (run seed, env, episode)
  (`berry_edge.rl.rollout.training_seed`);
- selection maps: SELECTION_SEED_BASE + i (held-out evaluations during training, to keep the
  best checkpoint);
- report maps: REPORT_SEED_BASE + i (`berry-edge evaluate`, the numbers we publish, and the
  scripted planner's reference missions the flight chain is calibrated on).
"""

from __future__ import annotations

SELECTION_SEED_BASE = 1_000_000_000
"""The first seed of the selection maps; training seeds lie below it."""
REPORT_SEED_BASE = 2_000_000_000
"""The first seed of the report maps."""

REFERENCE_CHIP = "chip1"
"""The chip whose profile stands for "the chip" where none is given: random BER p maps to a
voltage through its V-BER curve (as the paper's voltage-based tables use chip 1's), and
commands without --chip hold --vdd to its range."""

ROBUST_FRACTION = 0.85
"""Robust: a success rate at least this fraction of the policy's own error-free rate (the
paper's robust BER; the sweep tables' robust BER and voltage; `tune-vdd`'s default target)."""
