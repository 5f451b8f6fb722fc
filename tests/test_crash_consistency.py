"""Crash consistency, as a database's: `learn` and `train` killed with SIGKILL at random
moments (checkpoint writes among them) leave a run directory that either resumes to the
uninterrupted run's exact numbers (train: all but the update_ms wall times) or is refused
with one clear line (nothing to resume yet), never silently corrupt;
a write that fails (a file-size limit) is one line, exit 2 or 3, the previous checkpoint
intact.

Runs are forked from a forkserver that has imported the package once, so a relaunch costs
no interpreter start; each kill lands at a random time
(seeded) or the moment a checkpoint's temporary file appears.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import multiprocessing as mp
import os
import random
import resource
import signal
import sys
import threading
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
from conftest import EASY_WORLD

from berry_edge import cli
from berry_edge.accelerator import DeviceSpec
from berry_edge.nn.checkpoint import load_checkpoint
from berry_edge.rl.config import LearnConfig, TrainConfig

KILLS = {"learn": 28, "train": 22}
"""SIGKILLs per command (the issue asks for >= 50 in all)."""
KILLS_PER_CHAIN = 10
"""learn: kills of one run directory before it is let finish and compared."""


def learn_config(policy: str) -> LearnConfig:
    return LearnConfig(device=DeviceSpec("chip2", 0.66), init_from=policy, baseline=policy,
                       world=EASY_WORLD, steps=240, eval_episodes=2, learning_starts=64,
                       checkpoint_every_episodes=1, target_update=25)


def train_config(policy: str) -> TrainConfig:
    return TrainConfig(init_from=policy, world=EASY_WORLD, steps=400, num_envs=2,
                       learning_starts=64, eval_every=30, eval_episodes=2, checkpoint_every=3,
                       buffer_size=2000)


# -- what the forked processes run ---------------------------------------------------------

def _quiet(err_path: str) -> None:
    fd = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    # no process-shared semaphores, which a killed process would leak: tqdm's lock, and
    # numba's, which it takes unless the start method is spawn
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())
    mp.set_start_method("spawn", force=True)


def _start_learn(cfg: dict, out: str, err_path: str) -> None:
    from berry_edge.experiments.ondevice import learn
    from berry_edge.runio import prepare_run_dir

    _quiet(err_path)
    learn(LearnConfig.from_dict(cfg), prepare_run_dir(out, force=True), progress=False,
          workers=1)


def _run_cli(argv: list[str], err_path: str, file_size_limit: int | None = None) -> None:
    _quiet(err_path)
    if file_size_limit is not None:  # a full disk, as RLIMIT_FSIZE simulates it
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a failing write, not a killed process
        resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, file_size_limit))
    sys.exit(cli.main(argv))


def _start_train(cfg: dict, out: str, err_path: str) -> None:
    from berry_edge.experiments.train import train
    from berry_edge.runio import prepare_run_dir

    _quiet(err_path)
    train(TrainConfig.from_dict(cfg), prepare_run_dir(out, force=True), progress=False)


@pytest.fixture(scope="module")
def forks():
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["berry_edge.experiments.ondevice", "berry_edge.experiments.train",
                                "berry_edge.cli", "conftest", "test_crash_consistency"])
    return ctx


def launch(ctx, target, *args) -> mp.Process:
    proc = ctx.Process(target=target, args=args)
    proc.start()
    return proc


def run_to_end(ctx, target, *args) -> int:
    proc = launch(ctx, target, *args)
    proc.join(300)
    return proc.exitcode


def in_process(argv: list[str]) -> tuple[int, list[str]]:
    """Exit code and stderr lines of the CLI run here (for the quick refusals)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(argv)
    return code, [line for line in err.getvalue().splitlines() if line.strip()]


def temporaries(out: Path) -> set[Path]:
    """The checkpoint temporaries in `out`; none while a fresh start (force) has removed
    the directory to make it again."""
    try:
        return set(out.glob(".*.tmp*"))
    except FileNotFoundError:
        return set()


def kill_at_random(proc: mp.Process, out: Path, rng: random.Random, span: float) -> str:
    """SIGKILLs `proc` at a random moment within `span` seconds or, one time in two, as
    soon as a checkpoint's temporary file appears. Returns where the kill landed."""
    before = temporaries(out)
    on_write = rng.random() < 1 / 2
    deadline = time.monotonic() + (span if on_write else rng.uniform(0, span))
    while proc.is_alive() and time.monotonic() < deadline:
        if on_write and temporaries(out) - before:
            break
        time.sleep(0.0005 if on_write else 0.005)
    if not proc.is_alive():
        return "finished"
    proc.kill()
    proc.join()
    return "during a write" if temporaries(out) - before else "at random"


def params(path: Path) -> dict[str, np.ndarray]:
    return load_checkpoint(path).network.params()


def same_learn_run(a: Path, b: Path) -> bool:
    ra, rb = (json.loads((d / "report.json").read_text()) for d in (a, b))
    pa, pb = params(a / "ondevice.npz"), params(b / "ondevice.npz")
    return ((a / "metrics.csv").read_bytes() == (b / "metrics.csv").read_bytes()
            and ra["rows"] == rb["rows"]
            and all(np.array_equal(pa[k], pb[k]) for k in pa))


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:  # update_ms is a wall time
        return [{k: v for k, v in r.items() if k != "update_ms"} for r in csv.DictReader(fh)]


def same_train_run(a: Path, b: Path) -> bool:
    same_policies = all(np.array_equal(x[k], y[k]) for name in ("last.npz", "best.npz")
                        for x, y in [(params(a / name), params(b / name))] for k in x)
    return same_policies and all(_csv_rows(a / n) == _csv_rows(b / n)
                                 for n in ("metrics.csv", "eval.csv"))


