"""SECDED ECC for the emulated SRAM: a (72, 64) extended Hamming code, bit by bit.

Each 64-bit word (8 data bytes, little-endian: byte j holds data bits 8j..8j+7) is stored
with one check byte in 72 cells of the same die, so check bits fail like any other cell.
The code is the textbook one: the 64 data bits sit at the Hamming positions 1..71 that are
not powers of two (in order), the seven Hamming parity bits at positions 1, 2, 4, ..., 64,
and an overall parity bit covers all 72. Check byte layout: bit i (i = 0..6) is the parity
bit at position 2^i, bit 7 the overall parity.

Decoding a stored word (syndrome s = XOR of the positions of the set bits, overall parity p):

- s = 0, p = 0: no error;
- p = 1: one error, at position s (s = 0: the overall parity bit): corrected; a position
  past 71 cannot be one error and counts as uncorrectable;
- s != 0, p = 0: two errors: detected, not correctable.

Three or more errors may be miscorrected or pass as clean, as with any SECDED code.
`decode` says what it found per word; what an uncorrectable word returns is the caller's
choice (`UNCORRECTABLE`): the raw data bits as read, or zeros.

`encode` / `decode` are numba kernels; `encode_reference` / `decode_reference` are their
plain bit-by-bit twins (tests hold them equal on every single- and double-error position).
"""

from __future__ import annotations

import numpy as np
from numba import njit

WORD_BYTES = 8
"""Data bytes per ECC word."""
STORED_BYTES = 9
"""Cells per word, in bytes: 8 data + 1 check."""
UNCORRECTABLE = ("raw", "zero")
"""What a read returns for a word with a detected uncorrectable error."""

CLEAN, CORRECTED, DETECTED = 0, 1, 2
"""Per-word outcome of `decode`."""


def _data_positions() -> np.ndarray:
    return np.array([p for p in range(1, 72) if p & (p - 1)], dtype=np.int64)


DATA_POSITIONS = _data_positions()
"""Hamming position (1..71) of data bit d = 0..63."""
assert DATA_POSITIONS.size == 64


def _parity_masks() -> np.ndarray:
    """PARITY_MASKS[i]: the data bits whose Hamming position has bit i set."""
    masks = np.zeros(7, np.uint64)
    for d, pos in enumerate(DATA_POSITIONS):
        for i in range(7):
            if pos >> i & 1:
                masks[i] |= np.uint64(1) << np.uint64(d)
    return masks


PARITY_MASKS = _parity_masks()
_DATA_BIT_AT = np.full(128, -1, np.int64)
"""Data bit index at a Hamming position (-1 for a parity position or past 71)."""
_DATA_BIT_AT[DATA_POSITIONS] = np.arange(64)


# -- numba kernels ---------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _parity64(x):  # pragma: no cover - numba
    x ^= x >> np.uint64(32)
    x ^= x >> np.uint64(16)
    x ^= x >> np.uint64(8)
    x ^= x >> np.uint64(4)
    x ^= x >> np.uint64(2)
    x ^= x >> np.uint64(1)
    return np.uint8(x & np.uint64(1))


@njit(cache=True, inline="always")
def _check_byte(word, masks):  # pragma: no cover - numba
    check = np.uint8(0)
    for i in range(7):
        check |= _parity64(word & masks[i]) << np.uint8(i)
    overall = _parity64(word) ^ _parity64(np.uint64(check))
    return check | (overall << np.uint8(7))


@njit(cache=True, nogil=True)
def _encode_nb(words, masks, out):  # pragma: no cover - numba
    """words: (W,) uint64 data -> out: (W, 9) uint8 stored bytes (data little-endian)."""
    for w in range(words.size):
        word = words[w]
        for j in range(8):
            out[w, j] = np.uint8((word >> np.uint64(8 * j)) & np.uint64(0xFF))
        out[w, 8] = _check_byte(word, masks)


