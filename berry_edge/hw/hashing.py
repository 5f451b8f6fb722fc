"""Counter-based random numbers: a pure function of (key, index), identical on every machine.

Fault maps and random bit-error patterns are data, not a stream: the value for cell i of die k
of a chip must not depend on which other cells were asked for, in what order, or on the numpy
version. SplitMix64's finaliser over `key + index * golden` gives that (Steele et al., 2014);
it passes BigCrush as a sequence and costs a few integer operations per value.
"""

from __future__ import annotations

import numpy as np
from numba import njit

GOLDEN = 0x9E3779B97F4A7C15
_M1 = 0xBF58476D1CE4E5B9
_M2 = 0x94D049BB133111EB
_MASK = (1 << 64) - 1


def mix64(x: int) -> int:
    """SplitMix64 finaliser on a Python int (mod 2^64)."""
    x &= _MASK
    x = ((x ^ (x >> 30)) * _M1) & _MASK
    x = ((x ^ (x >> 27)) * _M2) & _MASK
    return x ^ (x >> 31)


def derive_key(*parts: int) -> int:
    """A 64-bit stream key from integers such as (chip seed, die, purpose)."""
    key = 0
    for part in parts:
        key = mix64(key * GOLDEN + (int(part) & _MASK) + 1)
    return key


def hash_indices(key: int, index: np.ndarray) -> np.ndarray:
    """uint64 hash of each index under `key` (vectorised numpy; wraps mod 2^64)."""
    x = np.uint64(key) + np.asarray(index, dtype=np.uint64) * np.uint64(GOLDEN)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(_M1)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(_M2)
    return x ^ (x >> np.uint64(31))


@njit(cache=True, inline="always")
def hash_index_nb(key: np.uint64, index: np.uint64) -> np.uint64:
    """Numba twin of `hash_indices` for one index (the caller passes uint64 values)."""
    x = key + index * np.uint64(GOLDEN)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(_M1)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(_M2)
    return x ^ (x >> np.uint64(31))


def to_unit(h: np.ndarray) -> np.ndarray:
    """uint64 hashes -> uniforms in [0, 1) with 53 bits of resolution."""
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def probability_threshold(p: float | np.ndarray) -> np.ndarray:
    """A probability -> the uint64 threshold T with P(hash < T) = p (to 2^-53).

    Thresholds are monotone in p, which is what makes fault maps nested across voltages and
    random-error patterns nested across rates.
    """
    scaled = np.clip(np.asarray(p, dtype=np.float64), 0.0, 1.0) * 2.0**64
    big = scaled >= 2.0**64
    out = np.where(big, 0.0, scaled).astype(np.uint64)
    return np.where(big, np.uint64(_MASK), out)
