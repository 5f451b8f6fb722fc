"""`berry-edge train --mode classical|berry ... --out DIR` and `train --resume RUN_DIR`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from berry_edge.cli.device import add_device_arguments, device_from_args
from berry_edge.cli.util import (
    command_line,
    output_text,
    stop_exit_code,
    warn_if_no_updates,
)
from berry_edge.errors import BerryError
from berry_edge.experiments.train import initial_network, train
from berry_edge.interrupts import Stopped
from berry_edge.rl.config import TRAIN_RUN, DQNConfig, TrainConfig
from berry_edge.runio import Interrupted, RunDir, prepare_run_dir


def register(sub: argparse._SubParsersAction) -> None:
    defaults = TrainConfig()
    p = sub.add_parser(
        "train", help="offline DQN training, classical or BERRY, on error-free hardware",
        description="Train a policy offline on the emulated accelerator without chip faults. "
                    "The DQN trains in float and is deployed on the int8 accelerator by "
                    "post-training quantization (the paper's classical DQN). --mode berry is "
                    "the paper's Algorithm 1: each update averages the gradient of the clean "
                    "pass and of a pass in which the quantized weights of the Q and target "
                    "networks (and the activations) carry fresh random bit errors at rate "
                    "--ber, from the first update on. Every hyperparameter is in the "
                    "resolved config.json of the run.")
    p.add_argument("--mode", choices=("classical", "berry"), default=defaults.mode)
    p.add_argument("--ber", type=float, default=defaults.ber,
                   help=f"BErr_p of the perturbed pass (default {defaults.ber})")
    p.add_argument("--quantization-aware", action="store_true",
                   help="act and take the clean pass through the int8 accelerator with "
                        "straight-through gradients (default: float, post-training "
                        "quantized, as the paper)")
    p.add_argument("--perturb-activations", action=argparse.BooleanOptionalAction,
                   default=defaults.perturb_activations,
                   help="berry mode: flip activation bits too in the perturbed pass "
                        "(default: on, as the paper)")
    p.add_argument("--per-sample-activation-errors", action="store_true",
                   help="berry mode: fresh activation flips for every sample of the batch "
                        "(default: one mask per layer and update, shared by the batch, as "
                        "a persistent activation buffer faults)")
    p.add_argument("--selection", choices=("auto", "error_free", "robust"),
                   default=defaults.selection,
                   help="how best.npz is picked: error-free success on the selection maps, "
                        "or its mean with the success under random bit-error maps at --ber "
                        "(default auto: robust in berry mode, error-free in classical)")
    add_device_arguments(p, TrainConfig.DEVICE_FIELDS, defaults.device)
    p.add_argument("--warmup-updates", type=int, default=defaults.berry_warmup_updates,
                   metavar="N", help="berry mode: N classical updates before BERRY starts, "
                                     "in the same run (default 0: Algorithm 1 as written)")
    p.add_argument("--policy", default=defaults.policy, help="c3f2 or c5f4 (fresh network)")
    p.add_argument("--from", dest="init_from", metavar="NAME|FILE.npz",
                   help="warm start from a policy (e.g. fine-tune the classical policy)")
    p.add_argument("--clip-std", type=float, default=None, metavar="K",
                   help="clip each layer's master weights to +-K std after every step "
                        "(default: 3 in berry mode, off in classical mode; 0 turns it off)")
    p.add_argument("--world", default=defaults.world,
                   help="world name (sim/worlds) or YAML (default %(default)s)")
    p.add_argument("--uav", default=defaults.uav,
                   help="airframe name or YAML (default %(default)s)")
    p.add_argument("--steps", type=int, default=defaults.steps,
                   help="total env steps (default %(default)s)")
    p.add_argument("--seed", type=int, default=defaults.seed,
                   help="seeds the network, exploration, replay and missions "
                        "(default %(default)s)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any other config field, e.g. --set lr=1e-4 (repeatable)")
    p.add_argument("--out", type=output_text, help="run directory (must not exist, or --force)")
    p.add_argument("--force", action="store_true", help="replace an existing run directory")
    p.add_argument("--resume", metavar="RUN_DIR",
                   help="continue an interrupted run with its saved config (other options "
                        "but --no-progress are ignored)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    if args.resume:
        out = Path(args.resume)
        cfg = RunDir(out, TRAIN_RUN).config()
    else:
        if args.out is None:
            raise BerryError("give --out DIR for a new run, or --resume RUN_DIR")
        clip = args.clip_std if args.clip_std is not None else (
            3.0 if args.mode == "berry" else 0)
        cfg = TrainConfig(mode=args.mode, ber=args.ber,
                          quantization_aware=args.quantization_aware,
                          perturb_activations=args.perturb_activations,
                          shared_activation_errors=not args.per_sample_activation_errors,
                          selection=args.selection,
                          device=device_from_args(args, TrainConfig.DEVICE_FIELDS),
                          berry_warmup_updates=args.warmup_updates, policy=args.policy,
                          init_from=args.init_from, world=args.world, uav=args.uav,
                          steps=args.steps, seed=args.seed, weight_clip_std=clip or None)
        cfg = apply_overrides(cfg, args.set)
        initial_network(cfg)  # a bad --policy or --from: one line before --out is made
        out = prepare_run_dir(args.out, args.force,
                              command_line(["train", "--resume", args.out]))
    try:
        summary = train(cfg, out, progress=not args.no_progress, resume=bool(args.resume))
    except (Interrupted, Stopped):
        print(interrupted_message(args.argv, out, cfg), file=sys.stderr)
        return stop_exit_code()
    print(summary_line(cfg, summary))
    warn_if_no_updates(cfg.steps, cfg.learning_starts, "train")
    return 0


def summary_line(cfg: TrainConfig, summary: dict[str, Any]) -> str:
    """What a finished `train` prints: what it trained, how far, and where it is."""
    best = summary["best_selection_success"]
    chosen = ("no selection evaluation, best.npz is the final weights" if best is None
              else f"best selection {'score' if cfg.robust_selection else 'success'} "
                   f"{100 * best:.1f} %")
    start = f"from {cfg.init_from}" if cfg.init_from else f"a fresh {cfg.policy}"
    return (f"trained {cfg.mode}, {start}, in world {cfg.world} with {cfg.uav}: "
            f"{summary['env_steps']} steps, {summary['updates']} updates, "
            f"{summary['episodes']} episodes, {summary['wall_time_s']:g} s; {chosen}\n"
            f"run directory: {summary['out_dir']} (best.npz, last.npz, config.json, "
            "metrics.csv, eval.csv, learning_curve.png)")


def interrupted_message(argv: list[str], out: Path, cfg: TrainConfig) -> str:
    """What an interrupted `train` saved and the command that continues it."""
    run_dir = RunDir(out, TRAIN_RUN)
    state = run_dir.last_checkpoint()
    if state is None or "counters" not in state or "loop/counters" not in state:
        return ("berry-edge: interrupted before the first checkpoint; nothing to resume\n"
                f"start again with: {command_line(argv, '--force')}")
    updates, step = int(state["counters"][0]), int(state["loop/counters"][0])
    return (f"berry-edge: interrupted; {run_dir.state_file} holds update {updates} at step "
            f"{step} of {cfg.steps} (and {out / 'last.npz'} its policy)\n"
            f"resume with: {command_line(['train', '--resume', str(out)])}")


def apply_overrides(cfg: DQNConfig, items: list[str]) -> DQNConfig:
    """KEY=VALUE strings -> a config with those fields replaced, typed by the field: any
    field config.json records (`flat_fields`: the device's among them), validated."""
    fields = {f.name: str(f.type) for f in cfg.flat_fields()}
    parsers = {"bool": lambda t: t.lower() in ("1", "true", "yes"), "int": int, "float": float,
               "str": str}
    changes = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in fields:
            raise BerryError(f"--set {item!r}: unknown field (fields: {', '.join(fields)})")
        kind = fields[key].split("|")[0].strip()
        if "None" in fields[key] and text.lower() in ("none", "null"):
            changes[key] = None
            continue
        try:
            changes[key] = parsers[kind](text)
        except ValueError:
            raise BerryError(f"--set {item!r}: cannot read {text!r} as {kind}") from None
    return type(cfg).from_dict({**cfg.to_dict(), **changes})
