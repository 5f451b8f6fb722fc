"""The CPU features numba compiles for, and the environment that forces the portable path.

The hand-written kernels choose their vector code by the features of the target numba
compiles for, not of the machine: numba's own switches (NUMBA_CPU_NAME and NUMBA_CPU_FEATURES,
read when numba is imported) therefore move every kernel at once. `AVX2_ENVIRONMENT` sets
them, with numpy's and OpenBLAS's own switches, to what an AVX2-only x86-64 CPU (x86-64-v3:
AVX2, FMA, no AVX-512) would use, so a test on an AVX-512 machine can run the code an AVX2
machine runs, in a subprocess (docs/architecture.md §9).
"""

from __future__ import annotations

from functools import cache

import llvmlite.binding as llvm
from numba.core import config

AVX2_FEATURES = ("+64bit,+cmov,+cx8,+cx16,+fxsr,+mmx,+sse,+sse2,+sse3,+ssse3,+sse4.1,+sse4.2,"
                 "+popcnt,+sahf,+avx,+avx2,+fma,+f16c,+bmi,+bmi2,+lzcnt,+movbe,+xsave,+pclmul,"
                 "+aes,+rdrnd,+fsgsbase")
"""LLVM's feature string of an AVX2-only CPU (x86-64-v3 with the usual extras)."""

AVX2_ENVIRONMENT = {
    "NUMBA_CPU_NAME": "haswell",
    "NUMBA_CPU_FEATURES": AVX2_FEATURES,
    # numpy's dispatchable AVX-512 targets (names of numpy >= 2.0; unknown names are ignored
    # by older releases with a warning)
    "NPY_DISABLE_CPU_FEATURES": " ".join((
        "AVX512F", "AVX512CD", "AVX512VL", "AVX512BW", "AVX512DQ", "AVX512VNNI",
        "AVX512IFMA", "AVX512VBMI", "AVX512VBMI2", "AVX512BITALG", "AVX512VPOPCNTDQ",
        "AVX512_SKX", "AVX512_CLX", "AVX512_CNL", "AVX512_ICL", "AVX512_SPR", "X86_V4")),
    "OPENBLAS_CORETYPE": "Haswell",
}
"""Environment of a process that runs the code an AVX2-only CPU runs (set before numpy and
numba are imported)."""


@cache
def target_features() -> frozenset[str]:
    """Names of the CPU features numba's target has (e.g. "avx2", "avx512f", "avx512vnni")."""
    if config.CPU_FEATURES is not None:
        flags = config.CPU_FEATURES.split(",")
        return frozenset(f[1:] for f in flags if f.startswith("+"))
    return frozenset(name for name, on in llvm.get_host_cpu_features().items() if on)
