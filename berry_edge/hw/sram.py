"""A bit-level SRAM on a (possibly) faulty die, at a supply voltage that can change.

The fault semantics (docs/architecture.md §3), cell by cell:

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
from numba import njit

from berry_edge.hw import ecc as ecc_code
from berry_edge.hw.chip import Chip
from berry_edge.hw.faultmap import fault_map


@njit(cache=True, nogil=True)
def apply_stuck_nb(dst, src, mask, stuck):  # pragma: no cover - numba
    """dst[i] = (src[i] & ~mask[i]) | (stuck[i] & mask[i]), in place (all uint8, same size).

    One thread: it runs at memory speed (0.15 ms per MB), and with `parallel=True` a write
    took 7 ms whenever the other core was busy (the thread hand-over)."""
    for i in range(dst.size):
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


ECC_SCHEMES = ("secded72",)
"""`SRAM(ecc=...)`: None, or a (72, 64) SECDED code (`berry_edge.hw.ecc`)."""


def cell_bytes(size: int, ecc: str | None) -> int:
    """Bytes of cells an SRAM of `size` data bytes occupies (with ECC: 9 per 8, whole words)."""
    return -(-size // ecc_code.WORD_BYTES) * ecc_code.STORED_BYTES if ecc else size


class SRAM:
    """`size` bytes of SRAM on die `die` of `chip` at `vdd` (multiples of V_min).

    `chip=None` gives a fault-free SRAM. `origin` is the byte address of this SRAM's first
    cell in the die's physical cell array, so two SRAMs of one die at different origins see
    different cells, and two at the same origin see the same ones. The array starts as all
    zeros (with faulty cells at their stuck values).

    `ecc="secded72"` stores every 8 data bytes with one check byte in 9 bytes of cells of the
    same die (`cell_bytes` = 9/8 of `size`, rounded up to whole words), so check bits fail
    too; reads correct one error per word and detect two (`berry_edge.hw.ecc`).
    `uncorrectable` says what a read returns for a detected uncorrectable word: the raw data
    bits ("raw") or zeros ("zero"). `corrected_words` and `detected_words` count what reads
    met.
    """

    def __init__(self, size: int, chip: Chip | None = None, vdd: float | None = None,
                 die: int = 0, origin: int = 0, *, ecc: str | None = None,
                 uncorrectable: str = "raw"):
        if size < 0 or die < 0 or origin < 0:
            raise ValueError(f"size, die and origin must be >= 0, got {size}, {die}, {origin}")
        if ecc is not None and ecc not in ECC_SCHEMES:
            raise ValueError(f"ecc must be None or one of {ECC_SCHEMES}, got {ecc!r}")
        if uncorrectable not in ecc_code.UNCORRECTABLE:
            raise ValueError(f"uncorrectable must be one of {ecc_code.UNCORRECTABLE}, "
                             f"got {uncorrectable!r}")
        self.size, self.chip, self.die, self.origin = int(size), chip, int(die), int(origin)
        self.ecc, self.uncorrectable = ecc, uncorrectable
        self.words = -(-self.size // ecc_code.WORD_BYTES) if ecc else 0
        self.cell_bytes = cell_bytes(self.size, ecc)
        self.corrected_words = self.detected_words = 0
        self.version = 0
        """Counts the changes of what the cells hold (writes, voltage changes): a reader may
        keep what it read for as long as the version stays the same."""
        self._data = np.zeros(self.cell_bytes, np.uint8)
        self._mask = np.zeros(self.cell_bytes, np.uint8)
        self._stuck = np.zeros(self.cell_bytes, np.uint8)
        if ecc:
            self._data[:] = ecc_code.encode(np.zeros(self.words * 8, np.uint8)).reshape(-1)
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
            mask, stuck = fault_map(self.chip, self.die, value, self.origin, self.cell_bytes)
            newly = mask & ~self._mask
            self._data = apply_stuck_reference(self._data, newly, stuck)
            self.version += 1
            self._mask, self._stuck = mask, stuck
        self._vdd = value

    # -- access ------------------------------------------------------------------------------
    def _span(self, addr: int, n: int) -> slice:
        if addr < 0 or n < 0 or addr + n > self.size:
            raise IndexError(f"SRAM access [{addr}, {addr + n}) outside [0, {self.size})")
        return slice(addr, addr + n)

    def _store(self, cells: slice, src: np.ndarray) -> None:
        """Writes raw cell bytes: bits landing on faulty cells keep their stuck values."""
        self.version += 1
        if self.chip is None:
            self._data[cells] = src
        else:
            apply_stuck_nb(self._data[cells], src, self._mask[cells], self._stuck[cells])

    def _word_cells(self, first: int, last: int) -> slice:
        return slice(first * ecc_code.STORED_BYTES, last * ecc_code.STORED_BYTES)

    def _decode(self, stored: np.ndarray, count: bool) -> np.ndarray:
        data, status = ecc_code.decode(stored, self.uncorrectable)
        if count:
            self.corrected_words += int(np.count_nonzero(status == ecc_code.CORRECTED))
            self.detected_words += int(np.count_nonzero(status == ecc_code.DETECTED))
        return data

    def write(self, addr: int, data: np.ndarray | bytes | bytearray) -> None:
        """Store bytes at `addr`; bits landing on faulty cells keep their stuck values.
        With ECC, the words it touches are re-encoded (a partly written word is read,
        corrected and merged first)."""
        src = as_bytes(data)
        span = self._span(addr, src.size)
        if not self.ecc:
            self._store(span, src)
            return
        first, last = addr // 8, -(-(addr + src.size) // 8)
        cells = self._word_cells(first, last)
        if addr % 8 or (addr + src.size) % 8:
            merged = self._decode(self._data[cells], count=False)
        else:
            merged = np.empty((last - first) * 8, np.uint8)
        merged[addr - 8 * first: addr - 8 * first + src.size] = src
        self._store(cells, ecc_code.encode(merged).reshape(-1))

    def read(self, addr: int, n: int) -> np.ndarray:
        """A copy of `n` bytes from `addr`, as the (possibly faulty) cells return them
        (with ECC: as the decoder corrects them)."""
        span = self._span(addr, n)
        if not self.ecc:
            return self._data[span].copy()
        first, last = addr // 8, -(-(addr + n) // 8)
        data = self._decode(self._data[self._word_cells(first, last)], count=True)
        return data[addr - 8 * first: addr - 8 * first + n].copy()

    def round_trip(self, rows: np.ndarray) -> np.ndarray:
        """Each row (uint8, one per sample) written at address 0 and read back, as a batch
        run through one buffer one sample after the other; the SRAM holds the last row.
        Vectorized over the rows: without ECC a store-and-load is exactly
        (x & ~mask) | (stuck & mask). Fault-free, the rows themselves are returned."""
        rows = np.ascontiguousarray(rows, dtype=np.uint8)
        n = rows.shape[1]
        self._span(0, n)
        if self.chip is None or rows.shape[0] == 0:  # fault-free: the rows come back as written
            if rows.shape[0]:
                self.write(0, rows[-1])
            return rows
        if not self.ecc:
            out = apply_stuck_reference(rows, self._mask[:n], self._stuck[:n])
            self._data[:n] = out[-1]
            self.version += 1
            return out
        words = -(-n // 8)
        padded = np.zeros((rows.shape[0], words * 8), np.uint8)  # whole words, zero-padded
        padded[:, :n] = rows
        cells = self._word_cells(0, words)
        stored = apply_stuck_reference(ecc_code.encode(padded).reshape(rows.shape[0], -1),
                                       self._mask[cells], self._stuck[cells])
        self._data[cells] = stored[-1]
        self.version += 1
        return self._decode(stored, count=True).reshape(rows.shape[0], -1)[:, :n]

    def march_test(self, addr: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Finds every stuck cell of bytes addr .. addr+n-1 from the outside, as a device can:
        write all 0s and read, write all 1s and read. Returns (stuck mask, stuck values);
        the bytes are left all 1s. Without ECC only (ECC would hide the raw cells)."""
        if self.ecc:
            raise ValueError("a march test reads raw cells: use it on an SRAM without ECC")
        self.write(addr, np.zeros(n, np.uint8))
        ones_stuck = self.read(addr, n)
        self.write(addr, np.full(n, 0xFF, np.uint8))
        zeros_stuck = ~self.read(addr, n)
        return ones_stuck | zeros_stuck, ones_stuck

    def _data_cells(self, addr: int, n: int) -> slice | np.ndarray:
        """The cells holding data bytes addr .. addr+n-1."""
        if not self.ecc:
            return self._span(addr, n)
        idx = np.arange(addr, addr + n)
        return idx + idx // 8

    def faulty_mask(self, addr: int, n: int) -> np.ndarray:
        """uint8 bytes with a 1 bit wherever a cell holding data bytes addr .. addr+n-1 is
        faulty at the current vdd (with ECC, the check cells are not included)."""
        self._span(addr, n)
        return self._mask[self._data_cells(addr, n)].copy()

    def stuck_values(self, addr: int, n: int) -> np.ndarray:
        """The stuck value of every currently faulty cell (0 bits elsewhere), addressed
        like `faulty_mask`."""
        self._span(addr, n)
        return self._stuck[self._data_cells(addr, n)].copy()

    @property
    def faulty_cells(self) -> int:
        """How many cells (check cells included) are faulty at the current vdd."""
        return int(np.unpackbits(self._mask).sum())

    def __repr__(self) -> str:
        chip = self.chip.name if self.chip else "fault-free"
        ecc = f", ecc={self.ecc}" if self.ecc else ""
        return (f"SRAM({self.size} B, {chip}, die={self.die}, vdd={self._vdd}, "
                f"origin={self.origin}{ecc})")
