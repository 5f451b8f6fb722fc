"""Offline training (`berry-edge train`): DQN, classical or BERRY, on error-free hardware.

The loop reads as the algorithm (CleanRL's dqn.py is the model): act epsilon-greedily in
lock-step environments, store n-step transitions, and every `train_frequency` env steps take
one update (`berry_edge.rl.update.dqn_update`: clean pass, plus BERRY's perturbed pass);
copy the Q network into the target every `target_update` updates; evaluate on held-out
selection maps every `eval_every` updates and keep the best checkpoint (in berry mode, the
best after the classical warm-up). Acting, storing and the update schedule are
`berry_edge.rl.loop.Lockstep`, shared with on-device learning.

The run directory (`berry_edge.runio.RunDir`) holds config.json (resolved), metrics.csv (one
row per episode), eval.csv, learning_curve.png, last.npz, best.npz and state.npz: the
resumable checkpoint, written atomically with last.npz every `checkpoint_every` updates and
on Ctrl-C or SIGTERM (after the env step under way). `resume` continues from it to the
numbers of an uninterrupted run (the update_ms column, a wall time, aside).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from berry_edge.accelerator import Accelerator
from berry_edge.constants import SELECTION_SEED_BASE
from berry_edge.errors import BerryError
from berry_edge.hw.biterrors import PersistentBitErrors
from berry_edge.interrupts import handle_signals, requested
from berry_edge.nav.env import UavNavEnv
from berry_edge.nn.checkpoint import save_checkpoint
from berry_edge.nn.network import Network
from berry_edge.nn.policies import ARCHITECTURES
from berry_edge.nn.summary import load_policy
from berry_edge.rl.agent import DQNAgent
from berry_edge.rl.config import TRAIN_RUN, TrainConfig
from berry_edge.rl.loop import Lockstep
from berry_edge.rl.plots import plot_learning_curve
from berry_edge.rl.rollout import fly_missions
from berry_edge.rl.update import BerryPass
from berry_edge.runio import METRICS_FILE, RunDir

EPISODE_FIELDS = ["episode", "env_step", "update", "return", "success", "collided", "length",
                  "epsilon", "loss", "update_ms"]
EVAL_FIELDS = ["update", "env_step", "success_rate", "mean_return", "faulty_success_rate",
               "score", "best", "best_error_free"]
SELECTION_FAULT_MAPS = 10
"""Robust selection: the selection missions are split over this many random bit-error maps
(seeded apart from the report maps' maps)."""
SELECTION_MAP_SEED = 0x5E1EC7
ERROR_FREE_BEST = "best-error-free.npz"
EVAL_FILE = "eval.csv"
TABLES = {METRICS_FILE: EPISODE_FIELDS, EVAL_FILE: EVAL_FIELDS}
"""The CSV files of a training run and their fields."""


def selectable(cfg: TrainConfig, updates: int) -> bool:
    """Whether the weights after `updates` updates may become best.npz. A BERRY run's
    classical warm-up is not BERRY training: its checkpoints are evaluated (eval.csv) but
    never kept, or a warm-up checkpoint that scores a point higher would ship a "BERRY"
    policy without one BERRY update (it happened with the C5F4 recipe)."""
    return cfg.mode != "berry" or updates > cfg.berry_warmup_updates


def initial_network(cfg: TrainConfig) -> Network:
    """The network the run starts from: the warm start's (a Q-network, else one line), or a
    fresh `cfg.policy` seeded by the run's seed."""
    if cfg.init_from:
        net = load_policy(cfg.init_from)
        if net.outputs != "q_values":
            raise BerryError(f"--from {cfg.init_from}: its outputs are an actor-critic "
                             f"policy's {net.outputs}, not Q-values; DQN training warm-starts "
                             "from a Q-network only")
        return net
    if cfg.policy not in ARCHITECTURES:
        raise BerryError(f"unknown policy architecture '{cfg.policy}' "
                         f"(choose {', '.join(ARCHITECTURES)})")
    return Network(ARCHITECTURES[cfg.policy](), seed=cfg.seed)


def selection_success(acc: Accelerator, cfg: TrainConfig) -> tuple[float, float]:
    """Greedy success rate and mean return on the held-out selection maps, the policy
    deployed on the error-free int8 accelerator (post-training quantized)."""
    seeds = [SELECTION_SEED_BASE + i for i in range(cfg.eval_episodes)]
    infos = fly_missions(acc.q_values, lambda: UavNavEnv(cfg.world, cfg.uav), seeds)
    return (float(np.mean([i["success"] for i in infos])),
            float(np.mean([i["return"] for i in infos])))


def faulty_selection_success(acc: Accelerator, cfg: TrainConfig) -> float:
    """Greedy success rate on the same selection maps with the deployed policy's weights
    and activations under persistent random bit errors at `cfg.ber`, the missions split
    over `SELECTION_FAULT_MAPS` error maps (as the report's robustness table flies them)."""
    seeds = [SELECTION_SEED_BASE + i for i in range(cfg.eval_episodes)]
    successes = []
    for k, chunk in enumerate(np.array_split(seeds, SELECTION_FAULT_MAPS)):
        if not chunk.size:
            continue
        errors = PersistentBitErrors(cfg.ber, SELECTION_MAP_SEED, k)
        infos = fly_missions(lambda obs, e=errors: acc.forward(obs, "q", e)[0],
                             lambda: UavNavEnv(cfg.world, cfg.uav), chunk.tolist())
        successes += [i["success"] for i in infos]
    return float(np.mean(successes))


def evaluate_checkpoint(acc: Accelerator, cfg: TrainConfig, updates: int, run: dict[str, Any],
                        out_dir: Path, net: Network, meta: dict[str, Any]) -> dict[str, Any]:
    """One held-out evaluation: its eval.csv row (but env_step). Saves best.npz when the
    selection score (`TrainConfig.selection`) beats every earlier selectable one, and in a
    berry run best-error-free.npz by the error-free success alone (updating `run`)."""
    rate, mean_return = selection_success(acc, cfg)
    faulty = faulty_selection_success(acc, cfg) if cfg.robust_selection else None
    score = rate if faulty is None else 0.5 * (rate + faulty)
    ok = selectable(cfg, updates)
    is_best = score > run["best"] and ok
    if is_best:
        run["best"] = score
        save_checkpoint(out_dir / "best.npz", net, **meta)
    best_error_free = cfg.mode == "berry" and rate > run.get("best_error_free", -1.0) and ok
    if best_error_free:
        run["best_error_free"] = rate
        save_checkpoint(out_dir / ERROR_FREE_BEST, net, **meta)
    return {"update": updates, "success_rate": rate, "mean_return": mean_return,
            "faulty_success_rate": "" if faulty is None else faulty, "score": score,
            "best": int(is_best), "best_error_free": int(best_error_free)}


def restore(agent: DQNAgent, loop: Lockstep, state: dict[str, Any]) -> dict[str, Any]:
    """The agent and the loop as the checkpoint `state` has them; returns the run's own
    counters (best scores, last loss, wall time, eval rows)."""
    agent.restore(state)
    loop.restore(state)
    return json.loads(str(state["train"]))


def policy_metadata(cfg: TrainConfig, acc: Accelerator) -> dict[str, Any]:
    """What every policy file of the run records: its quantization and its config."""
    return {"quant": acc.quant_config.to_dict(), "train_config": cfg.to_dict()}


def train(cfg: TrainConfig, out_dir: Path, progress: bool = True,
          resume: bool = False) -> dict[str, Any]:
    """Runs one training in `out_dir` (made if missing), or continues an interrupted one
    there with `resume` (only with the config it was started with); returns a summary
    (best selection score, paths, timings). Ctrl-C or SIGTERM saves the checkpoint and
    raises `runio.Interrupted`."""
    cfg.validate()
    run_dir = RunDir(out_dir, TRAIN_RUN)
    state = run_dir.resume(cfg) if resume else None
    out_dir.mkdir(parents=True, exist_ok=True)
    net = initial_network(cfg).astype(np.float32)
    acc = Accelerator.from_spec(cfg.device, net)
    berry = (BerryPass(cfg.ber, cfg.perturb_activations, cfg.shared_activation_errors)
             if cfg.mode == "berry" else None)
    agent = DQNAgent(acc, cfg, cfg.seed, cfg.num_envs, berry=berry,
                     berry_from_update=cfg.berry_warmup_updates,
                     float_clean_pass=not cfg.quantization_aware)
    meta = policy_metadata(cfg, acc)

    loop = Lockstep(agent, [UavNavEnv(cfg.world, cfg.uav) for _ in range(cfg.num_envs)],
                    cfg.seed)
    if state is not None:
        run = run_dir.restored(lambda: restore(agent, loop, state))
        run_dir.keep_rows(METRICS_FILE, loop.episodes)
        run_dir.keep_rows(EVAL_FILE, run["eval_rows"])
    else:
        run = {"best": -1.0, "best_error_free": -1.0, "loss": float("nan"),
               "ms": float("nan"), "wall_time_s": 0.0, "eval_rows": 0}
        run_dir.start(cfg, TABLES)
    episodes_csv, ep_writer = run_dir.append(METRICS_FILE, EPISODE_FIELDS)
    eval_csv, ev_writer = run_dir.append(EVAL_FILE, EVAL_FIELDS)

    def save_state() -> None:
        run["wall_time_s"] = round(spent + time.perf_counter() - started, 3)
        save_checkpoint(out_dir / "last.npz", net, **meta)
        episodes_csv.flush()
        eval_csv.flush()
        run_dir.save_checkpoint({**agent.state(), **loop.state(),
                                 "train": np.array(json.dumps(run))})

    bar = tqdm(total=cfg.steps, initial=loop.env_step, disable=not progress, unit="step",
               desc=f"train {cfg.mode}")
    spent, started = run["wall_time_s"], time.perf_counter()
    try:
        with handle_signals(defer=True):
            while loop.env_step < cfg.steps:
                # -- act: epsilon-greedy over the batch of lock-step environments ----------
                env_step, eps = loop.env_step, cfg.epsilon_at(loop.env_step, cfg.steps)
                for episode in loop.step(eps):
                    ep_writer.writerow({
                        "episode": episode.number, "env_step": env_step,
                        "update": agent.updates, "return": round(episode.episode_return, 4),
                        "success": int(episode.info["success"]),
                        "collided": int(episode.info["collided"]), "length": episode.length,
                        "epsilon": round(eps, 4), "loss": run["loss"], "update_ms": run["ms"]})
                bar.update(cfg.num_envs)

                # -- learn: one update per train_frequency env steps after learning_starts -
                checkpoint = False
                for update in loop.updates():
                    run["loss"], run["ms"] = round(update.stats.loss, 5), round(update.ms, 2)
                    checkpoint |= agent.updates % cfg.checkpoint_every == 0
                    if agent.updates % cfg.eval_every == 0:
                        row = evaluate_checkpoint(acc, cfg, agent.updates, run, out_dir, net,
                                                  meta)
                        ev_writer.writerow({"env_step": loop.env_step, **row})
                        run["eval_rows"] += 1
                        eval_csv.flush()
                        bar.set_postfix(success=f"{row['success_rate']:.0%}",
                                        best=f"{run['best']:.0%}")
                episodes_csv.flush()
                if checkpoint or requested():
                    save_state()
                if requested():
                    raise run_dir.interrupted()
            save_state()
    finally:
        bar.close()
        episodes_csv.close()
        eval_csv.close()

    best = run["best"]
    if best < 0:  # no selectable evaluation in the run: the final weights are the best
        save_checkpoint(out_dir / "best.npz", net, **meta)
        if cfg.mode == "berry":
            save_checkpoint(out_dir / ERROR_FREE_BEST, net, **meta)
    plot_learning_curve(out_dir)
    return {"out_dir": str(out_dir), "env_steps": loop.env_step, "updates": agent.updates,
            "episodes": loop.episodes, "best_selection_success": best if best >= 0 else None,
            "wall_time_s": round(run["wall_time_s"], 1)}
