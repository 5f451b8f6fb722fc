"""The makespan of `berry-edge reproduce all` at the paper's budget on W workers, from
measured task durations, the task graph and list scheduling.

    python benchmarks/makespan.py [--samples 3] [--learn-samples 1] [--seed 0]
        [--workers 1 2 16 64] [--runs results/paper/runs]
        [--invocations results/paper/invocations.csv] [--dispatch-rate TASKS_PER_S]

Durations are CPU seconds of one process with one numba and one BLAS thread, as a worker
runs a task: the time a task takes on a core of its own, which a loaded machine changes
little, unlike the wall time. Measured in this process:

- evaluation tasks: for every distinct case of the plan, `--samples` seeded maps of it,
  after one more map of it as a warm-up (a long-lived worker has parsed its files before);
  every map of the case is given the mean;
- learning runs: `--learn-samples` seeded dies of each kind of run (its config but the die),
  the learning (`learn_on_device`) and the evaluation it reports (`on_device_table`, three
  policies on the die) timed apart; every run of the kind is given the kind's means.

The graph: a learning run is two nodes, its learning and then its report's evaluation,
which waits for the learned policy (reproduce runs both in one task, on one worker, which
the schedule gives it too: the report becomes ready as its learning's worker frees); an
evaluation task is a node without predecessors. Two schedules over W workers: list
scheduling by the longest path to the end (each free worker takes the ready node with the
longest chain left; for independent nodes this is LPT), and reproduce's own order
(learning runs first, then the evaluation tasks as planned). Both are set against the lower
bound max(work / W, the longest chain): the longest chain is the part no number of workers
shortens.

A run of the recorded output directory (`--runs`, `--invocations`) is the sanity check: the
learning wall times its runs recorded beside those measured here, and its wall time over its
invocations against the estimate for its workers. `--dispatch-rate`: the tasks per second
the client and scheduler handle (`bench_dask_gather.py`), a bound of its own on a cluster.
"""

from __future__ import annotations

import argparse
import csv
import heapq
import json
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np

from berry_edge.blas import one_blas_thread
from berry_edge.experiments.evaluate import Case, run_task
from berry_edge.experiments.learning import learn_on_device
from berry_edge.experiments.ondevice import check_inputs, on_device_table
from berry_edge.experiments.reproduce import TABLES, Budget, Policies, plan_tables, planned_tasks
from berry_edge.experiments.reproduce.runner import LearnTask, Task, learn_id
from berry_edge.rl.config import LearnConfig


@dataclass(frozen=True)
class Node:
    """One unit of the schedule: `seconds` of one worker, after `after` (a node index)."""

    name: str
    seconds: float
    after: int | None = None


def cpu_seconds(fn: Callable[..., Any], *args: Any) -> tuple[float, Any]:
    """`fn(*args)`'s CPU time (this process, all threads) and its result."""
    started = time.process_time()
    result = fn(*args)
    return time.process_time() - started, result


def case_seconds(cases: dict[Case, list[int]], samples: int, rng: np.random.Generator
                 ) -> dict[Case, float]:
    """Mean CPU seconds of an evaluation task of each case, over `samples` of its maps."""
    out = {}
    for i, (case, maps) in enumerate(cases.items()):
        picked = rng.choice(maps, size=min(samples + 1, len(maps)), replace=False)
        run_task(case, int(picked[0]))  # the case's files parsed, as on a busy worker
        times = [cpu_seconds(run_task, case, int(k))[0] for k in picked[1:]]
        out[case] = statistics.fmean(times)
        print(f"\r  timed {i + 1} of {len(cases)} cases", end="", flush=True)
    print()
    return out


def kind_of(cfg: LearnConfig) -> str:
    """A learning run's kind: its steps, voltage and guard, all that the plan's learning
    runs differ in but the die."""
    guarded = f", guard window {cfg.guard_window}" if cfg.guard_window else ""
    return f"{cfg.steps} steps at {cfg.device.vdd_rel:g} Vmin{guarded}"


