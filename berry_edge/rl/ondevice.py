"""On-device learning, the main job: `berry-edge learn --chip chip2 --vdd 0.70`.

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

The run directory holds config.json, metrics.csv (one row per learning episode),
state.npz (the resumable checkpoint, written atomically between episodes, on Ctrl-C and on
SIGTERM), ondevice.npz (the learned policy), report.json, table.txt and learning.png.
"""

from __future__ import annotations

import csv
import json
import signal
import time
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from berry_edge.accelerator import Accelerator
from berry_edge.errors import BerryError
from berry_edge.experiments.evaluate import Case, run_all, summarize, validate_case
from berry_edge.hw.chip import Chip
from berry_edge.nav.env import UavNavEnv, nonnegative_observations
from berry_edge.nn.checkpoint import save_checkpoint
from berry_edge.nn.summary import load_policy
from berry_edge.rl.agent import DQNAgent
from berry_edge.rl.config import LearnConfig
from berry_edge.rl.plots import plot_on_device
from berry_edge.rl.rollout import training_seed
from berry_edge.runio import atomic_path

STATE_FILE = "state.npz"
MAX_BER = 0.5
FIELDS = ["episode", "env_step", "update", "success", "collided", "length", "return",
          "flight_energy_J", "learning_energy_J", "processing_energy_J", "loss"]


class Interrupted(Exception):
    """Ctrl-C or SIGTERM: the run saved its state and can be resumed."""


class Diverged(Exception):
    """An update produced NaN or infinity; the last good checkpoint is kept."""


def check_inputs(cfg: LearnConfig) -> Chip:
    """Every bad-input check, before anything is written."""
    cfg.validate()
    chip = Chip.load(cfg.chip)
    chip.check_vdd(cfg.vdd_rel)
    ber = chip.ber(cfg.vdd_rel)
    if ber >= MAX_BER:
        raise BerryError(f"at {cfg.vdd_rel:g} Vmin chip {chip.name}'s BER is {ber:.0%}: "
                         f"every other cell fails (give a vdd where the BER is below 50%)")
    for policy in (cfg.init_from, cfg.baseline):
        validate_case(Case(policy=policy, chip=cfg.chip, vdd_rel=cfg.vdd_rel, world=cfg.world,
                           uav=cfg.uav))
    return chip


def update_energy_j(acc: Accelerator, batch: int, vdd_volts: float) -> tuple[float, float]:
    """Accelerator energy of one inference (batch 1) and of one update: three forward passes
    of the batch (Q on s', target on s', Q on s) plus the backward pass, counted as two more
    (the dX and dW GEMMs), from the closed-form systolic model."""
    inference = acc.cost(1).energy_j(vdd_volts)
    update = 5 * acc.cost(batch).energy_j(vdd_volts)
    return inference, update


@contextmanager
def stop_requests():
    """Turns Ctrl-C / SIGTERM into a flag the loop checks between steps."""
    flag = {"stop": False}

    def handler(signum, frame):
        if flag["stop"]:  # a second signal: leave now, the last checkpoint stays
            raise KeyboardInterrupt
        flag["stop"] = True

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _save_state(path: Path, agent: DQNAgent, counters: dict[str, float]) -> None:
    arrays = agent.state()
    arrays["progress"] = np.array(json.dumps(counters))
    with atomic_path(path, ".npz") as tmp:
        np.savez(tmp, **arrays)


def _load_state(path: Path) -> dict[str, Any]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise BerryError(f"{path}: not a readable learning checkpoint ({exc})") from None


