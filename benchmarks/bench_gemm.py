"""int8 GEMM kernel vs numpy float32 BLAS on the C3F2 / C5F4 layer shapes (batch 1 and 32).

    python benchmarks/bench_gemm.py [--repeats 30] [--rounds 3]

Same run, same shapes; each figure is the best of `repeats` calls, taken again in each of
`rounds` sweeps over all shapes (this VM has windows of ~0.5 ms in which everything runs ~2x
slower; one burst of calls per shape can fall entirely into one). The int8 result is checked
bit-exact against the numpy integer reference. Prints which BLAS numpy runs (threadpoolctl,
if installed). Ratio = float32 BLAS time / int8 kernel time (> 1: the int8 kernel is faster).

The float32 side runs in a child process that never imports numba: on this machine, once
`numba.np.ufunc` is imported, 2-thread OpenBLAS calls take ~30 ms instead of ~0.5 ms (thread
hand-over stalls), which would flatter the int8 kernel. The child gives BLAS its best case.
Note: OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE, if set on this machine, slow numpy's BLAS;
unset both for an honest comparison (see the environment notes).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
from collections.abc import Callable

import numpy as np
from timing import best_of


def blas_info() -> str:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return "threadpoolctl not installed"
    return "; ".join(f"{i.get('internal_api')} {i.get('version')} {i.get('architecture')} "
                     f"threads={i.get('num_threads')}" for i in threadpool_info())


def best_of_rounds(fns: list[Callable[[], object]], repeats: int, rounds: int) -> list[float]:
    """best_of for every fn, taken in `rounds` sweeps over all of them; the best per fn."""
    times = [float("inf")] * len(fns)
    for _ in range(rounds):
        times = [min(t, best_of(fn, repeats)) for t, fn in zip(times, fns, strict=True)]
    return times


def time_blas(shapes: list[tuple[int, int, int]], repeats: int,
              rounds: int) -> tuple[str, list[float]]:
    """float32 (M,K) @ (K,N) timings, run in a fresh process without numba."""
    rng = np.random.default_rng(0)
    fns = []
    for m, k, n in shapes:
        a = rng.integers(-128, 128, (m, k)).astype(np.float32)
        b = rng.integers(-128, 128, (k, n)).astype(np.float32)
        fns.append(lambda a=a, b=b: a @ b)
    return blas_info(), best_of_rounds(fns, repeats, rounds)


def main() -> None:
    from berry_edge.hw.cpu import target_features
    from berry_edge.hw.kernels import gemm_int8, gemm_int8_reference, kernel_name
    from berry_edge.nn.network import Network
    from berry_edge.nn.policies import ARCHITECTURES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    cases = []
    for name, arch in ARCHITECTURES.items():
        net = Network(arch())
        for batch in (1, 32):
            for layer, m, k, n in net.gemm_shapes(batch):
                a = rng.integers(-128, 128, (m, k), dtype=np.int8)
                bt = rng.integers(-128, 128, (n, k), dtype=np.int8)
                assert np.array_equal(gemm_int8(a, bt), gemm_int8_reference(a, bt))
                cases.append((name, layer, batch, a, bt))
    shapes = [(a.shape[0], a.shape[1], bt.shape[0]) for *_, a, bt in cases]
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        info, t_f = pool.apply(time_blas, (shapes, args.repeats, args.rounds))
    print(f"BLAS: {info}; OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE')}")
    isa = [f for f in ("avx2", "avx512f", "avx512bw", "avx512vnni") if f in target_features()]
    print(f"numba target: {os.environ.get('NUMBA_CPU_NAME', 'host')} ({', '.join(isa)})")
    t_i = best_of_rounds([lambda a=a, bt=bt: gemm_int8(a, bt) for *_, a, bt in cases],
                         args.repeats, args.rounds)
    print(f"{'policy':6s} {'layer':10s} {'batch':>5s} {'M':>6s} {'K':>5s} {'N':>5s} "
          f"{'f32 us':>8s} {'int8 us':>8s} {'ratio':>6s}  kernel")
    totals: dict[tuple[str, int], list[float]] = {}
    for (name, layer, batch, a, bt), tf, ti in zip(cases, t_f, t_i, strict=True):
        acc = totals.setdefault((name, batch), [0.0, 0.0])
        acc[0] += tf
        acc[1] += ti
        print(f"{name:6s} {layer:10s} {batch:5d} {a.shape[0]:6d} {a.shape[1]:5d} "
              f"{bt.shape[0]:5d} {tf * 1e6:8.1f} {ti * 1e6:8.1f} {tf / ti:6.2f}  "
              f"{kernel_name(a.shape[0], a.shape[1], bt.shape[0])}")
    for (name, batch), (tf, ti) in totals.items():
        print(f"total {name} batch {batch}: f32 {tf * 1e6:.0f} us, int8 {ti * 1e6:.0f} us, "
              f"ratio {tf / ti:.2f}")


if __name__ == "__main__":
    main()
