"""PEDRA's perception-based probabilistic action space: 25 actions over the camera's view.

Action `a` in 0..24 picks yaw index `a // 5` and climb index `a % 5`; both index the offsets
{-36, -18, 0, +18, +36} degrees, i.e. a 5 x 5 grid of cells 18 degrees wide over the camera's
90 x 90 degree field of view (yaw relative to the current heading, positive = counter-clockwise
seen from above; climb relative to the horizontal, positive = up). "Probabilistic": uniform
noise of +-1/6 of a cell (+-3 degrees) is added to both angles. Each action then flies one
straight leg of LEG_LENGTH_M along the noisy direction.
"""

from __future__ import annotations

import numpy as np

N_YAW = 5
N_CLIMB = 5
N_ACTIONS = N_YAW * N_CLIMB
CELL_DEG = 18.0
OFFSETS_DEG = np.array([-36.0, -18.0, 0.0, 18.0, 36.0])
NOISE_CELLS = 1.0 / 6.0
LEG_LENGTH_M = 0.4
"""Length of one action's leg (docs/training-notes.md, World and task: about 36 legs a mission)."""


def nominal_angles(action: int) -> tuple[float, float]:
    """(yaw offset, climb angle) of an action in radians, without noise."""
    if not 0 <= action < N_ACTIONS:
        raise ValueError(f"action must be in 0..{N_ACTIONS - 1}, got {action}")
    return (float(np.radians(OFFSETS_DEG[action // N_CLIMB])),
            float(np.radians(OFFSETS_DEG[action % N_CLIMB])))


def noisy_angles(action: int, rng: np.random.Generator) -> tuple[float, float]:
    """(yaw offset, climb angle) in radians with the +-1/6-cell uniform noise on both."""
    yaw, climb = nominal_angles(action)
    half = np.radians(NOISE_CELLS * CELL_DEG)
    noise = rng.uniform(-half, half, size=2)
    return yaw + float(noise[0]), climb + float(noise[1])
