"""On-device learning: one UAV keeps learning on its faulty accelerator while it flies.

One UAV carries die `die` of `chip` running at `vdd`. It warm-starts from the shipped offline
BERRY policy and keeps learning while it flies, on the faulty accelerator itself:

- every action is chosen by an inference whose weights are read through the die's persistent
  fault map (both networks live in the weight SRAM) and whose activations pass the faulty
  activation SRAM;
- every update is one TD pass on that same faulty hardware (Double DQN, n-step, Huber): the
  Q values, the Double-DQN argmax and the target values all use the weights as the faulty
  cells return them; gradients flow through those weights straight-through
  (`Accelerator.backward`) into the float master weights, which live with Adam's state in
  the protected nominal-voltage domain;
- after each step the new int8 codes are written back through the fault map, so stuck bits
  stay stuck. No random bit errors are added: the chip's own faults are the perturbation.

This module is the learning part of the main job (`berry_edge.experiments.ondevice.learn`
adds the evaluation and the table): it writes config.json, metrics.csv (one row per
learning episode), state.npz (the resumable checkpoint, written atomically between
episodes, on Ctrl-C and on SIGTERM) and ondevice.npz (the learned policy).
"""

from __future__ import annotations

import csv
import json
import math
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from berry_edge import runio
from berry_edge.accelerator import Accelerator
from berry_edge.errors import BerryError
from berry_edge.hw.chip import Chip
from berry_edge.interrupts import handle_signals, requested
from berry_edge.nav.actions import LEG_LENGTH_M
from berry_edge.nav.env import UavNavEnv
from berry_edge.nav.world import World
from berry_edge.nn.checkpoint import save_checkpoint
from berry_edge.nn.summary import load_policy
from berry_edge.rl.agent import DQNAgent
from berry_edge.rl.config import LearnConfig, command_of
from berry_edge.rl.guard import PolicyGuard
from berry_edge.rl.loop import Lockstep
from berry_edge.rl.rollout import check_policy_fits
from berry_edge.runio import (
    keep_first_rows,
    load_arrays,
    record_run,
    recorded_config,
    remove_stale_temporaries,
    save_arrays,
)

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
STATE_FILE = "state.npz"
POLICY_FILE = "ondevice.npz"
MAX_BER = 0.5
FIELDS = ["episode", "env_step", "update", "success", "collided", "length", "return",
          "flight_energy_J", "learning_energy_J", "processing_energy_J", "loss"]


class Interrupted(Exception):
    """Ctrl-C or SIGTERM: the run saved its state and can be resumed."""


class Diverged(Exception):
    """An update produced NaN or infinity; the last good checkpoint is kept."""


def check_learning_inputs(cfg: LearnConfig) -> Chip:
    """Every bad-input check of the learning, before anything is written."""
    cfg.validate()
    vdd = cfg.device.vdd_rel
    chip = Chip.load(cfg.device.chip)
    chip.check_vdd(vdd)
    ber = chip.ber(vdd)
    if ber >= MAX_BER:
        raise BerryError(f"at {vdd:g} Vmin chip {chip.name}'s BER is {ber:.0%}: "
                         f"random data reads as noise (give a vdd where the BER is below "
                         f"{MAX_BER:.0%})")
    net = check_policy_fits(cfg.init_from, cfg.world, cfg.uav)
    if net.outputs != "q_values":
        raise BerryError(f"--from {cfg.init_from}: its outputs are an actor-critic policy's "
                         f"{net.outputs} (imported from PPO / A2C), not Q-values; on-device "
                         "learning is DQN's TD update and warm-starts from a Q-network only")
    return chip


def legs_to_goal(world: str) -> int:
    """The fewest legs of a mission that reaches its goal in `world`: from the nearest start
    the world draws to within its goal radius, LEG_LENGTH_M at most per leg."""
    w = World.load(world)
    return max(1, math.ceil((w.start_goal_m[0] - w.goal_radius_m) / LEG_LENGTH_M - 1e-9))


def first_window_steps(cfg: LearnConfig) -> int:
    """With the guard (`cfg.guard_window` > 0): the fewest learning steps after which its
    first window can close if every mission reaches its goal (no update runs before); 0
    without the guard."""
    return cfg.guard_window * legs_to_goal(cfg.world) if cfg.guard_window else 0


