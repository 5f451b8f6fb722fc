"""One BLAS thread on the hot paths (DQN updates, evaluation tasks), for every caller.

Why one: beside numba's threads, a second OpenBLAS thread makes the small float GEMMs of an
update several times slower on a machine of few cores (its threads hand work over and spin),
and parallel evaluation already uses processes for the cores (figures:
benchmarks/README.md). Setting OPENBLAS_NUM_THREADS before numpy loads would only help the
command line, so the limit is taken here with threadpoolctl, around the calls that need it.
An explicit BLAS thread setting in the environment (OPENBLAS_NUM_THREADS, MKL_NUM_THREADS)
wins, and is applied here too: set after numpy loaded (as a script may do), it would
otherwise not be in force.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from functools import cache

from threadpoolctl import ThreadpoolController

USER_SETTINGS = {"openblas": "OPENBLAS_NUM_THREADS", "mkl": "MKL_NUM_THREADS"}
"""The environment variable that sets each BLAS library's thread count (threadpoolctl's
internal_api names)."""
OTHER_BLAS = ("blis", "flexiblas")


@cache
def _controllers() -> dict[str, ThreadpoolController]:
    """The loaded BLAS libraries by internal_api, looked up once (about 0.3 ms)."""
    every = ThreadpoolController()
    chosen = {api: every.select(internal_api=api) for api in (*USER_SETTINGS, *OTHER_BLAS)}
    return {api: c for api, c in chosen.items() if c.lib_controllers}


def blas_limits() -> dict[str, int]:
    """Threads per BLAS library inside `one_blas_thread`: the count the user set for that
    library in the environment (a positive integer), else one."""
    limits = dict.fromkeys(OTHER_BLAS, 1)
    for api, name in USER_SETTINGS.items():
        value = os.environ.get(name, "").strip()
        limits[api] = int(value) if value.isdigit() and int(value) > 0 else 1
    return limits


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS limited to one thread inside the block (or the decorated function), or to the
    count the user set for that library in the environment. The limit is process-wide:
    under Dask, run one task thread per worker (`nthreads=1`) for it to hold."""
    limits = blas_limits()
    with ExitStack() as stack:
        for api, controller in _controllers().items():
            stack.enter_context(controller.limit(limits=limits[api]))
        yield


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
