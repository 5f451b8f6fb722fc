"""Where evaluation tasks run: processes on this machine (default) or a Dask cluster.

Both run the same pure function `run_task(case, map_index)` on the same arguments, so the
results are identical whichever runs them; only the wall time differs.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from berry_edge.blas import available_cores
from berry_edge.errors import BerryError
from berry_edge.interrupts import on_leave, requested

Task = tuple[Any, int]


def _init_worker() -> None:
    import numba

    numba.set_num_threads(1)  # the processes share the cores; no nested threading
    # Ctrl-C reaches the whole process group: the main process alone decides (it ends the
    # workers), so a worker never prints a KeyboardInterrupt traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def process_pool(workers: int) -> ProcessPoolExecutor:
    """Worker processes for `run_local`: spawned, one numba thread each, deaf to Ctrl-C."""
    if workers < 1:
        raise BerryError(f"--workers must be >= 1, got {workers}")
    return ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                               initializer=_init_worker)


def end_pool(pool: ProcessPoolExecutor) -> None:
    """Cancels the queued tasks and ends the worker processes now (a running task is lost:
    its result was not kept anyway), without waiting for them."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        p.terminate()
    for p in processes:
        p.join(timeout=5)
        if p.is_alive():  # still starting up or stuck on a loaded machine: SIGKILL
            p.kill()
            p.join(timeout=5)
    # the pool's manager thread reaps the same processes; when both wait, one of them gets
    # the exit status and the other's `is_alive` can still say True: let it finish
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None:
        manager.join(timeout=5)


def run_local(fn: Callable, tasks: Sequence[Task], workers: int | None = None,
              pool: ProcessPoolExecutor | None = None) -> Iterator[tuple[int, Any]]:
    """(task index, result) pairs as tasks finish, on `workers` processes (1: inline), or
    on an existing `pool` (kept warm across calls by the caller). An interrupt (or any
    error) ends the pool's workers instead of waiting for the running tasks."""
    workers = available_cores() if workers is None else workers
    if workers < 1:
        raise BerryError(f"--workers must be >= 1, got {workers}")
    if pool is None and (workers == 1 or len(tasks) <= 1):
        for i, task in enumerate(tasks):
            yield i, fn(*task)
        return
    own = pool is None
    pool = process_pool(workers) if own else pool
    with on_leave(lambda: end_pool(pool)):
        try:
            futures = {pool.submit(fn, *task): i for i, task in enumerate(tasks)}
            for future in as_completed(futures):
                yield futures[future], future.result()
        except GeneratorExit:  # the caller stopped early: drop what is left
            if own or requested() is not None:
                end_pool(pool)
            else:
                for future in futures:
                    future.cancel()
            raise
        except BaseException:
            end_pool(pool)
            raise
    if own:
        pool.shutdown()


def connect_dask(scheduler: Any) -> Any:
    """A `distributed.Client` for an address ('tcp://host:8786'), a `LocalCluster` or an
    existing client (returned as is); an unreachable scheduler is a BerryError."""
    try:
        from distributed import Client
    except ImportError:
        raise BerryError("--scheduler needs Dask: pip install 'berry-edge[dask]'") from None
    if isinstance(scheduler, Client):
        return scheduler
    try:
        return Client(scheduler, timeout="5s") if isinstance(scheduler, str) else Client(
            scheduler)
    except (OSError, TimeoutError, ValueError) as exc:
        raise BerryError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from None


def run_dask(fn: Callable, tasks: Sequence[Task], scheduler: Any
             ) -> Iterator[tuple[int, Any]]:
    """The same on a Dask distributed cluster: `scheduler` is an address
    ('tcp://host:8786') or an existing `distributed.Client` / `LocalCluster`."""
    own = isinstance(scheduler, str)
    client = connect_dask(scheduler)
    from distributed import as_completed as dask_completed

    try:
        futures = [client.submit(fn, *task, pure=False) for task in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        for future in dask_completed(futures):
            yield index[future.key], future.result()
    finally:
        if own:
            client.close()


def run_tasks(fn: Callable, tasks: Sequence[Task], workers: int | None = None,
              scheduler: Any = None, pool: ProcessPoolExecutor | None = None
              ) -> Iterator[tuple[int, Any]]:
    if scheduler is not None:
        return run_dask(fn, tasks, scheduler)
    return run_local(fn, tasks, workers, pool)