def load_run_config(out_dir: Path) -> LearnConfig:
    """The config a learning run directory was started with (its config.json, verified
    against the run's record: `berry_edge.runio.recorded_config`)."""
    return LearnConfig.from_dict(recorded_config(out_dir, "learn", "learning run", command_of))


def check_resumable(cfg: LearnConfig, out_dir: Path, state_file: str | None = STATE_FILE
                    ) -> None:
    """A run continues only with the config it was started with and, given a `state_file`,
    from a checkpoint (`berry_edge.runio.check_resumable`)."""
    runio.check_resumable(out_dir, "learn", cfg, state_file, "learning run", command_of)


def update_energy_j(acc: Accelerator, batch: int, vdd_volts: float) -> tuple[float, float]:
    """Accelerator energy of one inference (batch 1) and of one update: three forward passes
    of the batch (Q on s', target on s', Q on s) plus the backward pass, counted as two more
    (the dX and dW GEMMs), from the closed-form systolic model."""
    inference = acc.cost(1).energy_j(vdd_volts)
    update = 5 * acc.cost(batch).energy_j(vdd_volts)
    return inference, update


def _save_state(path: Path, agent: DQNAgent, counters: dict[str, float],
                guard: PolicyGuard | None = None) -> None:
    arrays = {**agent.state(), "progress": np.array(json.dumps(counters))}
    if guard is not None:
        guard_counters, guard_arrays = guard.state()
        arrays["guard"] = np.array(json.dumps(guard_counters))
        arrays |= guard_arrays
    save_arrays(path, arrays)


