"""Stuck-aware write-verify: store, read back, and settle on the nearest code the cells hold.

A faulty cell is stuck: whatever is written, it returns its stuck value. So after a write the
device can read the word back, and every bit that differs from what it wrote is a stuck bit
at the value it read. It cannot know the stuck bits that happen to agree with the code it
wrote, and it needs no fault map: it learns only from its own read-backs. Knowing some stuck
bits of a byte, it stores the int8 code *nearest to the intended one* among the codes those
bits allow (`nearest_codes`): in two's complement a stuck-at-1 in bit 6 of +5 then costs -1
(0xFF) instead of +69, because small values of either sign differ only in their low bits.
Writing that code may meet further stuck bits, so it repeats until the read-back matches:
each round that mismatches learns at least one new stuck bit of the byte, so a byte settles
in at most 9 rounds (8 bits + the final matching read).

Only the bytes that mismatched are rewritten and read again; `WriteVerifyStats` counts the
extra reads and writes (the first write is the ordinary one), which the energy model charges.
Fault-free, the first read-back matches and the stored codes are the intended ones.

The read-backs also tell a learner which weights the cells cannot follow: `steer_masters`
moves those master weights toward the values the cells hold, so the next gradient step
starts from the weight the die computes with instead of from a master the cells cannot
store (which otherwise drifts on: the gradient of a weight the cells hold at the wrong value
keeps pushing it, and its drift can move the layer's scale). The cost: a weight whose next
code is not storable stays pinned at the nearest code that is, rather than drifting across
the gap to the storable codes beyond it.

`nearest_codes` is a numba kernel; `nearest_codes_reference` its plain-numpy twin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from berry_edge.errors import BerryError
from berry_edge.hw.quant import QTensor
from berry_edge.hw.sram import SRAM, as_bytes

MAX_ROUNDS = 9


@njit(cache=True, nogil=True)
def _nearest_nb(target, mask, value, out):  # pragma: no cover - numba
    for i in range(target.size):
        m = mask[i]
        if m == 0:
            out[i] = target[i]
            continue
        t = np.int64(target[i])
        best, best_score = np.int64(0), np.int64(1 << 40)
        for c in range(-128, 128):
            if (np.uint8(c & 0xFF) & m) != value[i]:
                continue
            score = abs(c - t) * 1024 + abs(c) * 2 + (1 if c > 0 else 0)
            if score < best_score:
                best, best_score = c, score
        out[i] = np.int8(best)


def nearest_codes(target: np.ndarray, known_mask: np.ndarray, known_values: np.ndarray
                  ) -> np.ndarray:
    """Per byte, the int8 code nearest to `target` whose bits under `known_mask` equal
    `known_values` (uint8). Ties go to the smaller magnitude, then to the negative code."""
    target = np.ascontiguousarray(target, np.int8).reshape(-1)
    mask = np.ascontiguousarray(known_mask, np.uint8).reshape(-1)
    value = np.ascontiguousarray(known_values, np.uint8).reshape(-1) & mask
    out = np.empty_like(target)
    _nearest_nb(target, mask, value, out)
    return out


_CANDIDATES = np.arange(-128, 128, dtype=np.int64)


def nearest_codes_reference(target: np.ndarray, known_mask: np.ndarray,
                            known_values: np.ndarray) -> np.ndarray:
    """Plain-numpy twin of `nearest_codes`: every one of the 256 codes scored at once."""
    t = np.asarray(target, np.int8).reshape(-1).astype(np.int64)
    m = np.asarray(known_mask, np.uint8).reshape(-1)
    v = np.asarray(known_values, np.uint8).reshape(-1) & m
    bits = (_CANDIDATES & 0xFF).astype(np.uint8)
    allowed = (bits[None, :] & m[:, None]) == v[:, None]
    score = (np.abs(_CANDIDATES[None, :] - t[:, None]) * 1024 + np.abs(_CANDIDATES) * 2
             + (_CANDIDATES > 0))
    best = np.argmin(np.where(allowed, score, np.int64(1) << 40), axis=1)
    return _CANDIDATES[best].astype(np.int8)


@dataclass
class WriteVerifyStats:
    """What write-verify cost and found, summed over calls."""

    extra_reads: int = 0
    """Bytes read back."""
    extra_writes: int = 0
    """Bytes rewritten after the first write."""
    stuck_bits_found: int = 0
    """Stuck bits learned from mismatching read-backs."""
    rounds: int = 0
    """Most write/read rounds any call needed."""

    def add(self, other: WriteVerifyStats) -> None:
        self.extra_reads += other.extra_reads
        self.extra_writes += other.extra_writes
        self.stuck_bits_found += other.stuck_bits_found
        self.rounds = max(self.rounds, other.rounds)


def write_verify(sram: SRAM, addr: int, codes: np.ndarray) -> tuple[np.ndarray, WriteVerifyStats]:
    """Writes int8 `codes` at `addr` with write-verify; returns the codes the cells now hold
    (as read back, int8) and the cost."""
    if sram.ecc:
        raise ValueError("write-verify reads raw cells: use it on an SRAM without ECC")
    target = as_bytes(codes).view(np.int8)
    n = target.size
    stats = WriteVerifyStats(extra_reads=n, rounds=1)
    written = target.view(np.uint8).copy()
    sram.write(addr, written)
    held = sram.read(addr, n)
    known_mask = np.zeros(n, np.uint8)
    known_value = np.zeros(n, np.uint8)
    while (mismatch := written ^ held).any() and stats.rounds < MAX_ROUNDS:
        stats.stuck_bits_found += int(np.unpackbits(mismatch).sum())
        known_mask |= mismatch
        known_value = (known_value & ~mismatch) | (held & mismatch)
        bad = np.flatnonzero(mismatch)
        written[bad] = nearest_codes(target[bad], known_mask[bad], known_value[bad]).view(
            np.uint8)
        sram.write(addr, written)  # only the `bad` bytes change
        held = sram.read(addr, n)
        stats.extra_writes += bad.size
        stats.extra_reads += bad.size
        stats.rounds += 1
    return held.view(np.int8), stats


def check_steering(rate: float, write_verify: bool) -> None:
    """A steering rate is in [0, 1], and steering needs write-verify's read-backs."""
    if not 0.0 <= rate <= 1.0:
        raise BerryError(f"steer_masters must be in [0, 1], got {rate}")
    if rate and not write_verify:
        raise BerryError("steer_masters needs --write-verify (its read-backs tell the device "
                         "which bits are stuck)")


def steer_masters(w: np.ndarray, intended: QTensor, held: np.ndarray, rate: float) -> int:
    """Moves the master weights `w` (float, in place) of the bytes whose held code differs
    from the intended one `rate` of the way to the value the cells hold (held code x scale;
    1: onto it). Returns how many weights moved."""
    flat = w.reshape(-1)
    miss = np.flatnonzero(held.reshape(-1) != intended.codes.reshape(-1))
    if miss.size:
        target = held.reshape(-1)[miss].astype(np.float32) * np.float32(intended.scale)
        flat[miss] = target if rate == 1.0 else flat[miss] + np.float32(rate) * (
            target - flat[miss])
    return int(miss.size)
