"""A bit-level SRAM on a (possibly) faulty die, at a supply voltage that can change.

The fault semantics (ARCHITECTURE §3), cell by cell:

- a cell faulty at the current vdd reads as its stuck value, and a write to it is lost;
- lowering vdd makes the newly faulty cells take their stuck values at once;
- raising vdd makes cells healthy again but restores nothing: they keep the stuck value
  until they are rewritten.

The array keeps what each cell physically holds, so the semantics reduce to two rules: every
write stores (data & ~mask) | (stuck & mask), and every change of vdd that adds faulty cells
forces their stuck values into the array. A read is then a plain copy. `mask` and `stuck`
come from `berry_edge.hw.faultmap` for the bytes origin .. origin+size-1 of the die.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from berry_edge.hw.chip import Chip
from berry_edge.hw.faultmap import fault_map


@njit(cache=True, parallel=True)
def apply_stuck_nb(dst, src, mask, stuck):  # pragma: no cover - numba
    """dst[i] = (src[i] & ~mask[i]) | (stuck[i] & mask[i]), in place (all uint8, same size)."""
    for i in prange(dst.size):
        m = mask[i]
        dst[i] = (src[i] & ~m) | (stuck[i] & m)


def apply_stuck_reference(src: np.ndarray, mask: np.ndarray, stuck: np.ndarray) -> np.ndarray:
    """Plain-numpy twin of `apply_stuck_nb`."""
    return (src & ~mask) | (stuck & mask)


def as_bytes(data: np.ndarray | bytes | bytearray) -> np.ndarray:
    """uint8 / int8 arrays (any shape, C order) or bytes -> a flat uint8 view."""
    if isinstance(data, bytes | bytearray | memoryview):
        return np.frombuffer(bytes(data), dtype=np.uint8)
    arr = np.asarray(data)
    if arr.dtype not in (np.uint8, np.int8):
        raise TypeError(f"SRAM stores bytes: give uint8, int8 or bytes, not {arr.dtype}")
    return np.ascontiguousarray(arr).reshape(-1).view(np.uint8)


class SRAM:
    """`size` bytes of SRAM on die `die` of `chip` at `vdd` (multiples of V_min).

    `chip=None` gives a fault-free SRAM. `origin` is the byte address of this SRAM's first
    byte in the die's physical cell array, so two SRAMs of one die at different origins see
    different cells, and two at the same origin see the same ones. The array starts as all
    zeros (with faulty cells at their stuck values).
    """

    def __init__(self, size: int, chip: Chip | None = None, vdd: float | None = None,
                 die: int = 0, origin: int = 0):
        if size < 0 or die < 0 or origin < 0:
            raise ValueError(f"size, die and origin must be >= 0, got {size}, {die}, {origin}")
        self.size, self.chip, self.die, self.origin = int(size), chip, int(die), int(origin)
        self._data = np.zeros(self.size, np.uint8)
        self._mask = np.zeros(self.size, np.uint8)
        self._stuck = np.zeros(self.size, np.uint8)
        self._vdd: float | None = None
        if chip is not None:
            self.vdd = chip.nominal_rel if vdd is None else vdd
        elif vdd is not None:
            self._vdd = float(vdd)

    # -- voltage -----------------------------------------------------------------------------
    @property
    def vdd(self) -> float | None:
        """Supply in multiples of V_min (None for a fault-free SRAM built without one)."""
        return self._vdd

    @vdd.setter
    def vdd(self, value: float) -> None:
        value = float(value)
        if self.chip is not None:
            self.chip.check_vdd(value)
            mask, stuck = fault_map(self.chip, self.die, value, self.origin, self.size)
            newly = mask & ~self._mask
            self._data = apply_stuck_reference(self._data, newly, stuck)
            self._mask, self._stuck = mask, stuck
        self._vdd = value

    # -- access ------------------------------------------------------------------------------
    def _span(self, addr: int, n: int) -> slice:
        if addr < 0 or n < 0 or addr + n > self.size:
            raise IndexError(f"SRAM access [{addr}, {addr + n}) outside [0, {self.size})")
        return slice(addr, addr + n)

    def write(self, addr: int, data: np.ndarray | bytes | bytearray) -> None:
        """Store bytes at `addr`; bits landing on faulty cells keep their stuck values."""
        src = as_bytes(data)
        span = self._span(addr, src.size)
        if self.chip is None:
            self._data[span] = src
        else:
            apply_stuck_nb(self._data[span], src, self._mask[span], self._stuck[span])

    def read(self, addr: int, n: int) -> np.ndarray:
        """A copy of `n` bytes from `addr`, as the (possibly faulty) cells return them."""
        return self._data[self._span(addr, n)].copy()

    def faulty_mask(self, addr: int, n: int) -> np.ndarray:
        """uint8 bytes with a 1 bit wherever a cell is faulty at the current vdd."""
        return self._mask[self._span(addr, n)].copy()

    def stuck_values(self, addr: int, n: int) -> np.ndarray:
        """The stuck value of every currently faulty cell (0 bits elsewhere)."""
        return self._stuck[self._span(addr, n)].copy()

    @property
    def faulty_cells(self) -> int:
        """How many cells are faulty at the current vdd."""
        return int(np.unpackbits(self._mask).sum())

    def __repr__(self) -> str:
        chip = self.chip.name if self.chip else "fault-free"
        return f"SRAM({self.size} B, {chip}, die={self.die}, vdd={self._vdd}, origin={self.origin})"
