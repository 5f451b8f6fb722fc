"""Gathering results from a Dask cluster: one `result()` per task against `run_dask`'s bulk
path (`client.map`, batches from `as_completed`, one `gather` per batch).

No-op tasks (`max(spec, index)`), so the figure is the per-task overhead of the client and
the scheduler, the cap on a cluster's throughput when tasks are short. Start a cluster
first (docs/cluster.md), then

    python benchmarks/bench_dask_gather.py tcp://127.0.0.1:8786 --tasks 2000
"""

from __future__ import annotations

import argparse
import time

from distributed import Client, as_completed

from berry_edge.experiments.backends import run_dask


def one_at_a_time(client: Client, n: int) -> float:
    """The gathering before issue 27: a submit per task, a result() per finished task."""
    start = time.perf_counter()
    futures = [client.submit(max, i, i, pure=False) for i in range(n)]
    index = {f.key: i for i, f in enumerate(futures)}
    for future in as_completed(futures):
        index[future.key] = future.result()
    return n / (time.perf_counter() - start)


def bulk(client: Client, n: int) -> float:
    start = time.perf_counter()
    for _ in run_dask(max, [(i, i) for i in range(n)], client):
        pass
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scheduler")
    parser.add_argument("--tasks", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with Client(args.scheduler) as client:
        bulk(client, 50)  # connect, check the workers, warm both paths
        one_at_a_time(client, 50)
        for _ in range(args.repeats):
            old, new = one_at_a_time(client, args.tasks), bulk(client, args.tasks)
            print(f"{args.tasks} no-op tasks: one result() at a time {old:.0f} tasks/s, "
                  f"bulk {new:.0f} tasks/s ({new / old:.2f}x)")


if __name__ == "__main__":
    main()
