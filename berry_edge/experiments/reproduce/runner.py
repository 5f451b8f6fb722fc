"""The tasks of a `reproduce` run, on disk one file each, run once.

An evaluation task is one (case, map) pair of `experiments.evaluate.run_task`, stored like a
sweep's (DIR/tasks/<sweep task id>.json), so tables that share a case share its tasks. A
learning task is one die's on-device run (`experiments.ondevice.learn`) in DIR/runs/<id>/,
which checkpoints as it learns; its report and learning curve land in DIR/tasks/<id>.json
(then the checkpoint is deleted; the run directory keeps the learned policy and metrics).
A killed run re-run with the same command skips the finished tasks, resumes the learning
runs from their checkpoints and reaches the same numbers bit for bit. On a Dask cluster the
learning runs are tasks too, submitted with the evaluation tasks; a learning run's directory
travels as content, so one cut short on the cluster starts again from what the client holds.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from tqdm import tqdm

from berry_edge.experiments.backends import process_pool, run_tasks
from berry_edge.experiments.evaluate import Case, run_task
from berry_edge.experiments.ondevice import REPORT_FILE, learn
from berry_edge.experiments.ondevice_dies import learn_remote, resumable_files, write_run_files
from berry_edge.experiments.sweep import task_id
from berry_edge.rl.config import LearnConfig
from berry_edge.runio import METRICS_FILE, STATE_FILE, atomic_path, prepare_run_dir, write_csv

TASKS_DIR, RUNS_DIR = "tasks", "runs"
INVOCATIONS_FILE = "invocations.csv"
"""One row per invocation of the same output directory: a run killed and re-run adds up."""
LEARN_STEP_COST = 0.07
"""A learning step's wall time in evaluation missions (measured: 6,000 steps take about as
long as 420 missions flown two per map), for the progress bar's ETA."""


@dataclass(frozen=True)
class LearnTask:
    """One die's on-device learning run and its final table."""

    cfg: LearnConfig
    run_dir: str


Task = tuple[Case | LearnTask, int]


ADDED_LEARN_FIELDS = {"steer_masters": 0.0}
"""LearnConfig fields added after reproduce's first runs: left out of a learning task's id
at these defaults, so a stored task keeps its id."""


def learn_id(cfg: LearnConfig) -> str:
    fields = cfg.to_dict()
    for name, default in ADDED_LEARN_FIELDS.items():
        if fields[name] == default:
            del fields[name]
    blob = json.dumps(fields, sort_keys=True)
    return "learn-" + hashlib.sha256(blob.encode()).hexdigest()[:20]


def learn_task(cfg: LearnConfig, out_dir: Path) -> Task:
    return LearnTask(cfg, str(out_dir / RUNS_DIR / learn_id(cfg))), cfg.device.die


def key_of(task: Task) -> str:
    spec, index = task
    return learn_id(spec.cfg) if isinstance(spec, LearnTask) else task_id(spec, index)


def cost_of(task: Task) -> float:
    """The task's expected wall time in missions (the progress bar's unit)."""
    spec, _ = task
    if isinstance(spec, LearnTask):
        return spec.cfg.steps * LEARN_STEP_COST + 3 * spec.cfg.eval_episodes
    return float(spec.episodes)


def run_one(spec: Case | LearnTask, index: int) -> Any:
    """A task's result (what any backend runs): the mission rows of an evaluation task, or a
    learning run's report and learning curve."""
    if isinstance(spec, Case):
        return run_task(spec, index)
    return learn_die(spec)


def run_remote(spec: Case | LearnTask, arg: Any) -> Any:
    """A task on a Dask cluster: an evaluation task's rows (`arg`: the map index), or a
    learning run's files (`arg`: what the client holds of its run directory,
    `ondevice_dies.learn_remote`), which the client writes back before it reads the result
    from them (`learn_die`)."""
    if isinstance(spec, Case):
        return run_task(spec, arg)
    return learn_remote(spec.cfg, Path(spec.run_dir).name, arg)