def learn_seconds(cfg: LearnConfig) -> tuple[float, float, float]:
    """One learning run's (learning, report evaluation) CPU seconds and its learning's
    wall time."""
    chip = check_inputs(cfg).chip
    with tempfile.TemporaryDirectory(prefix="makespan-") as tmp:
        learn_s, learned = cpu_seconds(learn_on_device, cfg, chip, Path(tmp), False, False)
        report_s, _ = cpu_seconds(on_device_table, cfg, chip, learned.path, learned.counters,
                                  False, 1)
    return learn_s, report_s, learned.wall_time_s


def recorded_learning(runs: Path, cfgs: Sequence[LearnConfig]) -> dict[str, list[float]]:
    """The learning wall times the runs of `cfgs` recorded under `runs`, by kind."""
    out = defaultdict(list)
    for cfg in cfgs:
        report = runs / learn_id(cfg) / "report.json"
        if report.is_file():
            out[kind_of(cfg)].append(json.loads(report.read_text())["learning_wall_time_s"])
    return out


def graph(tasks: Sequence[Task], per_case: dict[Case, float],
          per_kind: dict[str, tuple[float, float]]) -> list[Node]:
    """The nodes in reproduce's order: learning runs (each its learning, then its report's
    evaluation), then the evaluation tasks."""
    nodes = []
    for spec, index in tasks:
        if isinstance(spec, LearnTask):
            learn_s, report_s = per_kind[kind_of(spec.cfg)]
            name = f"{kind_of(spec.cfg)}, die {index}"
            nodes.append(Node(f"learning {name}", learn_s))
            nodes.append(Node(f"report of {name}", report_s, after=len(nodes) - 1))
    nodes += [Node(f"map {index} of a case", per_case[spec]) for spec, index in tasks
              if not isinstance(spec, LearnTask)]
    return nodes


def chain_seconds(nodes: Sequence[Node]) -> list[float]:
    """Each node's longest path to the end, itself included (`after` points backwards)."""
    rest = [n.seconds for n in nodes]
    for i in reversed(range(len(nodes))):
        if nodes[i].after is not None:
            j = nodes[i].after
            rest[j] = max(rest[j], nodes[j].seconds + rest[i])
    return rest


def list_schedule(nodes: Sequence[Node], workers: int, priority: Sequence[float]) -> float:
    """The makespan of list scheduling on `workers` identical workers: whenever workers are
    free, they take the ready nodes of the highest `priority` (earlier nodes first among
    equals)."""
    waiting = defaultdict(list)
    ready: list[tuple[float, int]] = []
    for i, n in enumerate(nodes):
        if n.after is None:
            ready.append((-priority[i], i))
        else:
            waiting[n.after].append(i)
    heapq.heapify(ready)
    running: list[tuple[float, int]] = []
    now, free = 0.0, workers
    while ready or running:
        while free and ready:
            _, i = heapq.heappop(ready)
            heapq.heappush(running, (now + nodes[i].seconds, i))
            free -= 1
        now, i = heapq.heappop(running)
        free += 1
        for j in waiting.pop(i, []):
            heapq.heappush(ready, (-priority[j], j))
    return now


