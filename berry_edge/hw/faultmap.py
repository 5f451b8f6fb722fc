"""Persistent fault maps: which cells of a die are faulty at a voltage, and their stuck values.

A fault map is a pure function of (chip, die, vdd). Every physical cell c of die k has a fixed
latent and a fixed stuck value, both counter-based hashes of (chip seed, k, c)
(`berry_edge.hw.hashing`), so nothing is stored and any region of a die can be generated on
its own, identically on every machine:

- random pattern: the latent is a uniform u_c; c is faulty at v iff u_c < f(v), the
  faulty-cell fraction of the chip's curve (`BerCurve.faulty_fraction`: twice the bit
  error rate, since a stuck cell reads wrong half the time on random data);
- column_aligned pattern: a Gaussian copula with correlation rho inside a column. Each column j
  has a latent z_j ~ N(0, 1) and cell c in it is faulty iff
  sqrt(rho) z_j + sqrt(1 - rho) Phi^-1(u_c) < Phi^-1(f(v)), i.e. iff u_c < p_j(v) with
  p_j(v) = Phi((Phi^-1(f(v)) - sqrt(rho) z_j) / sqrt(1 - rho)). Faults cluster in weak columns
  while the marginal faulty-cell fraction still follows the chip's curve.

Both thresholds grow monotonically as v falls, so lowering the voltage only adds faulty cells
(the maps are nested) and a faulty cell is stuck at the same value at every voltage.

`fault_map` runs the numba kernel; `fault_map_reference` is its plain-numpy twin (tests hold
them equal bit for bit).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from berry_edge.hw.chip import Chip
from berry_edge.hw.hashing import (
    derive_key,
    hash_index_nb,
    hash_indices,
    probability_threshold,
    to_unit,
)
from berry_edge.hw.normal import norm_cdf, probit

_CELL, _STUCK, _COLUMN = 1, 2, 3


def _keys(chip: Chip, die: int) -> tuple[int, int, int]:
    return tuple(derive_key(chip.seed, die, purpose) for purpose in (_CELL, _STUCK, _COLUMN))


def _column_ids(chip: Chip, cells: np.ndarray) -> np.ndarray:
    g = chip.geometry
    per_bank = np.uint64(g.rows * g.columns)
    return (cells // per_bank) * np.uint64(g.columns) + cells % np.uint64(g.columns)


def _thresholds(chip: Chip, die: int, vdd_rel: float, first_byte: int,
                nbytes: int) -> tuple[np.ndarray, int]:
    """uint64 faulty-cell thresholds, one per column id from `col_base` on (or just one)."""
    z = chip.curve.fault_z(vdd_rel)
    if chip.pattern == "random" or nbytes == 0:
        return probability_threshold(np.array([norm_cdf(z)])), 0
    rho = chip.column_correlation
    per_bank, columns = chip.geometry.rows * chip.geometry.columns, chip.geometry.columns
    first_bank, last_bank = 8 * first_byte // per_bank, (8 * (first_byte + nbytes) - 1) // per_bank
    col_base = first_bank * columns
    ids = np.arange(col_base, (last_bank + 1) * columns, dtype=np.uint64)
    # Centre the uniform in its 2^-53 bin so probit never sees 0.
    u_col = to_unit(hash_indices(_keys(chip, die)[2], ids)) + 2.0**-54
    z_col = probit(u_col)
    p_col = norm_cdf((z - math.sqrt(rho) * z_col) / math.sqrt(1.0 - rho))
    return probability_threshold(p_col), col_base


@njit(cache=True, inline="always")
def _fault_byte(key_cell, key_stuck, base, msb_first, thr, first_column, stuck_thr):
    """(mask, stuck) bits of the byte whose first cell is `base`; cell k's threshold is
    thr[first_column + its position] (first_column < 0: thr[0] for every cell)."""
    m = 0
    s = 0
    for k in range(8):
        pos = 7 - k if msb_first else k
        cell = base + np.uint64(pos)
        t = thr[0] if first_column < 0 else thr[first_column + pos]
        if hash_index_nb(key_cell, cell) < t:
            m |= 1 << k
            if hash_index_nb(key_stuck, cell) < stuck_thr:
                s |= 1 << k
    return m, s


@njit(cache=True, parallel=True, error_model="numpy")
def _fault_bytes_nb(key_cell, key_stuck, first_byte, nbytes, msb_first, thr, col_base,
                    per_bank, columns, per_column, stuck_thr):  # pragma: no cover - numba
    mask = np.zeros(nbytes, np.uint8)
    stuck = np.zeros(nbytes, np.uint8)
    if not per_column:
        for i in prange(nbytes):
            base = (np.uint64(first_byte) + np.uint64(i)) * np.uint64(8)
            mask[i], stuck[i] = _fault_byte(key_cell, key_stuck, base, msb_first, thr, -1,
                                            stuck_thr)
    elif per_bank % np.uint64(8) == 0 and columns % np.uint64(8) == 0:
        # banks and rows of whole bytes: a byte's 8 cells sit in 8 adjacent columns of one
        # bank, so one pair of 64-bit divisions per byte instead of per cell (unchecked:
        # numpy's error model; the geometry's sizes are >= 1)
        for i in prange(nbytes):
            base = (np.uint64(first_byte) + np.uint64(i)) * np.uint64(8)
            first_column = np.int64((base // per_bank) * columns + base % columns - col_base)
            mask[i], stuck[i] = _fault_byte(key_cell, key_stuck, base, msb_first, thr,
                                            first_column, stuck_thr)
    else:
        for i in prange(nbytes):
            m = 0
            s = 0
            base = (np.uint64(first_byte) + np.uint64(i)) * np.uint64(8)
            for k in range(8):
                pos = 7 - k if msb_first else k
                cell = base + np.uint64(pos)
                t = thr[np.int64((cell // per_bank) * columns + cell % columns - col_base)]
                if hash_index_nb(key_cell, cell) < t:
                    m |= 1 << k
                    if hash_index_nb(key_stuck, cell) < stuck_thr:
                        s |= 1 << k
            mask[i] = m
            stuck[i] = s
    return mask, stuck


def _apply_frozen(chip: Chip, die: int, vdd_rel: float, first_byte: int, nbytes: int,
                  mask: np.ndarray, stuck: np.ndarray) -> bool:
    """A die the chip's measured map lists uses that map instead of the model."""
    frozen = chip.frozen_map
    if frozen is None or die not in frozen.dies:
        return False
    lo, hi = 8 * first_byte, 8 * (first_byte + nbytes)
    sel = ((frozen.die == die) & (frozen.cell >= lo) & (frozen.cell < hi)
           & (vdd_rel <= frozen.critical_vdd_rel))
    local = (frozen.cell[sel] - np.uint64(lo)).astype(np.int64)
    pos = local % 8
    bit = (7 - pos) if chip.geometry.bit_order == "msb_first" else pos
    np.bitwise_or.at(mask, local // 8, (1 << bit).astype(np.uint8))
    stuck_bits = (frozen.stuck[sel].astype(np.int64) << bit).astype(np.uint8)
    np.bitwise_or.at(stuck, local // 8, stuck_bits)
    return True


def _check(die: int, first_byte: int, nbytes: int) -> None:
    if die < 0 or first_byte < 0 or nbytes < 0:
        raise ValueError(f"die, first byte and size must be >= 0: {die}, {first_byte}, {nbytes}")


def _kernel_bytes(chip: Chip, key_cell: int, key_stuck: int, thr: np.ndarray, col_base: int,
                  first_byte: int, nbytes: int) -> tuple[np.ndarray, np.ndarray]:
    g = chip.geometry
    return _fault_bytes_nb(
        np.uint64(key_cell), np.uint64(key_stuck), np.uint64(first_byte), nbytes,
        g.bit_order == "msb_first", thr, np.uint64(col_base), np.uint64(g.rows * g.columns),
        np.uint64(g.columns), chip.pattern == "column_aligned",
        probability_threshold(np.array([chip.p_stuck_at_1]))[0])


def _reference_bytes(chip: Chip, key_cell: int, key_stuck: int, thr: np.ndarray,
                     col_base: int, first_byte: int, nbytes: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The plain-numpy twin of `_fault_bytes_nb`, vectorised over all bits."""
    k = np.arange(8)
    pos = (7 - k) if chip.geometry.bit_order == "msb_first" else k
    cells = (np.uint64(first_byte) + np.arange(nbytes, dtype=np.uint64))[:, None] * np.uint64(8)
    cells = cells + pos.astype(np.uint64)[None, :]
    t = thr[(_column_ids(chip, cells) - np.uint64(col_base)).astype(np.int64)] \
        if chip.pattern == "column_aligned" else thr[0]
    faulty = hash_indices(key_cell, cells) < t
    ones = hash_indices(key_stuck, cells) < probability_threshold(np.array([chip.p_stuck_at_1]))[0]
    weights = (1 << k).astype(np.uint8)
    return ((faulty * weights).sum(axis=1).astype(np.uint8),
            ((faulty & ones) * weights).sum(axis=1).astype(np.uint8))


def _generate(bytes_fn, chip: Chip, die: int, vdd_rel: float, first_byte: int,
              nbytes: int) -> tuple[np.ndarray, np.ndarray]:
    _check(die, first_byte, nbytes)
    mask = np.zeros(nbytes, np.uint8)
    stuck = np.zeros(nbytes, np.uint8)
    if _apply_frozen(chip, die, vdd_rel, first_byte, nbytes, mask, stuck):
        return mask, stuck
    thr, col_base = _thresholds(chip, die, vdd_rel, first_byte, nbytes)
    key_cell, key_stuck, _ = _keys(chip, die)
    return bytes_fn(chip, key_cell, key_stuck, thr, col_base, first_byte, nbytes)


def fault_map(chip: Chip, die: int, vdd_rel: float, first_byte: int,
              nbytes: int) -> tuple[np.ndarray, np.ndarray]:
    """(mask, stuck) for bytes first_byte .. first_byte+nbytes-1 of die `die` at `vdd_rel`.

    mask has a 1 bit for every faulty cell; stuck holds the stuck value of each faulty cell
    (0 elsewhere). Both are uint8 arrays of `nbytes`.
    """
    return _generate(_kernel_bytes, chip, die, vdd_rel, first_byte, nbytes)


def fault_map_reference(chip: Chip, die: int, vdd_rel: float, first_byte: int,
                        nbytes: int) -> tuple[np.ndarray, np.ndarray]:
    """Plain-numpy twin of `fault_map` (for tests and small maps)."""
    return _generate(_reference_bytes, chip, die, vdd_rel, first_byte, nbytes)