@njit(cache=True, nogil=True)
def _decode_nb(stored, masks, data_bit_at, zero_uncorrectable, out, status):  # pragma: no cover
    """stored: (W, 9) uint8 -> out: (W,) uint64 corrected data; status per word."""
    for w in range(stored.shape[0]):
        word = np.uint64(0)
        for j in range(8):
            word |= np.uint64(stored[w, j]) << np.uint64(8 * j)
        check = stored[w, 8]
        syndrome = 0
        for i in range(7):
            bit = _parity64(word & masks[i]) ^ ((check >> np.uint8(i)) & np.uint8(1))
            syndrome |= int(bit) << i
        overall = _parity64(word) ^ _parity64(np.uint64(check))
        if syndrome == 0 and overall == 0:
            status[w] = 0
        elif overall == 1 and data_bit_at[syndrome] >= 0:
            word ^= np.uint64(1) << np.uint64(data_bit_at[syndrome])
            status[w] = 1
        elif overall == 1 and (syndrome & (syndrome - 1)) == 0:
            status[w] = 1  # a check bit (or the overall parity bit) flipped: data intact
        else:
            status[w] = 2
            if zero_uncorrectable:
                word = np.uint64(0)
        out[w] = word


def _as_words(data: np.ndarray) -> np.ndarray:
    flat = np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)
    if flat.size % WORD_BYTES:
        raise ValueError(f"ECC words are {WORD_BYTES} bytes: got {flat.size} bytes")
    return flat.view("<u8")


def encode(data: np.ndarray) -> np.ndarray:
    """uint8 data (a multiple of 8 bytes) -> (words, 9) uint8 stored bytes."""
    words = _as_words(data)
    out = np.empty((words.size, STORED_BYTES), np.uint8)
    _encode_nb(words, PARITY_MASKS, out)
    return out


def decode(stored: np.ndarray, uncorrectable: str = "raw") -> tuple[np.ndarray, np.ndarray]:
    """(words, 9) uint8 as read -> (the corrected data bytes, flat uint8; the per-word
    status: CLEAN, CORRECTED or DETECTED)."""
    if uncorrectable not in UNCORRECTABLE:
        raise ValueError(f"uncorrectable must be one of {UNCORRECTABLE}, got {uncorrectable!r}")
    stored = np.ascontiguousarray(stored, dtype=np.uint8).reshape(-1, STORED_BYTES)
    out = np.empty(stored.shape[0], "<u8")
    status = np.empty(stored.shape[0], np.uint8)
    _decode_nb(stored, PARITY_MASKS, _DATA_BIT_AT, uncorrectable == "zero", out, status)
    return out.view(np.uint8), status


# -- plain twins, bit by bit -----------------------------------------------------------------
def _codeword_bits(word: int) -> list[int]:
    """The 72 bits of a word's codeword, by Hamming position (0 = overall parity)."""
    bits = [0] * 72
    for d, pos in enumerate(DATA_POSITIONS):
        bits[pos] = (word >> d) & 1
    for i in range(7):
        p = 1 << i
        bits[p] = sum(bits[q] for q in range(1, 72) if q & p and q != p) % 2
    bits[0] = sum(bits[1:]) % 2
    return bits


def encode_reference(data: np.ndarray) -> np.ndarray:
    """Plain twin of `encode`, building each codeword bit by bit."""
    words = _as_words(data)
    out = np.zeros((words.size, STORED_BYTES), np.uint8)
    for w, word in enumerate(words.tolist()):
        bits = _codeword_bits(word)
        out[w, :8] = np.frombuffer(int(word).to_bytes(8, "little"), np.uint8)
        check = sum(bits[1 << i] << i for i in range(7)) | bits[0] << 7
        out[w, 8] = check
    return out


def decode_reference(stored: np.ndarray, uncorrectable: str = "raw"
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Plain twin of `decode`: the syndrome as the XOR of the set bits' positions."""
    stored = np.asarray(stored, np.uint8).reshape(-1, STORED_BYTES)
    out = np.zeros(stored.shape[0], "<u8")
    status = np.zeros(stored.shape[0], np.uint8)
    for w, row in enumerate(stored):
        word = int.from_bytes(row[:8].tobytes(), "little")
        bits = [0] * 72
        for d, pos in enumerate(DATA_POSITIONS):
            bits[pos] = (word >> d) & 1
        for i in range(7):
            bits[1 << i] = int(row[8]) >> i & 1
        bits[0] = int(row[8]) >> 7 & 1
        syndrome = 0
        for pos in range(1, 72):
            if bits[pos]:
                syndrome ^= pos
        overall = sum(bits) % 2
        if syndrome == 0 and overall == 0:
            status[w] = CLEAN
        elif overall == 1 and syndrome < 72:
            status[w] = CORRECTED
            if syndrome and syndrome & (syndrome - 1):
                word ^= 1 << int(_DATA_BIT_AT[syndrome])
        else:
            status[w] = DETECTED
            if uncorrectable == "zero":
                word = 0
        out[w] = word
    return out.view(np.uint8), status
