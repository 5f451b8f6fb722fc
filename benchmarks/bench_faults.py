"""Random bit errors and stuck-at map application, against their naive references.

1. BErr_p over a 1.2 M-weight int8 model (9.6 M bits) at p = 0.01 %, 0.5 %, 1 %: the O(p*n)
   injector against one random number per bit (numpy `random(n) < p`, packed and XOR-ed),
   both producing a corrupted copy. Target: >= 50x at p <= 1 %.
2. Applying a chip's stuck-at map to a write (numba kernel) in GB/s, against a plain numpy
   copy of the same bytes.
"""

from __future__ import annotations

import numpy as np
from timing import best_of

from berry_edge.hw.biterrors import flip_random_bits
from berry_edge.hw.chip import Chip
from berry_edge.hw.faultmap import fault_map
from berry_edge.hw.sram import SRAM, apply_stuck_nb

N_WEIGHTS = 1_200_000


def one_random_number_per_bit(codes: np.ndarray, p: float, rng: np.random.Generator) -> np.ndarray:
    flips = np.packbits(rng.random(codes.size * 8) < p)
    return (codes.view(np.uint8) ^ flips).view(np.int8)


def bench_bit_errors() -> None:
    codes = np.random.default_rng(0).integers(-127, 128, N_WEIGHTS).astype(np.int8)
    rng = np.random.default_rng(1)
    print(f"random bit errors over {N_WEIGHTS:,} int8 weights ({8 * N_WEIGHTS:,} bits)")
    print(f"{'p':>8} {'O(p n) ms':>10} {'per-bit ms':>11} {'speed-up':>9}")
    for p in (1e-4, 5e-3, 1e-2):
        stream = iter(range(10**9))
        fast = best_of(lambda p=p, s=stream: flip_random_bits(codes, p, seed=7, stream=next(s)), 15)
        naive = best_of(lambda p=p: one_random_number_per_bit(codes, p, rng), 5)
        print(f"{p:>8.2%} {fast * 1e3:>10.3f} {naive * 1e3:>11.2f} {naive / fast:>8.1f}x")


def bench_stuck_at() -> None:
    chip = Chip.load("chip2")
    size = 16 * 2**20
    mask, stuck = fault_map(chip, 0, 0.70, 0, size)
    src = np.random.default_rng(2).integers(0, 256, size, dtype=np.uint8)
    dst = np.empty_like(src)
    apply = best_of(lambda: apply_stuck_nb(dst, src, mask, stuck), 15)
    copy = best_of(lambda: np.copyto(dst, src), 15)
    print(f"\nstuck-at map application on {size / 2**20:.0f} MiB (chip2, 0.70 Vmin)")
    print(f"  apply_stuck_nb   {size / apply / 1e9:6.2f} GB/s")
    print(f"  numpy copy       {size / copy / 1e9:6.2f} GB/s")
    print(f"  ratio            {copy / apply:6.2f}x the time of a plain copy")
    build = best_of(lambda: SRAM(size, chip=chip, vdd=0.70, die=3), 3)
    print(f"  fault-map generation for a {8 * size / 1e6:.0f} Mbit SRAM: {build * 1e3:.0f} ms")


if __name__ == "__main__":
    bench_bit_errors()
    bench_stuck_at()
