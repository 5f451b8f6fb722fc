"""Where evaluation tasks run: processes on this machine (default) or a Dask cluster.

Both run the same pure function `run_task(case, map_index)` on the same arguments, so the
results are identical whichever runs them; only the wall time differs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import multiprocessing as mp
import os
import signal
import tempfile
import time
import weakref
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import yaml

from berry_edge.blas import available_cores, one_blas_thread
from berry_edge.errors import BerryError, ClusterError
from berry_edge.interrupts import on_leave, requested
from berry_edge.resources import shipped_files
from berry_edge.runio import write_bytes_atomic

Task = tuple[Any, ...]
"""A task's arguments: (case, map index) for most, whatever `fn` takes."""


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


POLL_S = 1.0
"""How often a Dask run with nothing finished looks at its scheduler and workers."""
WORKERLESS_S = 60.0
"""How long a Dask run waits for a worker (at connect, or after the last one left) before
it stops with one line: a cluster without workers never finishes a task."""
PATH_FIELDS = ("policy", "chip", "world", "uav", "init_from", "baseline")
"""The fields of a task's inputs (`Case`, `LearnConfig`, anything holding them) that name a
data file: sent to the workers as content."""
SHIPPED_DIR = Path(tempfile.gettempdir()) / "berry-edge-shipped"
"""Where a worker keeps the files a client sent, by content digest."""

_checked: weakref.WeakSet = weakref.WeakSet()


def connect_dask(scheduler: Any) -> Any:
    """A `distributed.Client` for an address ('tcp://host:8786'), a `LocalCluster` or an
    existing client (returned as is), whose workers run this berry-edge (`check_workers`);
    an unreachable scheduler is a BerryError."""
    try:
        from distributed import Client
    except ImportError:
        raise BerryError("--scheduler needs Dask: pip install 'berry-edge[dask]'") from None
    if isinstance(scheduler, Client):
        client = scheduler
    else:
        try:
            client = (Client(scheduler, timeout="5s") if isinstance(scheduler, str)
                      else Client(scheduler))
        except (OSError, TimeoutError, ValueError) as exc:
            raise BerryError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from None
    if client not in _checked:
        try:
            check_workers(client)
        except BaseException:
            if client is not scheduler:
                close_dask(client)
            raise
        _checked.add(client)
    return client


def scheduler_address(client: Any) -> str:
    return str(getattr(client.scheduler, "address", client.scheduler))


def check_workers(client: Any) -> None:
    """The scheduler and every worker run the client's berry-edge (the same version and
    code, `dask_probe`), else a ClusterError naming those that differ; no worker within `wait_s`: a
    ClusterError too (a run without workers would wait forever)."""
    import cloudpickle

    from berry_edge.experiments import dask_probe

    address = scheduler_address(client)
    try:
        client.wait_for_workers(1, timeout=WORKERLESS_S)
    except TimeoutError:
        raise ClusterError(f"no Dask worker joined the scheduler {address} in "
                           f"{WORKERLESS_S:g} s "
                           "(start workers: docs/cluster.md)") from None
    cloudpickle.register_pickle_by_value(dask_probe)
    try:
        theirs = {"the scheduler": client.run_on_scheduler(dask_probe.installation),
                  **client.run(dask_probe.installation, on_error="return")}
    finally:
        cloudpickle.unregister_pickle_by_value(dask_probe)
    mine = dask_probe.installation()
    bad = {where: str(found) for where, found in theirs.items() if found != mine}
    if bad:
        names = "; ".join(f"{w}: {found}" for w, found in bad.items())
        raise ClusterError(f"{len(bad)} of {len(theirs)} Dask processes of {address} (the "
                           f"scheduler and each worker) do not run this {mine}: {names} "
                           "(install the same berry-edge everywhere and restart them: "
                           "docs/cluster.md)")


def _file_content(text: str) -> tuple[str, dict[str, bytes]]:
    """A data file's content (and, for a chip profile, its frozen map beside it) and their
    digest: the same bytes give the same directory on a worker."""
    path = Path(text).expanduser()
    files = {path.name: path.read_bytes()}
    if path.suffix == ".yaml":
        try:
            frozen = (yaml.safe_load(files[path.name]) or {}).get("frozen_map")
        except (yaml.YAMLError, AttributeError):
            frozen = None  # not a chip profile; the task names the problem if it matters
        if isinstance(frozen, str):
            if Path(frozen).is_absolute() or ".." in Path(frozen).parts:
                raise BerryError(f"with --scheduler, the frozen map of chip {text!r} must sit "
                                 f"in the profile's directory, got {frozen!r}")
            files[frozen] = (path.parent / frozen).read_bytes()
    digest = hashlib.sha256()
    for name, content in sorted(files.items()):
        digest.update(name.encode() + b"\0" + hashlib.sha256(content).digest())
    return digest.hexdigest()[:24], files


def _path_texts(value: Any) -> Iterator[str]:
    """The texts in `value` (a task's inputs) that name a data file by path, not a bundled
    name (the rule of `berry_edge.resources.resolve`)."""
    if isinstance(value, tuple | list):
        for item in value:
            yield from _path_texts(item)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for field in dataclasses.fields(value):
            item = getattr(value, field.name)
            if (field.name in PATH_FIELDS and isinstance(item, str)
                    and (item.endswith((".yaml", ".npz")) or Path(item).parent != Path("."))):
                yield item
            elif not isinstance(item, str):
                yield from _path_texts(item)


