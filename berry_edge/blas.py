"""One BLAS thread on the hot paths (DQN updates, evaluation tasks), for every caller.

Beside numba's threads a second OpenBLAS thread makes the float GEMMs of an update slower on
a 2-core machine: `DQNAgent.update` of the C3F2 policy on chip 2 at 0.70 Vmin took 24 ms with
one BLAS thread against 70 ms with two on an idle 2-core VM (170 against 330 ms while other
jobs loaded it), and parallel evaluation already uses processes for the cores. Setting
OPENBLAS_NUM_THREADS before numpy loads would only help the command line, so the limit is
taken here with threadpoolctl, around the calls that need it. An explicit BLAS thread
setting in the environment (OPENBLAS_NUM_THREADS, MKL_NUM_THREADS) wins, and is applied
here too: set after numpy loaded (as a script may do), it would otherwise not be in force,
and two processes whose OpenBLAS kept its second thread ran a C3F2 TD pass in 35-58 ms each
side by side, against 8.5 ms each with one thread (8.3 alone).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from functools import cache

from threadpoolctl import ThreadpoolController

USER_SETTINGS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@cache
def _controller() -> ThreadpoolController:
    return ThreadpoolController()  # looks the loaded BLAS libraries up once (about 0.3 ms)


def user_blas_threads() -> int | None:
    """The BLAS thread count the user set in the environment (the first of USER_SETTINGS
    that is a positive integer), or None."""
    for name in USER_SETTINGS:
        value = os.environ.get(name, "").strip()
        if value.isdigit() and int(value) > 0:
            return int(value)
    return None


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS limited to one thread inside the block (or the decorated function), or to the
    count the user set in the environment."""
    with _controller().limit(limits=user_blas_threads() or 1, user_api="blas"):
        yield


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