def committed_run(invocations: Path) -> tuple[float, set[str], int] | None:
    """The recorded run's wall time summed over its invocations, their worker counts and
    their number."""
    if not invocations.is_file():
        return None
    with invocations.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return (sum(float(r["wall_time_s"]) for r in rows), {r["workers"] for r in rows},
            len(rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=3, help="maps timed per case")
    parser.add_argument("--learn-samples", type=int, default=1,
                        help="learning runs timed per kind")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 16, 64])
    parser.add_argument("--runs", type=Path, default=Path("results/paper/runs"),
                        help="learning runs of a recorded reproduce run")
    parser.add_argument("--invocations", type=Path,
                        default=Path("results/paper/invocations.csv"))
    parser.add_argument("--dispatch-rate", type=float, metavar="TASKS_PER_S",
                        help="tasks per second the client and scheduler handle")
    args = parser.parse_args()
    numba.set_num_threads(1)
    rng = np.random.default_rng(args.seed)

    budget = Budget()
    budgets, plans = plan_tables(list(TABLES), budget, Policies())
    tasks = list(planned_tasks(budgets, plans, Path("results/paper")).values())
    cases: dict[Case, list[int]] = defaultdict(list)
    for spec, index in tasks:
        if not isinstance(spec, LearnTask):
            cases[spec].append(index)
    cfgs = [spec.cfg for spec, _ in tasks if isinstance(spec, LearnTask)]
    kinds: dict[str, list[LearnConfig]] = defaultdict(list)
    for cfg in cfgs:
        kinds[kind_of(cfg)].append(cfg)
    print(f"{budget.label}\n{len(tasks)} tasks: {len(cfgs)} learning runs, "
          f"{len(tasks) - len(cfgs)} evaluation tasks of {len(cases)} cases")

    with one_blas_thread():
        run_task(next(iter(cases)), 0)  # numba's kernels loaded, not timed
        per_case = case_seconds(cases, args.samples, rng)
        per_kind, learn_wall = {}, {}
        for kind, members in kinds.items():
            picked = rng.choice(len(members), size=min(args.learn_samples, len(members)),
                                replace=False)
            timed = [learn_seconds(members[int(i)]) for i in picked]
            per_kind[kind] = (statistics.fmean(t[0] for t in timed),
                              statistics.fmean(t[1] for t in timed))
            learn_wall[kind] = statistics.fmean(t[2] for t in timed)

    print("\nevaluation tasks by table (a case shared by tables counted at its first):")
    seen: set[Case] = set()
    for name, plan in plans.items():
        mine = [c for c in plan.cases.values() if c not in seen]
        seen.update(mine)
        n = sum(len(cases[c]) for c in mine)
        work = sum(per_case[c] * len(cases[c]) for c in mine)
        if n:
            print(f"  {name:<12} {len(mine):>3} cases {n:>6} tasks  {1000 * work / n:6.1f} "
                  f"CPU-ms per task  {work:7.0f} CPU-s")
    recorded = recorded_learning(args.runs, cfgs)
    print("learning runs by kind (CPU s; the recorded run's learning wall time where "
          f"{args.runs} has it):")
    for kind, members in kinds.items():
        learn_s, report_s = per_kind[kind]
        past = recorded.get(kind)
        then = (f"; recorded learning {statistics.fmean(past):.1f} s wall (mean of "
                f"{len(past)})" if past else "")
        print(f"  {kind:<42} x{len(members):>2}: learning {learn_s:6.1f} (wall "
              f"{learn_wall[kind]:.1f} here), report {report_s:5.1f}{then}")

    nodes = graph(tasks, per_case, per_kind)
    rest = chain_seconds(nodes)
    work, chain = sum(n.seconds for n in nodes), max(rest)
    head = rest.index(chain)
    tail = next(n for n in nodes if n.after == head)
    print(f"\nwork {work:.0f} CPU-s; the longest chain {chain:.1f} s: {nodes[head].name} "
          f"({nodes[head].seconds:.1f} s), then its report ({tail.seconds:.1f} s)")
    order = [-float(i) for i in range(len(nodes))]  # reproduce's: first planned, first run
    own = "reproduce's order"
    print(f"{'workers':>7}  {'longest path first':>18}  {own:>17}  {'lower bound':>11}"
          + ("  dispatch bound" if args.dispatch_rate else ""))
    estimates = {}
    for w in args.workers:
        estimates[w] = list_schedule(nodes, w, rest)
        line = (f"{w:>7}  {estimates[w]:>16.0f} s  {list_schedule(nodes, w, order):>15.0f} s"
                f"  {max(work / w, chain):>9.0f} s")
        if args.dispatch_rate:
            line += f"  {len(tasks) / args.dispatch_rate:>12.0f} s"
        print(line)
    past_run = committed_run(args.invocations)
    if past_run is not None:
        wall, workers, n = past_run
        if len(workers) == 1 and int(next(iter(workers))) in estimates:
            w = int(next(iter(workers)))
            print(f"\nrecorded run ({args.invocations}): {wall:.0f} s on {w} workers over {n} "
                  f"invocations; the estimate for {w} workers is {estimates[w]:.0f} s, "
                  f"{estimates[w] / wall - 1:+.0%}")
        else:
            print(f"\nrecorded run: {wall:.0f} s on workers {sorted(workers)}")


if __name__ == "__main__":
    main()