def checkpoint_progress(out_dir: Path) -> dict[str, float] | None:
    """The progress counters of a run directory's checkpoint (None: no readable one)."""
    try:
        with np.load(out_dir / STATE_FILE, allow_pickle=False) as z:
            return json.loads(str(z["progress"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


@dataclass
class OnDeviceRun:
    """A learning run set up on its die: the agent, its environment, the energy of one
    inference and of one update, and the progress counters a checkpoint saves."""

    cfg: LearnConfig
    out_dir: Path
    chip: Chip
    acc: Accelerator
    agent: DQNAgent
    env: UavNavEnv
    inference_J: float
    update_J: float
    counters: dict[str, float]
    guard: PolicyGuard | None


def setup_learning(cfg: LearnConfig, out_dir: Path, resume: bool = False) -> OnDeviceRun:
    """Loads the warm start onto the die, then writes config.json and the metrics header of
    a new run, or restores the checkpoint of an interrupted one (`resume`)."""
    if resume:
        check_resumable(cfg, out_dir)
        remove_stale_temporaries(out_dir)
    chip = check_learning_inputs(cfg)
    acc = Accelerator.from_spec(cfg.device, load_policy(cfg.init_from).astype(np.float32))
    agent = DQNAgent(acc, cfg, cfg.seed)
    env = UavNavEnv(cfg.world, cfg.uav, vdd=cfg.device.vdd_rel)
    inference_J, update_J = update_energy_j(acc, cfg.batch_size,
                                            chip.to_volts(cfg.device.vdd_rel))
    counters = {"env_step": 0, "episode": 0, "flight_J": 0.0, "processing_J": 0.0}
    guard = (PolicyGuard(cfg.guard_window, cfg.guard_confidence,
                         cfg.guard_rollback_confidence) if cfg.guard_window else None)
    if resume:
        state = load_arrays(out_dir / STATE_FILE, "learning checkpoint")
        try:
            agent.restore(state)
            counters = json.loads(str(state["progress"]))
            if guard is not None:
                guard.restore(json.loads(str(state["guard"])), state)
        except (KeyError, ValueError, TypeError, BerryError) as exc:
            raise BerryError(f"{out_dir / STATE_FILE}: not a checkpoint of this run "
                             f"({exc})") from None
        keep_first_rows(out_dir / METRICS_FILE, counters["episode"])
    else:
        record_run(out_dir, "learn", cfg.to_dict())
        with (out_dir / METRICS_FILE).open("w", newline="") as fh:
            csv.DictWriter(fh, FIELDS).writeheader()
    return OnDeviceRun(cfg, out_dir, chip, acc, agent, env, inference_J, update_J, counters,
                       guard)


def learning_loop(run: OnDeviceRun, progress: bool = True) -> None:
    """Flies and learns until cfg.steps steps are done: one metrics row per episode (the
    last one may be cut short by the step budget), a checkpoint every
    checkpoint_every_episodes episodes, at the end and when a stop is requested (then it
    raises `Interrupted`). With the guard, updates wait while a window is open and run when
    it closes (`berry_edge.rl.guard`)."""
    cfg, agent, counters, guard = run.cfg, run.agent, run.counters, run.guard
    state_path = run.out_dir / STATE_FILE
    loop = Lockstep(agent, [run.env], cfg.seed, counters["env_step"], counters["episode"])
    bar = learning_bar(cfg, run.chip.name, counters["env_step"], progress)
    show_guard = progress and guard is not None
    loss = counters.get("last_loss", float("nan"))  # a resumed run goes on from its last loss
    spent, started = counters.get("wall_time_s", 0.0), time.perf_counter()
    with (handle_signals(defer=True), (run.out_dir / METRICS_FILE).open("a", newline="") as fh,
          bar):
        writer = csv.DictWriter(fh, FIELDS)
        while loop.env_step < cfg.steps:
            ended = loop.step(cfg.epsilon_at(loop.env_step, cfg.steps))
            counters["processing_J"] += run.inference_J
            learn_now = guard is None
            if guard is not None:
                for episode in ended:
                    guard.record(episode.info["success"])
                if guard.due(agent.due_updates(loop.env_step)):
                    if show_guard:  # the updates owed run now: say so while they do
                        bar.set_postfix(guard_postfix(guard, agent, loop.env_step, True))
                    guard.close(run.acc)
                    learn_now = True
            try:
                for update in (loop.updates() if learn_now else ()):
                    loss = update.stats.loss
                    counters["processing_J"] += run.update_J
            except FloatingPointError as exc:
                raise Diverged(f"{exc}; the last good checkpoint is {state_path}") from None
            if guard is not None and learn_now:
                guard.open(loop.env_step, agent.updates)
            if show_guard:
                bar.set_postfix(guard_postfix(guard, agent, loop.env_step), refresh=False)
            bar.update()
            if loop.env_step >= cfg.steps:
                ended += loop.cut_episodes()
            for episode in ended:
                counters["flight_J"] += episode.info["flight_energy_J"]
                writer.writerow({
                    "episode": episode.number, "env_step": loop.env_step,
                    "update": agent.updates, "success": int(episode.info["success"]),
                    "collided": int(episode.info["collided"]), "length": episode.length,
                    "return": round(episode.episode_return, 4),
                    "flight_energy_J": round(episode.info["flight_energy_J"], 4),
                    "learning_energy_J": round(counters["flight_J"] + counters["processing_J"],
                                               4),
                    "processing_energy_J": counters["processing_J"], "loss": loss})
                fh.flush()
                counters["env_step"], counters["episode"] = loop.env_step, loop.episodes
                counters["last_loss"] = loss
                if (loop.episodes % cfg.checkpoint_every_episodes == 0 or requested()
                        or loop.env_step >= cfg.steps):
                    if not all(np.isfinite(w).all() for w in run.acc.nets["q"].params()
                               .values()):  # a step can overflow before a loss shows it
                        raise Diverged(f"the weights are no longer finite; the last good "
                                       f"checkpoint is {state_path}")
                    counters["wall_time_s"] = round(spent + time.perf_counter() - started, 3)
                    _save_state(state_path, agent, counters, guard)
                if requested():
                    raise Interrupted(str(run.out_dir))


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


def save_learned_policy(run: OnDeviceRun) -> Path:
    """The learned master weights as ondevice.npz (loadable as a policy), with the scales
    their codes are held with: a deployment writes the codes the learner judged, also where
    steering moved the masters off the codes' own scales."""
    return save_checkpoint(run.out_dir / POLICY_FILE, run.acc.nets["q"],
                           quant=run.acc.quant_config.to_dict(),
                           train_config={"learn": run.cfg.to_dict()},
                           weight_scales=run.acc.scales["q"])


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


def learn_on_device(cfg: LearnConfig, out_dir: Path, resume: bool = False,
                    progress: bool = True) -> LearnedPolicy:
    """Sets up, learns for cfg.steps steps (continuing a saved run with `resume`) and saves
    the learned policy (with the guard: the incumbent weights)."""
    run = setup_learning(cfg, out_dir, resume)
    learning_loop(run, progress)
    if run.guard is not None:
        run.guard.finish(run.acc)
    return LearnedPolicy(save_learned_policy(run), run.counters,
                         run.counters.get("wall_time_s", 0.0),
                         run.guard.summary() if run.guard is not None else None)