COMMANDS = {  # how each command starts, resumes and is compared, and the kill window of a
    # resumed launch as a fraction of the uninterrupted run's wall time (a train launch is
    # mostly its start-up, which kills it early anyway)
    "learn": (learn_config, _start_learn, ["--workers", "1"], same_learn_run,
              ("no checkpoint yet", "not a learning run"), 1 / 3),
    "train": (train_config, _start_train, [], same_train_run,
              ("no checkpoint yet", "not a training run"), 1.0),
}


class WholeRun(NamedTuple):
    """An uninterrupted run: its directory, its wall time, and when its first checkpoint
    landed (s after launch), both measured here so the kill windows follow this machine."""

    out: Path
    span: float
    first_checkpoint: float

    def fresh_window(self, early: bool, resumed_fraction: float) -> float:
        """A fresh start's kill window: before its first checkpoint when `early`, else up
        to the first checkpoint and then as far on as a resumed launch's window goes."""
        if early:
            return self.first_checkpoint
        return self.first_checkpoint + (self.span - self.first_checkpoint) * resumed_fraction


@pytest.fixture(scope="module")
def whole_runs(forks, tiny_policy, tmp_path_factory) -> dict[str, WholeRun]:
    """Each command's uninterrupted run, timed."""
    runs = {}
    for command, (config, start, *_) in COMMANDS.items():
        whole = tmp_path_factory.mktemp(command) / "whole"
        err = str(whole.parent / "stderr.txt")
        started = time.monotonic()
        proc = launch(forks, start, config(tiny_policy).to_dict(), str(whole), err)
        first = None
        while proc.is_alive():
            if first is None and (whole / "state.npz").is_file():
                first = time.monotonic() - started
            time.sleep(0.001)
        proc.join()
        assert proc.exitcode == 0, Path(err).read_text()
        span = time.monotonic() - started
        runs[command] = WholeRun(whole, span, span if first is None else first)
    return runs


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_killed_at_random_moments_a_run_resumes_to_the_same_numbers(
        forks, tiny_policy, tmp_path, whole_runs, command):
    config, start, resume_options, same_run, refusals_say, resumed = COMMANDS[command]
    cfg = config(tiny_policy).to_dict()
    err = str(tmp_path / "stderr.txt")
    run = whole_runs[command]
    rng = random.Random(command)
    landed: dict[str, int] = {}
    resumes = refusals = chains = kills = 0
    while kills < KILLS[command]:
        chains += 1
        out = tmp_path / f"cut{chains}"
        proc = launch(forks, start, cfg, str(out), err)
        for _ in range(KILLS_PER_CHAIN):  # then the chain's last launch runs to its end
            if kills == KILLS[command]:
                break
            # a fresh start is killed early one time in two (before its first checkpoint)
            fresh = not (out / "state.npz").is_file()
            window = (run.fresh_window(rng.random() < 0.5, resumed) if fresh
                      else run.span * resumed)
            how = kill_at_random(proc, out, rng, window)
            if how == "finished":
                break
            kills += 1
            landed[how] = landed.get(how, 0) + 1
            if (out / "state.npz").is_file():
                resumes += 1
                argv = [command, "--resume", str(out), *resume_options, "--no-progress"]
                proc = launch(forks, _run_cli, argv, err)
            else:  # nothing to resume yet: refused with one line, then started again
                code, lines = in_process([command, "--resume", str(out), "--no-progress"])
                assert code == 2 and len(lines) == 1, lines
                assert any(say in lines[0] for say in refusals_say), lines
                refusals += 1
                proc = launch(forks, start, cfg, str(out), err)
        proc.join(300)
        assert proc.exitcode == 0, Path(err).read_text()
        assert same_run(out, run.out), f"chain {chains} differs from the uninterrupted run"
        assert not list(out.glob(".*.tmp*")), "stale temporary files are cleaned on resume"
    print(f"\n{command}: {kills} SIGKILLs ({landed}), {resumes} resumes, {refusals} "
          f"refusals, {chains} chains, each equal to the uninterrupted run")
    assert kills == KILLS[command] and landed.get("during a write", 0) >= 2


def test_a_write_that_fails_is_one_line_and_keeps_the_previous_checkpoint(forks, tiny_policy,
                                                                          tmp_path, whole_runs):
    cfg = learn_config(tiny_policy).to_dict()
    err = str(tmp_path / "stderr.txt")
    whole, out = whole_runs["learn"].out, tmp_path / "cut"
    proc = launch(forks, _start_learn, cfg, str(out), err)
    while proc.is_alive() and not (out / "state.npz").is_file():
        time.sleep(0.005)
    proc.kill()
    proc.join()
    small = (out / "state.npz").stat().st_size
    limit = small + ((whole / "state.npz").stat().st_size - small) // 2  # hit halfway
    argv = ["learn", "--resume", str(out), "--workers", "1", "--no-progress"]
    code = run_to_end(forks, _run_cli, argv, err, limit)
    lines = [line for line in Path(err).read_text().splitlines() if line.strip()]
    assert code in (2, 3) and len(lines) == 1, lines
    assert "state.npz" in lines[0] and "the previous state.npz is intact" in lines[0], lines
    assert "Traceback" not in lines[0]
    assert (out / "state.npz").stat().st_size <= limit
    assert run_to_end(forks, _run_cli, argv, err) == 0, Path(err).read_text()
    assert same_learn_run(out, whole)