def learn(cfg: LearnConfig, out_dir: Path, resume: bool = False,
          progress: bool = True) -> dict[str, Any]:
    """Learns on the device for cfg.steps steps (continuing a saved run with `resume`), then
    evaluates the on-device, offline-BERRY and nominal classical policies on the same die and
    missions. Returns the report."""
    chip = check_inputs(cfg)
    vdd_volts = chip.to_volts(cfg.vdd_rel)
    net = load_policy(cfg.init_from).astype(np.float32)
    acc = Accelerator(chip, cfg.vdd_rel, die=cfg.die, activation_faults=cfg.activation_faults,
                      unsigned_activations=cfg.unsigned_activations,
                      nonnegative_inputs=nonnegative_observations())
    acc.load(net)
    agent = DQNAgent(acc, cfg, cfg.seed)
    env = UavNavEnv(cfg.world, cfg.uav, vdd=cfg.vdd_rel)
    e_inference, e_update = update_energy_j(acc, cfg.batch_size, vdd_volts)

    counters = {"env_step": 0, "episode": 0, "flight_J": 0.0, "processing_J": 0.0}
    state_path = out_dir / STATE_FILE
    if resume:
        state = _load_state(state_path)
        agent.restore(state)
        counters = json.loads(str(state["progress"]))
        _truncate_metrics(out_dir / "metrics.csv", counters["episode"])
    else:
        cfg.save(out_dir / "config.json")
        with (out_dir / "metrics.csv").open("w", newline="") as fh:
            csv.DictWriter(fh, FIELDS).writeheader()

    started = time.perf_counter()
    bar = tqdm(total=cfg.steps, initial=counters["env_step"], disable=not progress,
               unit="step", desc=f"learn {chip.name} {cfg.vdd_rel:g} Vmin die {cfg.die}")
    loss = float("nan")
    with stop_requests() as stop, (out_dir / "metrics.csv").open("a", newline="") as fh:
        writer = csv.DictWriter(fh, FIELDS)
        try:
            while counters["env_step"] < cfg.steps:
                obs, _ = env.reset(seed=training_seed(cfg.seed, 0, counters["episode"]))
                ret, length, done = 0.0, 0, False
                while not done and counters["env_step"] < cfg.steps:
                    eps = cfg.epsilon_at(counters["env_step"], cfg.steps)
                    action = int(agent.act([obs], eps)[0])
                    next_obs, reward, terminated, truncated, info = env.step(action)
                    agent.observe(0, obs, action, reward, next_obs, terminated, truncated)
                    counters["env_step"] += 1
                    counters["processing_J"] += e_inference
                    for _ in range(agent.due_updates(counters["env_step"])):
                        try:
                            loss = agent.update().loss
                        except FloatingPointError as exc:
                            raise Diverged(f"{exc}; the last good checkpoint is {state_path}"
                                           ) from None
                        counters["processing_J"] += e_update
                    obs, ret, length = next_obs, ret + reward, length + 1
                    done = terminated or truncated
                    bar.update()
                counters["flight_J"] += info["flight_energy_J"]
                writer.writerow({
                    "episode": counters["episode"], "env_step": counters["env_step"],
                    "update": agent.updates, "success": int(info["success"]),
                    "collided": int(info["collided"]), "length": length,
                    "return": round(ret, 4), "flight_energy_J": round(info["flight_energy_J"], 4),
                    "learning_energy_J": round(counters["flight_J"] + counters["processing_J"],
                                               4),
                    "processing_energy_J": counters["processing_J"], "loss": loss})
                fh.flush()
                counters["episode"] += 1
                if (counters["episode"] % cfg.checkpoint_every_episodes == 0 or stop["stop"]
                        or counters["env_step"] >= cfg.steps):
                    _save_state(state_path, agent, counters)
                if stop["stop"]:
                    raise Interrupted(str(out_dir))
        finally:
            bar.close()
    learn_time = time.perf_counter() - started
    policy_path = save_checkpoint(out_dir / "ondevice.npz", net, quant=acc.quant_config.to_dict(),
                                  train_config={"learn": cfg.to_dict()})
    report = final_report(cfg, chip, policy_path, counters)
    report["learning_wall_time_s"] = round(learn_time, 1)
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out_dir / "table.txt").write_text(format_table(report["rows"]) + "\n")
    plot_on_device(out_dir)
    return report


def _truncate_metrics(path: Path, episodes: int) -> None:
    """Keeps the header and the first `episodes` rows (those the checkpoint covers)."""
    with path.open() as fh:
        lines = fh.readlines()
    path.write_text("".join(lines[: 1 + episodes]))


def final_report(cfg: LearnConfig, chip: Chip, policy_path: Path,
                 counters: dict[str, float]) -> dict[str, Any]:
    """The paper's on-device table on this die: on-device vs offline BERRY at vdd, and the
    classical policy at nominal, all on the same die and the same missions."""
    base = Case(policy=str(policy_path), chip=cfg.chip, vdd_rel=cfg.vdd_rel, world=cfg.world,
                uav=cfg.uav, episodes=cfg.eval_episodes,
                activation_faults=cfg.activation_faults,
                unsigned_activations=cfg.unsigned_activations)
    cases = {"on_device_berry": base,
             "offline_berry": replace(base, policy=cfg.init_from),
             "baseline": replace(base, policy=cfg.baseline, vdd_rel=chip.nominal_rel)}
    results = run_all([(c, cfg.die) for c in cases.values()])
    rows = []
    for (mode, case), per_map in zip(cases.items(), results, strict=True):
        s = summarize(case, [per_map])
        rows.append({
            "mode": mode,
            "learning_steps": int(counters["env_step"]) if mode == "on_device_berry" else 0,
            "vdd_rel": "nominal_1V" if mode == "baseline" else round(cfg.vdd_rel, 4),
            "learning_energy_J": (round(counters["flight_J"] + counters["processing_J"], 1)
                                  if mode == "on_device_berry" else None),
            "processing_energy_savings_x": round(s["energy_savings_vs_nominal"], 2),
            "success_rate_percent": round(100 * s["success_rate"], 1),
            "flight_energy_J": round(s["flight_energy_J"], 2),
            "missions": round(s["missions"], 2),
            "ber": s["ber"],
        })
    return {"chip": chip.name, "die": cfg.die, "vdd_rel": cfg.vdd_rel, "uav": cfg.uav,
            "world": cfg.world, "eval_missions": cfg.eval_episodes,
            "unsigned_activations": cfg.unsigned_activations,
            "learning_flight_energy_J": counters["flight_J"],
            "learning_processing_energy_J": counters["processing_J"],
            "rows": rows}


def format_table(rows: list[dict[str, Any]]) -> str:
    cols = ["mode", "learning_steps", "vdd_rel", "learning_energy_J",
            "processing_energy_savings_x", "success_rate_percent", "flight_energy_J", "missions"]
    heads = ["mode", "steps", "vdd (Vmin)", "learning J", "savings x", "success %",
             "flight J", "missions"]
    cells = [[("" if r[c] is None else str(r[c])) for c in cols] for r in rows]
    widths = [max(len(h), *(len(row[i]) for row in cells)) for i, h in enumerate(heads)]
    line = "  ".join(h.ljust(w) for h, w in zip(heads, widths, strict=True))
    out = [line, "-" * len(line)]
    out += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(out)
