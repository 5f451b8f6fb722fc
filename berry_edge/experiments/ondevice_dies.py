"""`berry-edge learn --dies K`: the main job on K dies side by side, and its table over them.

One die is not evidence: per-die results swing by tens of points. Each die d of
die .. die + K - 1 is its own UAV and its own learning run (a complete single-die run
directory DIR/die-d: config, metrics, checkpoint, policy, report), run on the local process
pool (`berry_edge.experiments.backends`), so a killed job resumes die by die: finished dies
keep their report, interrupted ones continue from their checkpoint, bit for bit.

The table (DIR/report.json, DIR/table.txt) has one row per die (offline BERRY and on-device
on that die's report missions, the same missions for both, and their paired difference with
its 95 % interval) and the mean over the dies with the spread (standard deviation over dies,
min, max) and the number of dies made significantly worse or better. DIR/learning.png shows
the per-die mean and spread of the learning missions' success over the steps.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tqdm import tqdm

from berry_edge.blas import available_cores
from berry_edge.errors import BerryError
from berry_edge.experiments.backends import process_pool, run_dask, run_local
from berry_edge.experiments.ondevice import REPORT_FILE, TABLE_FILE, LearnJob, checked, learn
from berry_edge.rl.config import LEARN_RUN, LearnConfig
from berry_edge.rl.plots import plot_on_device_dies
from berry_edge.runio import (
    CONFIG_FILE,
    STATE_FILE,
    RunDir,
    write_bytes_atomic,
    write_text_atomic,
)
from berry_edge.stats import mean_interval

MODES = ("offline_berry", "on_device_berry", "baseline")


def die_dir(out_dir: Path, die: int) -> Path:
    return out_dir / f"die-{die}"


def die_configs(cfg: LearnConfig) -> list[LearnConfig]:
    """The single-die config of each die of the job."""
    return [cfg.on_die(cfg.device.die + k) for k in range(cfg.dies)]


def learn_one_die(job: LearnJob | LearnConfig, out_dir: str) -> dict[str, Any]:
    """One die's run (a pool task of a checked job; a cluster task's config is checked
    where it runs, with the files shipped there): its report if it finished, else
    continued from its checkpoint or started afresh. The table's evaluations run inline in
    this process."""
    out = Path(out_dir)
    if (out / REPORT_FILE).is_file():
        return json.loads((out / REPORT_FILE).read_text())
    resume = (out / CONFIG_FILE).is_file() and (out / STATE_FILE).is_file()
    out.mkdir(parents=True, exist_ok=True)
    return learn(job, out, resume=resume, progress=False, workers=1)


def resumable_files(run_dir: Path) -> dict[str, bytes]:
    """What a cluster task needs of a run directory to continue it, by path inside it: its
    files if it holds a checkpoint, else nothing (the run starts afresh, as locally)."""
    if not (run_dir / STATE_FILE).is_file():
        return {}
    return {p.relative_to(run_dir).as_posix(): p.read_bytes()
            for p in sorted(run_dir.rglob("*")) if p.is_file()}


def learn_remote(cfg: LearnConfig, name: str, files: dict[str, bytes]) -> dict[str, bytes]:
    """`learn_one_die` as a cluster task: the run directory travels as content (what the
    client holds of it, and back the finished run's files, by path inside it), so no path of
    the client needs to exist on the worker. `name` is the directory's name on the client:
    the files hold it (learning.png's title)."""
    with tempfile.TemporaryDirectory(prefix="berry-edge-learn-") as tmp:
        out = Path(tmp) / name
        write_run_files(out, files)
        learn_one_die(cfg, str(out))
        return {p.relative_to(out).as_posix(): p.read_bytes()
                for p in sorted(out.rglob("*")) if p.is_file()}


def write_run_files(run_dir: Path, files: dict[str, bytes]) -> None:
    """A run's files written into `run_dir`, each atomically and report.json last: its
    presence marks the run finished."""
    for name, content in sorted(files.items(), key=lambda f: f[0] == REPORT_FILE):
        (run_dir / name).parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(run_dir / name, content)


def learn_dies(job: LearnJob | LearnConfig, out_dir: Path, resume: bool = False,
               workers: int | None = None, progress: bool = True,
               scheduler: Any = None) -> dict[str, Any]:
    """Learns on dies D .. D + cfg.dies - 1 (D: cfg.device.die) on `workers` processes, or
    as one task per die on the Dask cluster `scheduler` (each die's files written into
    DIR/die-D as it finishes: the same layout and files as locally), and writes the table
    over them.
    A config is checked first (`ondevice.check_inputs`); a job was. `resume` continues a
    job started with its config in `out_dir` (the job's directory holds its config, each
    die's its checkpoint)."""
    job = checked(job)
    cfg, run_dir = job.cfg, RunDir(out_dir, LEARN_RUN)
    if resume:
        if (out_dir / REPORT_FILE).is_file():
            raise BerryError(f"{out_dir} has already finished ({REPORT_FILE} is there)")
        run_dir.check_resumable(cfg, checkpoint=False)
    else:
        run_dir.start(cfg, {})
    jobs = [job.on_die(c.device.die) for c in die_configs(cfg)]
    reports: list[Any] = [None] * len(jobs)
    try:
        with tqdm(total=len(jobs), disable=not progress, unit="die",
                  desc=f"learn {cfg.device.chip} {cfg.device.vdd_rel:g} Vmin, "
                       f"{cfg.dies} dies") as bar:
            for i, report in _run_dies(jobs, out_dir, workers, scheduler):
                reports[i] = report
                bar.update()
    except KeyboardInterrupt:
        raise run_dir.interrupted() from None
    report = dies_table(cfg, reports)
    write_text_atomic(out_dir / TABLE_FILE, format_dies_table(report) + "\n")
    mean = report["mean"]
    plot_on_device_dies(out_dir, [die_dir(out_dir, j.cfg.device.die) for j in jobs],
                        cfg.steps, {
                            "offline, report missions (mean)":
                                mean["offline_berry"]["mean"] / 100,
                            "on-device, report missions (mean)":
                                mean["on_device_berry"]["mean"] / 100})
    write_text_atomic(out_dir / REPORT_FILE, json.dumps(report, indent=2) + "\n")  # last: done
    return report


def _run_dies(jobs: list[LearnJob], out_dir: Path, workers: int | None,
              scheduler: Any) -> Iterator[tuple[int, dict[str, Any]]]:
    """(die index, report) as the dies finish: locally on a process pool, or on the cluster
    for the dies without a report yet (a finished die is read back, never sent; its
    config is checked on the worker, which resolves the files shipped to it)."""
    if scheduler is None:
        tasks = [(j, str(die_dir(out_dir, j.cfg.device.die))) for j in jobs]
        pool = (process_pool(min(workers or available_cores(), len(tasks)))
                if len(tasks) > 1 else None)
        try:
            yield from run_local(learn_one_die, tasks, 1, pool)
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
        return
    todo = []
    for i, j in enumerate(jobs):
        report_file = die_dir(out_dir, j.cfg.device.die) / REPORT_FILE
        if report_file.is_file():
            yield i, json.loads(report_file.read_text())
        else:
            todo.append(i)
    dirs = [die_dir(out_dir, jobs[i].cfg.device.die) for i in todo]
    tasks = [(jobs[i].cfg, d.name, resumable_files(d)) for i, d in zip(todo, dirs, strict=True)]
    for k, files in run_dask(learn_remote, tasks, scheduler):
        write_run_files(dirs[k], files)
        yield todo[k], json.loads(files[REPORT_FILE])


def _success(report: dict[str, Any], mode: str) -> float:
    return next(r["success_rate_percent"] for r in report["rows"] if r["mode"] == mode)


def dies_table(cfg: LearnConfig, reports: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-die rows and the mean over the dies with the spread."""
    dies = []
    for r in reports:
        paired = r["on_device_vs_offline"]
        low, high = (paired["diff_points"] - paired["ci95_points"],
                     paired["diff_points"] + paired["ci95_points"])
        dies.append({"die": r["die"], **{m: _success(r, m) for m in MODES},
                     "diff_points": paired["diff_points"], "ci95_points": paired["ci95_points"],
                     "verdict": "worse" if high < 0 else "better" if low > 0 else "same",
                     "deployed_window": (r["guard"]["deployed"]["start_step"]
                                         if r.get("guard") and r["guard"]["deployed"] else None),
                     "learning_wall_time_s": r["learning_wall_time_s"]})
    mean = {}
    for key in (*MODES, "diff_points"):
        values = [d[key] for d in dies]
        over = mean_interval(values)  # the dies as independent draws
        mean[key] = {"mean": round(over.mean, 1), "std": round(over.sd, 1),
                     "ci95": round(over.half_width, 1),
                     "min": float(min(values)), "max": float(max(values))}
    device = cfg.device  # named by the keys the single-die report has (`on_device_table`)
    return {"chip": reports[0]["chip"], "vdd_rel": device.vdd_rel, "uav": cfg.uav,
            "world": cfg.world, "eval_missions": cfg.eval_episodes,
            "unsigned_activations": device.unsigned_activations,
            "write_verify": device.write_verify, "remap_activations": device.remap_activations,
            "guard_window": cfg.guard_window, "lr": cfg.lr, "steps": cfg.steps,
            "dies": dies, "mean": mean,
            "dies_worse": sum(d["verdict"] == "worse" for d in dies),
            "dies_better": sum(d["verdict"] == "better" for d in dies)}


def format_dies_table(report: dict[str, Any]) -> str:
    heads = ["die", "offline %", "on-device %", "diff (95 % CI)", "verdict", "baseline 1V %"]
    cells = [[str(d["die"]), f"{d['offline_berry']:.1f}", f"{d['on_device_berry']:.1f}",
              f"{d['diff_points']:+.1f} +- {d['ci95_points']:.1f}", d["verdict"],
              f"{d['baseline']:.1f}"] for d in report["dies"]]
    m = report["mean"]
    cells.append(["mean", f"{m['offline_berry']['mean']:.1f}",
                  f"{m['on_device_berry']['mean']:.1f}",
                  f"{m['diff_points']['mean']:+.1f} +- {m['diff_points']['ci95']:.1f}",
                  f"{report['dies_worse']} worse, {report['dies_better']} better",
                  f"{m['baseline']['mean']:.1f}"])
    cells.append(["std", f"{m['offline_berry']['std']:.1f}",
                  f"{m['on_device_berry']['std']:.1f}", f"{m['diff_points']['std']:.1f}", "",
                  f"{m['baseline']['std']:.1f}"])
    widths = [max(len(h), *(len(row[i]) for row in cells)) for i, h in enumerate(heads)]
    line = "  ".join(h.ljust(w) for h, w in zip(heads, widths, strict=True))
    out = [line, "-" * len(line)]
    out += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    out.append("diff: on-device minus offline on the same missions (paired); the mean row's "
               "interval is over dies; verdict: the paired 95 % interval excludes 0")
    return "\n".join(out)
