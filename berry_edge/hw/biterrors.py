"""Random bit errors for offline BERRY (the paper's BErr_p), in O(p * n) time.

Each of n stored bits flips independently with probability p. Drawing one random number per
bit would cost more than a whole training update (9 M bits per network), so the pattern is
built from the bits that do flip:

1. how many: K = F^-1(u) for Binomial(n, p) at one uniform u, summing the pmf over
   mean +- 10 sd: O(sqrt(n p)) work, and for a fixed u, K never decreases as p grows.
   (The pmf comes from lgamma, so the count's distribution is Binomial to about 1e-8.)
2. where: the first K distinct values of a hashed index sequence, a uniformly random subset
   of that size.

Both steps read counter-based hashes of (seed, stream) (`berry_edge.hw.hashing`), so one
(seed, stream) is one fixed pattern, and because a lower p only takes a shorter prefix of the
same position sequence, the pattern at a lower p is a subset of the pattern at a higher p.

The accelerator applies bit errors through one protocol, `Corruptor`: it is called once per
buffer read and told the `Site` (network, buffer, layer). Two implementations cover every
use: `FreshBitErrors` (offline BERRY's perturbed pass, a fresh pattern per pass key) and
`PersistentBitErrors` (a fixed random bit-error map, deployed like a chip's faults).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numba import njit

from berry_edge.hw.hashing import derive_key, hash_index_nb, hash_indices, to_unit
from berry_edge.hw.sram import as_bytes

_COUNT, _POSITION = 11, 12
_CHUNK = 4096
_UNIT = 1.0 / (1 << 53)


def _chunk_of(key: int, start: int, size: int) -> np.ndarray:
    return hash_indices(key, np.arange(start, start + size, dtype=np.uint64))


def _check_rate(p: float) -> None:
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"bit error rate must be in [0, 1], got {p}")


def _keys(seed: int, stream: int) -> tuple[np.uint64, np.uint64]:
    return (np.uint64(derive_key(seed, stream, _COUNT)),
            np.uint64(derive_key(seed, stream, _POSITION)))


@njit(cache=True, nogil=True)
def _binomial_window(n, p):  # pragma: no cover - numba
    """The pmf's window [lo, hi] = mean -+ (10 sd + 10) (the mass outside is < 1e-23) and
    the pmf at lo, from lgamma. Shared by the kernel and its twin (0 < p < 1, n > 0)."""
    mean = n * p
    sd = math.sqrt(mean * (1.0 - p))
    lo = max(0, int(mean - 10.0 * sd - 10.0))
    hi = min(n, int(mean + 10.0 * sd + 10.0))
    pmf = math.exp(math.lgamma(n + 1.0) - math.lgamma(lo + 1.0) - math.lgamma(n - lo + 1.0)
                   + lo * math.log(p) + (n - lo) * math.log1p(-p))
    return lo, hi, pmf


@njit(cache=True, nogil=True)
def _binomial_quantile_nb(n, p, u):  # pragma: no cover - numba
    """F^-1(u) of Binomial(n, p): the pmf summed upward over its window. O(sqrt(n p)) steps;
    for a fixed u the result never decreases as p grows."""
    if p <= 0.0 or n == 0:
        return 0
    if p >= 1.0:
        return n
    lo, hi, pmf = _binomial_window(n, p)
    odds = p / (1.0 - p)
    k = lo
    cdf = pmf
    while cdf < u and k < hi:
        pmf *= (n - k) / (k + 1.0) * odds
        k += 1
        cdf += pmf
    return k


def _count_uniform(key_count: np.uint64) -> float:
    return float(to_unit(hash_indices(int(key_count), np.zeros(1, np.uint64)))[0])


@njit(cache=True, nogil=True)
def _distinct_positions_nb(n_bits, count, key_position):  # pragma: no cover - numba
    """The first `count` distinct values of the hashed position sequence, in order."""
    out = np.empty(count, np.int64)
    seen = np.zeros((n_bits + 7) // 8, np.uint8)
    found = 0
    i = 0
    while found < count:
        u = np.float64(hash_index_nb(key_position, np.uint64(i)) >> np.uint64(11)) * _UNIT
        pos = np.int64(u * n_bits)
        i += 1
        bit = np.uint8(1 << (pos & 7))
        if not seen[pos >> 3] & bit:
            seen[pos >> 3] |= bit
            out[found] = pos
            found += 1
    return out


@njit(cache=True, nogil=True)
def _xor_bits_nb(flat, positions):  # pragma: no cover - numba
    for pos in positions:
        flat[pos >> 3] ^= np.uint8(1 << (pos & 7))


def _positions(n_bits: int, p: float, seed: int, stream: int) -> np.ndarray:
    """Unsorted flip positions (numba path)."""
    _, key_position = _keys(seed, stream)
    return _distinct_positions_nb(int(n_bits), flip_count(n_bits, p, seed, stream),
                                  key_position)


def random_bit_positions(n_bits: int, p: float, seed: int, stream: int = 0) -> np.ndarray:
    """Sorted int64 indices of the bits that flip (each w.p. p, independently)."""
    return np.sort(_positions(n_bits, p, seed, stream))


def _binomial_quantile_reference(n: int, p: float, u: float) -> int:
    """Plain twin of `_binomial_quantile_nb` (the same float operations, vectorised)."""
    if p <= 0.0 or n == 0:
        return 0
    if p >= 1.0:
        return n
    lo, hi, pmf0 = _binomial_window(n, p)
    k = np.arange(lo, hi, dtype=np.float64)
    ratios = (n - k) / (k + 1.0) * (p / (1.0 - p))
    pmf = np.cumprod(np.concatenate([[pmf0], ratios]))
    cdf = np.cumsum(pmf)
    return lo + min(int(np.searchsorted(cdf, u, side="left")), hi - lo)


def random_bit_positions_reference(n_bits: int, p: float, seed: int,
                                   stream: int = 0) -> np.ndarray:
    """Plain-numpy twin of `random_bit_positions`."""
    _check_rate(p)
    key_count, key_position = (int(k) for k in _keys(seed, stream))
    count = _binomial_quantile_reference(n_bits, p, _count_uniform(np.uint64(key_count)))
    drawn, seen = 0, np.zeros(0, np.int64)
    while seen.size < count:
        size = max(_CHUNK, int((count - seen.size) * 1.1) + 64)
        fresh = (to_unit(_chunk_of(key_position, drawn, size)) * n_bits).astype(np.int64)
        drawn += size
        candidates = np.concatenate([seen, fresh])
        _, first = np.unique(candidates, return_index=True)
        seen = candidates[np.sort(first)]  # distinct values in order of first appearance
    return np.sort(seen[:count])


def flip_count(n_bits: int, p: float, seed: int, stream: int = 0) -> int:
    """How many of `n_bits` flip at rate p: Binomial(n_bits, p), nondecreasing in p."""
    _check_rate(p)
    key_count, _ = _keys(seed, stream)
    return _binomial_quantile_nb(int(n_bits), float(p), _count_uniform(key_count))


def flip_random_bits(data: np.ndarray, p: float, seed: int, stream: int = 0) -> np.ndarray:
    """A copy of `data` (uint8 or int8 codes) with each bit flipped independently w.p. p."""
    out = np.array(data, copy=True)
    flat = as_bytes(out)
    _xor_bits_nb(flat, _positions(flat.size * 8, p, seed, stream))
    return out


def random_bit_mask(size: int, p: float, seed: int, stream: int = 0) -> np.ndarray:
    """`size` uint8 bytes whose bits are set independently w.p. p: the XOR mask (or the
    faulty-cell / stuck-value mask) `flip_random_bits` would apply to `size` bytes."""
    return flip_random_bits(np.zeros(size, np.uint8), p, seed, stream)


def flip_random_bits_reference(data: np.ndarray, p: float, seed: int,
                               stream: int = 0) -> np.ndarray:
    """Plain-numpy twin of `flip_random_bits`."""
    out = np.array(data, copy=True)
    flat = as_bytes(out)
    pos = random_bit_positions_reference(flat.size * 8, p, seed, stream)
    np.bitwise_xor.at(flat, pos >> 3, (1 << (pos & 7)).astype(np.uint8))
    return out


WEIGHTS, ACTIVATIONS = "weights", "activations"


@dataclass(frozen=True)
class Site:
    """Where a corruptor acts: the `buffer` ("weights" or "activations") read by GEMM
    number `gemm` (0 = the network's first conv / linear layer) of network `network`
    ("q" or "target"); `layer` is that GEMM's index in the network's layer list."""

    network: str
    buffer: str
    gemm: int
    layer: int


class Corruptor(Protocol):
    """Bit errors on top of what the SRAM returned: called once per buffer read, with the
    codes as read (int8; for activations, batch-first) and the `Site` they were read from.
    Returns the corrupted codes (a new array, which a repeated read of the same read-only
    codes may get back again: do not write to it) or the codes unchanged."""

    def __call__(self, codes: np.ndarray, site: Site) -> np.ndarray: ...


_NETWORK_STREAM = {"q": 1, "target": 2}
_ACTIVATION_STREAM = 3


class KeptFlips:
    """The flipped copy of the last read-only weight codes read at each site: the same codes
    read again (the online passes of an update on s' and on s, the steps of an evaluation)
    get that copy back, read-only, instead of having their bits flipped again (the pattern
    of a site is fixed, so the flips would be the same)."""

    def __init__(self) -> None:
        self._last: dict[Site, tuple[np.ndarray, np.ndarray]] = {}

    def get(self, codes: np.ndarray, site: Site) -> np.ndarray | None:
        last = self._last.get(site)
        if last is not None and last[0] is codes and not codes.flags.writeable:
            return last[1]
        return None

    def keep(self, codes: np.ndarray, site: Site, flipped: np.ndarray) -> np.ndarray:
        """`flipped`, kept for the next read of `codes` if they are read-only."""
        if not codes.flags.writeable:
            flipped.flags.writeable = False
            self._last[site] = (codes, flipped)
        return flipped


class FreshBitErrors:
    """BErr_p for one perturbed pass of offline BERRY: each bit of the targeted buffers
    flips independently with probability p.

    The pattern is a pure function of (seed, `pass_key`, site): every forward pass made with
    the same `pass_key` sees the same perturbed weights (the online network's passes on s'
    and on s share them, as in the paper's Algorithm 1), and a new `pass_key` (e.g. the
    update number) draws a fresh pattern. Weights get one pattern per network and layer;
    the activation buffers one per layer, the same for the Q and the target network. With
    `shared_activations` (the default) that pattern is one mask the size of one sample,
    applied to every sample of the batch, as a persistent activation buffer's faults are
    (`PersistentBitErrors`, what a policy is judged on); without, every sample of the batch
    gets its own flips (the variant BERRY was first trained with here).
    """

    def __init__(self, p: float, seed: int, pass_key: int = 0, *, weights: bool = True,
                 activations: bool = False, shared_activations: bool = True):
        _check_rate(p)
        self.p, self.seed, self.pass_key = float(p), int(seed), int(pass_key)
        self.weights, self.activations = weights, activations
        self.shared_activations = shared_activations
        self._kept = KeptFlips()
        self._masks: dict[tuple[int, int], np.ndarray] = {}

    def stream(self, site: Site) -> int:
        kind = (_ACTIVATION_STREAM if site.buffer == ACTIVATIONS
                else _NETWORK_STREAM[site.network])
        return derive_key(derive_key(self.pass_key, kind), site.gemm)

    def activation_mask(self, site: Site, size: int) -> np.ndarray:
        """The uint8 XOR mask of one sample's `size` activation bytes at `site`'s layer."""
        key = (site.gemm, size)
        if key not in self._masks:
            self._masks[key] = random_bit_mask(size, self.p, self.seed, self.stream(site))
        return self._masks[key]

    def __call__(self, codes: np.ndarray, site: Site) -> np.ndarray:
        if not (self.weights if site.buffer == WEIGHTS else self.activations):
            return codes
        if site.buffer != WEIGHTS:
            if not self.shared_activations:
                return flip_random_bits(codes, self.p, self.seed, self.stream(site))
            mask = self.activation_mask(site, math.prod(codes.shape[1:]))
            return (codes.view(np.uint8) ^ mask.reshape(codes.shape[1:])).view(np.int8)
        kept = self._kept.get(codes, site)
        if kept is not None:
            return kept
        return self._kept.keep(codes, site,
                               flip_random_bits(codes, self.p, self.seed, self.stream(site)))


class PersistentBitErrors:
    """Random bit-error map `map_index` at rate p: fixed flipped bits, like a chip's faults.

    GEMM k's weights always get the same flip mask; its activation buffer has one fixed
    mask the size of one sample, applied to every sample of a batch (the device runs a
    batch one sample after the other through one buffer). The mask depends on the layer and
    the buffer, not on the network. Maps nest in p: the flips at a lower p are a subset of
    those at a higher p (`flip_random_bits`).
    """

    def __init__(self, p: float, seed: int, map_index: int, *, weights: bool = True,
                 activations: bool = True):
        _check_rate(p)
        self.p, self.seed, self.map_index = float(p), int(seed), int(map_index)
        self.weights, self.activations = weights, activations
        self._masks: dict[tuple[str, int, int], np.ndarray] = {}
        self._kept = KeptFlips()

    def mask(self, buffer: str, gemm: int, size: int) -> np.ndarray:
        """The uint8 XOR mask of `size` bytes of one buffer."""
        key = (buffer, gemm, size)
        if key not in self._masks:
            stream = derive_key(self.map_index, gemm, 1 if buffer == WEIGHTS else 2)
            self._masks[key] = random_bit_mask(size, self.p, self.seed, stream)
        return self._masks[key]

    def _corrupt(self, codes: np.ndarray, buffer: str, gemm: int, shape: tuple[int, ...]
                 ) -> np.ndarray:
        """`codes` as the map returns them; `shape` is that of one mask's bytes."""
        mask = self.mask(buffer, gemm, math.prod(shape)).reshape(shape)
        return (codes.view(np.uint8) ^ mask).view(np.int8)

    def __call__(self, codes: np.ndarray, site: Site) -> np.ndarray:
        if site.buffer == WEIGHTS:
            if not self.weights:
                return codes
            kept = self._kept.get(codes, site)
            if kept is not None:
                return kept
            return self._kept.keep(codes, site,
                                   self._corrupt(codes, WEIGHTS, site.gemm, codes.shape))
        if not self.activations:
            return codes
        return self._corrupt(codes, site.buffer, site.gemm, codes.shape[1:])


class StuckAtBitErrors(PersistentBitErrors):
    """Random stuck-at map `map_index`: each cell is faulty with probability p (the nested
    cells of `PersistentBitErrors` at p) and stuck at 0 or 1 with equal odds, so a bit reads
    wrong only where its stuck value differs from the value written (about p / 2 on random
    data). This is p read as a faulty-cell fraction, as a chip profile's curve was read
    before it became the bit error rate (`berry_edge.hw.curve`); kept for the ablation that
    measures what that reading changes."""

    def stuck(self, buffer: str, gemm: int, size: int) -> np.ndarray:
        """The uint8 stuck values of `size` bytes of one buffer (meaningful where faulty)."""
        key = ("stuck/" + buffer, gemm, size)
        if key not in self._masks:
            stream = derive_key(self.map_index, gemm, 3 if buffer == WEIGHTS else 4)
            self._masks[key] = random_bit_mask(size, 0.5, self.seed, stream)
        return self._masks[key]

    def _corrupt(self, codes: np.ndarray, buffer: str, gemm: int, shape: tuple[int, ...]
                 ) -> np.ndarray:
        size = math.prod(shape)
        faulty = self.mask(buffer, gemm, size).reshape(shape)
        stuck = self.stuck(buffer, gemm, size).reshape(shape)
        return ((codes.view(np.uint8) & ~faulty) | (stuck & faulty)).view(np.int8)