def shipment(tasks: Sequence[Task]) -> dict[str, tuple[str, dict[str, bytes]]]:
    """The content of every data file the tasks name by path, by the text that names it:
    what the workers need instead of the client's paths."""
    return {text: _file_content(text) for text in dict.fromkeys(_path_texts(list(tasks)))}


def _unpack(files: dict[str, tuple[str, dict[str, bytes]]]) -> dict[str, Path]:
    """The shipped files written under SHIPPED_DIR/<digest>/ (once per content; atomically,
    dated in the past so `filecache` parses each once) -> their local paths."""
    local = {}
    for text, (digest, contents) in files.items():
        where = SHIPPED_DIR / digest
        for name, content in contents.items():
            target = where / name
            if not target.is_file():
                target.parent.mkdir(parents=True, exist_ok=True)
                write_bytes_atomic(target, content)
                os.utime(target, (0, 0))
        local[text] = where / Path(text).name
    return local


def on_worker(fn: Callable, files: dict[str, tuple[str, dict[str, bytes]]], *args: Any) -> Any:
    """`fn(*args)` as a Dask task: one numba and one BLAS thread (a worker's task threads
    share its cores), the client's data files in place of its paths."""
    import numba

    numba.set_num_threads(1)
    with one_blas_thread(), shipped_files(_unpack(files)):
        return fn(*args)


KEPT = "; the tasks finished so far are kept"
"""How a ClusterError of a lost cluster ends: true of the commands that store each task's
result (sweep, reproduce, learn --dies); one that stores nothing replaces it."""


def _lost(client: Any, address: str) -> ClusterError:
    return ClusterError(f"lost the Dask scheduler {address} (status {client.status}){KEPT}")


def run_dask(fn: Callable, tasks: Sequence[Task], scheduler: Any
             ) -> Iterator[tuple[int, Any]]:
    """The same on a Dask distributed cluster: `scheduler` is an address
    ('tcp://host:8786') or an existing `distributed.Client` / `LocalCluster`. Tasks are
    submitted at once and their results gathered in batches as they finish. A lost
    scheduler, or no worker for WORKERLESS_S, is a ClusterError."""
    own = not _is_client(scheduler)
    client = connect_dask(scheduler)
    from distributed import as_completed as dask_completed

    address = scheduler_address(client)
    futures: list[Any] = []
    try:
        if not tasks:
            return
        # a task of its own, not scattered data: lost with a worker, it is computed again
        files = client.submit(dict, shipment(tasks), pure=False)
        n = len(tasks)
        futures = client.map(on_worker, [fn] * n, [files] * n, *zip(*tasks, strict=True),
                             pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        pending = dask_completed(futures)
        idle, workerless = time.monotonic(), None
        while not pending.is_empty():
            batch = pending.next_batch(block=False)
            if not batch:
                time.sleep(0.01)
                if time.monotonic() - idle >= POLL_S:
                    idle = time.monotonic()
                    workerless = _watch(client, address, workerless)
                continue
            if any(f.cancelled() for f in batch) or client.status != "running":
                raise _lost(client, address)
            try:
                results = client.gather(batch)
            except ImportError as exc:
                raise ClusterError(f"a Dask worker of {address} cannot run the task: "
                                   f"{exc}") from None
            except (CancelledError, OSError, TimeoutError):
                if any(f.cancelled() for f in batch) or not _answers(client):
                    raise _lost(client, address) from None
                raise
            idle, workerless = time.monotonic(), None
            for future, result in zip(batch, results, strict=True):
                yield index[future.key], result
    finally:
        if client.status == "running":
            client.cancel(futures)
        if own:
            close_dask(client)


def close_dask(client: Any) -> None:
    """Closes a client; after a lost scheduler, without the traceback distributed logs when
    closing cancels its reconnection (the run has said what happened in one line)."""
    if client.status in ("running", "closed"):
        client.close()
        return
    before = logging.root.manager.disable  # distributed's loggers set their own levels
    logging.disable(logging.CRITICAL)
    try:
        client.close(timeout=5)
    finally:
        logging.disable(before)


def _is_client(scheduler: Any) -> bool:
    try:
        from distributed import Client
    except ImportError:
        return False
    return isinstance(scheduler, Client)


def _answers(client: Any) -> bool:
    """Whether the scheduler still answers: a gather's connection error (a reset socket) can
    be its loss, seen before the client's status says so."""
    if client.status != "running":
        return False
    try:
        client.nthreads()
    except (OSError, TimeoutError, CancelledError):
        return False
    return client.status == "running"


def _watch(client: Any, address: str, workerless: float | None) -> float | None:
    """Raises the ClusterError of a lost scheduler, or of no worker since WORKERLESS_S;
    returns since when there is no worker (None: there are workers)."""
    if client.status != "running":
        raise _lost(client, address)
    try:
        workers = client.nthreads()
    except (OSError, TimeoutError, CancelledError):
        raise _lost(client, address) from None
    if workers:
        return None
    now = time.monotonic()
    if workerless is not None and now - workerless >= WORKERLESS_S:
        raise ClusterError(f"no Dask worker left on the scheduler {address} for "
                           f"{WORKERLESS_S:g} s{KEPT}")
    return workerless or now


def run_tasks(fn: Callable, tasks: Sequence[Task], workers: int | None = None,
              scheduler: Any = None, pool: ProcessPoolExecutor | None = None
              ) -> Iterator[tuple[int, Any]]:
    if scheduler is not None:
        return run_dask(fn, tasks, scheduler)
    return run_local(fn, tasks, workers, pool)
