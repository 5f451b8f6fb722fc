"""The on-device learning run: the learner (`berry_edge.rl.ondevice`) in its run directory.

This is the learning part of the main job (`berry_edge.experiments.ondevice.learn` adds the
evaluation and the table). The run directory (`berry_edge.runio.RunDir`) holds config.json,
metrics.csv (one row per learning episode, with the flight and processing energy so far),
state.npz (the resumable checkpoint, written atomically between episodes, on Ctrl-C and on
SIGTERM) and ondevice.npz (the learned policy). The loop reads as the run: a step flown and
the learning it makes due, then, for each episode that ended, its row, a checkpoint when one
is due and a stop when one is requested.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from tqdm import tqdm

from berry_edge.accelerator import Accelerator
from berry_edge.hw.chip import Chip
from berry_edge.interrupts import handle_signals, requested
from berry_edge.nav.env import UavNavEnv
from berry_edge.nn.checkpoint import save_checkpoint
from berry_edge.nn.summary import load_policy
from berry_edge.rl.agent import DQNAgent
from berry_edge.rl.config import LEARN_RUN, LearnConfig
from berry_edge.rl.guard import PolicyGuard
from berry_edge.rl.loop import Episode
from berry_edge.rl.ondevice import OnDeviceLearner, make_guard, update_energy_j
from berry_edge.runio import METRICS_FILE, RunDir

POLICY_FILE = "ondevice.npz"
FIELDS = ["episode", "env_step", "update", "success", "collided", "length", "return",
          "flight_energy_J", "learning_energy_J", "processing_energy_J", "loss"]


class Diverged(Exception):
    """An update produced NaN or infinity; the last good checkpoint is kept."""


@dataclass
class LearningRun:
    """A learning run set up on its die: its directory, the learner, the energy of one
    inference and of one update, and the progress counters a checkpoint saves (env steps,
    episodes, flight and processing energy, the last loss, the wall time)."""

    cfg: LearnConfig
    run_dir: RunDir
    chip: Chip
    learner: OnDeviceLearner
    inference_J: float
    update_J: float
    counters: dict[str, float]

    @property
    def done(self) -> bool:
        return self.learner.env_step >= self.cfg.steps


def setup_learning(cfg: LearnConfig, chip: Chip, out_dir: Path, resume: bool = False
                   ) -> LearningRun:
    """Loads the warm start onto the die of `cfg` (on `chip`, its profile), then records a
    new run (config.json, the metrics header) or reopens an interrupted one from its
    checkpoint (`resume`, only with the config it was started with)."""
    run_dir = RunDir(out_dir, LEARN_RUN)
    state = run_dir.resume(cfg) if resume else None
    acc = Accelerator.from_spec(cfg.device, load_policy(cfg.init_from).astype(np.float32))
    agent = DQNAgent(acc, cfg, cfg.seed)
    env = UavNavEnv(cfg.world, cfg.uav, vdd=cfg.device.vdd_rel)
    inference_J, update_J = update_energy_j(acc, cfg.batch_size,
                                            chip.to_volts(cfg.device.vdd_rel))
    counters = {"env_step": 0, "episode": 0, "flight_J": 0.0, "processing_J": 0.0}
    if state is not None:
        counters = run_dir.restored(lambda: json.loads(str(state["progress"])))
    learner = OnDeviceLearner(agent, env, cfg.seed, make_guard(cfg), counters["env_step"],
                              counters["episode"])
    if state is not None:
        run_dir.restored(lambda: learner.restore(state))
        run_dir.keep_rows(METRICS_FILE, counters["episode"])
    else:
        run_dir.start(cfg, {METRICS_FILE: FIELDS})
    return LearningRun(cfg, run_dir, chip, learner, inference_J, update_J, counters)


@dataclass
class Session:
    """One process's stretch of a run (a resumed run has several): the metrics file it
    appends to, its progress bar, the last loss (a resumed run goes on from its
    checkpoint's), the wall time spent before and when it started."""

    file: TextIO
    writer: csv.DictWriter
    bar: tqdm
    show_guard: bool
    loss: float
    spent: float
    started: float

    def wall_time_s(self) -> float:
        """The wall time of the run's learning so far, over all its sessions."""
        return round(self.spent + time.perf_counter() - self.started, 3)


@contextmanager
def session(run: LearningRun, progress: bool) -> Iterator[Session]:
    """A session of `run`, with stops deferred to between episodes (`handle_signals`)."""
    counters, guard = run.counters, run.learner.guard
    bar = learning_bar(run.cfg, run.chip.name, run.learner.env_step, progress)
    with handle_signals(defer=True), bar:
        fh, writer = run.run_dir.append(METRICS_FILE, FIELDS)
        with fh:
            yield Session(fh, writer, bar, progress and guard is not None,
                          counters.get("last_loss", float("nan")),
                          counters.get("wall_time_s", 0.0), time.perf_counter())


def learning_loop(run: LearningRun, progress: bool = True) -> None:
    """Flies and learns until cfg.steps steps are done: one metrics row per episode (the
    last one may be cut short by the step budget), a checkpoint every
    checkpoint_every_episodes episodes, at the end and when a stop is requested (then it
    raises `runio.Interrupted`). With the guard, updates wait while a window is open and
    run when it closes (`berry_edge.rl.guard`)."""
    with session(run, progress) as now:
        while not run.done:
            for episode in take_step(run, now):
                record_episode(run, now, episode)
                if checkpoint_due(run):
                    save_progress(run, now)
                if requested():
                    raise run.run_dir.interrupted()


def take_step(run: LearningRun, now: Session) -> list[Episode]:
    """One leg flown (its inference's energy counted) and the updates it makes due (theirs
    too); returns the episodes that ended, with the last step those cut short."""
    learner, counters = run.learner, run.counters
    ended = learner.fly(run.cfg.epsilon_at(learner.env_step, run.cfg.steps))
    counters["processing_J"] += run.inference_J
    if learner.window_closes():
        if now.show_guard:  # the updates owed run now: say so while they do
            now.bar.set_postfix(guard_postfix(learner.guard, learner.agent, learner.env_step,
                                              True))
        run_updates(run, now)
    if now.show_guard:
        now.bar.set_postfix(guard_postfix(learner.guard, learner.agent, learner.env_step),
                            refresh=False)
    now.bar.update()
    if run.done:
        ended += learner.cut_episodes()
    return ended


def run_updates(run: LearningRun, now: Session) -> None:
    """The learner's updates owed, each one's energy counted; an update that overflows
    stops the run (`Diverged`)."""
    try:
        for update in run.learner.learn():
            now.loss = update.stats.loss
            run.counters["processing_J"] += run.update_J
    except FloatingPointError as exc:
        raise Diverged(f"{exc}; the last good checkpoint is {run.run_dir.state_file}") from None


def record_episode(run: LearningRun, now: Session, episode: Episode) -> None:
    """The episode's metrics row, written through, and the counters up to its end."""
    counters, learner = run.counters, run.learner
    counters["flight_J"] += episode.info["flight_energy_J"]
    now.writer.writerow({
        "episode": episode.number, "env_step": learner.env_step,
        "update": learner.agent.updates, "success": int(episode.info["success"]),
        "collided": int(episode.info["collided"]), "length": episode.length,
        "return": round(episode.episode_return, 4),
        "flight_energy_J": round(episode.info["flight_energy_J"], 4),
        "learning_energy_J": round(counters["flight_J"] + counters["processing_J"], 4),
        "processing_energy_J": counters["processing_J"], "loss": now.loss})
    now.file.flush()
    counters["env_step"], counters["episode"] = learner.env_step, learner.episodes
    counters["last_loss"] = now.loss


def checkpoint_due(run: LearningRun) -> bool:
    """After an episode: every checkpoint_every_episodes episodes, at the end of the run and
    when a stop is requested."""
    return (run.learner.episodes % run.cfg.checkpoint_every_episodes == 0 or requested()
            or run.done)


def save_progress(run: LearningRun, now: Session) -> None:
    """The checkpoint (the learner and the counters), only of finite weights: otherwise the
    run stops (`Diverged`) and the last good checkpoint stays."""
    if not run.learner.weights_finite():
        raise Diverged(f"the weights are no longer finite; the last good checkpoint is "
                       f"{run.run_dir.state_file}")
    run.counters["wall_time_s"] = now.wall_time_s()
    run.run_dir.save_checkpoint({**run.learner.state(),
                                 "progress": np.array(json.dumps(run.counters))})


def learning_bar(cfg: LearnConfig, chip: str, initial: int, progress: bool) -> tqdm:
    """The progress bar of a learning run: its env steps (cfg.steps), from `initial` on."""
    return tqdm(total=cfg.steps, initial=initial, disable=not progress, unit="step",
                desc=f"learn {chip} {cfg.device.vdd_rel:g} Vmin die {cfg.device.die}")


def guard_postfix(guard: PolicyGuard, agent: Any, env_step: int, updating: bool = False
                  ) -> dict[str, Any]:
    """What the guard holds back, for the learning bar: windows closed, the open window's
    missions, updates done and updates owed (they run when the window closes, which is
    where the steps stall; `updating`: they are running now)."""
    owed = agent.due_updates(env_step)
    return {"windows": len(guard.closed), "window": f"{guard.current.missions}/{guard.window}",
            "updates": agent.updates,
            ("updating" if updating else "owed"): owed}


@dataclass(frozen=True)
class LearnedPolicy:
    """What on-device learning produced: the policy file, the progress counters (steps,
    episodes, flight and processing energy), the wall time of the learning steps kept,
    summed over the sessions of a resumed run, and, with the guard, what it measured and
    deployed."""

    path: Path
    counters: dict[str, float]
    wall_time_s: float
    guard: dict[str, Any] | None = None


def learn_on_device(cfg: LearnConfig, chip: Chip, out_dir: Path, resume: bool = False,
                    progress: bool = True) -> LearnedPolicy:
    """Sets up, learns for cfg.steps steps (continuing a saved run with `resume`) and saves
    the learned policy (with the guard: the incumbent weights) as ondevice.npz, loadable as
    a policy, with the scales its codes are held with: a deployment writes the codes the
    learner judged, also where steering moved the masters off the codes' own scales."""
    run = setup_learning(cfg, chip, out_dir, resume)
    learning_loop(run, progress)
    guard = run.learner.finish()
    acc = run.learner.agent.acc
    path = save_checkpoint(out_dir / POLICY_FILE, acc.nets["q"],
                           quant=acc.quant_config.to_dict(), train_config={"learn": cfg.to_dict()},
                           weight_scales=acc.scales["q"])
    return LearnedPolicy(path, run.counters, run.counters.get("wall_time_s", 0.0), guard)