def remote_args(task: Task) -> tuple[Any, Any]:
    """`run_remote`'s arguments for a task: a learning run's directory goes as content."""
    spec, index = task
    if isinstance(spec, LearnTask):
        return spec, resumable_files(Path(spec.run_dir))
    return spec, index


def learn_die(task: LearnTask) -> dict[str, Any]:
    """Learns (resuming from a checkpoint if there is one) and evaluates one die."""
    out = Path(task.run_dir)
    if (out / REPORT_FILE).is_file():  # finished before its task file was written
        report = json.loads((out / REPORT_FILE).read_text())
    else:
        resume = (out / STATE_FILE).is_file()
        if not resume:  # nothing to continue: start afresh
            prepare_run_dir(out, force=True)
        report = learn(task.cfg, out, resume=resume, progress=False, workers=1)
    report.pop("learning_wall_time_s", None)  # the one number a resumed run cannot repeat
    with (out / METRICS_FILE).open() as fh:
        curve = [[int(r["env_step"]), int(r["success"])] for r in csv.DictReader(fh)]
    return {"report": report, "curve": curve}


def _record(task: Task, result: Any) -> dict[str, Any]:
    spec, index = task
    if isinstance(spec, LearnTask):
        return {"config": spec.cfg.to_dict(), "die": index, "result": result}
    return {"case": spec.to_dict(), "map": index, "rows": result}


def load_result(store: Path, task: Task) -> Any:
    record = json.loads((store / f"{key_of(task)}.json").read_text())
    return record["result"] if isinstance(task[0], LearnTask) else record["rows"]


def execute(tasks: Sequence[Task], store: Path, workers: int, client: Any = None,
            progress: bool = True) -> None:
    """Runs every task whose file is not in `store` yet, learning runs first (they are the
    long ones): on `workers` local processes, or with a `client` all of them at once on its
    Dask cluster, the learning runs' directories travelling as content (`run_remote`)."""
    store.mkdir(parents=True, exist_ok=True)
    todo = [t for t in tasks if not (store / f"{key_of(t)}.json").is_file()]
    todo.sort(key=lambda t: not isinstance(t[0], LearnTask))
    total = sum(cost_of(t) for t in tasks)
    pool = process_pool(workers) if client is None and workers > 1 and len(todo) > 1 else None
    results = (run_tasks(run_one, todo, workers, None, pool) if client is None
               else run_tasks(run_remote, [remote_args(t) for t in todo], scheduler=client))
    with tqdm(total=total, initial=total - sum(cost_of(t) for t in todo), unit="mission",
              unit_scale=True, disable=not progress, desc="reproduce",
              bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} missions [{elapsed}<{remaining}]"
              ) as bar:
        try:
            for i, result in results:
                spec = todo[i][0]
                if isinstance(spec, LearnTask) and client is not None:
                    write_run_files(Path(spec.run_dir), result)
                    result = learn_die(spec)  # read back from the files just written
                with atomic_path(store / f"{key_of(todo[i])}.json") as tmp:
                    tmp.write_text(json.dumps(_record(todo[i], result)))
                if isinstance(spec, LearnTask):  # recorded: its 20 MB checkpoint is done
                    (Path(spec.run_dir) / STATE_FILE).unlink(missing_ok=True)
                bar.update(cost_of(todo[i]))
        finally:
            if pool is not None:
                pool.shutdown(cancel_futures=True)


def finished_tasks(store: Path) -> int:
    """How many task records `store` holds."""
    if not store.is_dir():
        return 0
    return sum(1 for e in os.scandir(store) if e.name.endswith(".json"))


def record_invocation(out: Path, wall_time_s: float, tasks_run: int, workers: int,
                      command: str) -> list[dict[str, str]]:
    """Appends this invocation to out/invocations.csv; returns all its rows."""
    path = out / INVOCATIONS_FILE
    rows = []
    if path.is_file():
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
    rows.append({"finished_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
                 "wall_time_s": f"{wall_time_s:.1f}", "tasks_run": str(tasks_run),
                 "workers": str(workers), "command": command})
    write_csv(path, rows)
    return rows
