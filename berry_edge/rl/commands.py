"""`berry-edge train --mode classical|berry ... --out DIR`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from berry_edge.cliutil import add_unsigned_argument, add_vdd_argument, print_json
from berry_edge.errors import BerryError
from berry_edge.hw.chip import Chip
from berry_edge.rl.config import LearnConfig, TrainConfig
from berry_edge.rl.ondevice import (
    STATE_FILE,
    Diverged,
    Interrupted,
    check_inputs,
    format_table,
    learn,
)
from berry_edge.rl.train import train
from berry_edge.runio import prepare_run_dir


def register(sub: argparse._SubParsersAction) -> None:
    register_train(sub)
    register_learn(sub)


def register_train(sub: argparse._SubParsersAction) -> None:
    defaults = TrainConfig()
    p = sub.add_parser(
        "train", help="offline DQN training, classical or BERRY, on error-free hardware",
        description="Train a policy offline on the emulated accelerator without chip faults. "
                    "--mode berry is the paper's Algorithm 1: each update averages the "
                    "gradient of a clean pass and of a pass in which the int8 weights of the "
                    "Q and target networks carry fresh random bit errors at rate --ber. "
                    "Every hyperparameter is in the resolved config.json of the run.")
    p.add_argument("--mode", choices=("classical", "berry"), default=defaults.mode)
    p.add_argument("--ber", type=float, default=defaults.ber,
                   help=f"BErr_p of the perturbed pass (default {defaults.ber})")
    p.add_argument("--perturb-activations", action="store_true",
                   help="berry mode: also flip activation bits in the perturbed pass")
    add_unsigned_argument(p)
    p.add_argument("--warmup-updates", type=int, default=defaults.berry_warmup_updates,
                   metavar="N", help="berry mode: N classical updates before BERRY starts, "
                                     "in the same run (default 0)")
    p.add_argument("--policy", default=defaults.policy, help="c3f2 or c5f4 (fresh network)")
    p.add_argument("--from", dest="init_from", metavar="NAME|FILE.npz",
                   help="warm start from a policy (e.g. fine-tune the classical policy)")
    p.add_argument("--clip-std", type=float, default=None, metavar="K",
                   help="clip each layer's master weights to +-K std after every step "
                        "(default: 3 in berry mode, off in classical mode; 0 turns it off)")
    p.add_argument("--world", default=defaults.world)
    p.add_argument("--uav", default=defaults.uav)
    p.add_argument("--steps", type=int, default=defaults.steps, help="total env steps")
    p.add_argument("--seed", type=int, default=defaults.seed)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any other config field, e.g. --set lr=1e-4 (repeatable)")
    p.add_argument("--out", required=True, help="run directory (must not exist, or --force)")
    p.add_argument("--force", action="store_true", help="replace an existing run directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    clip = args.clip_std if args.clip_std is not None else (3.0 if args.mode == "berry" else 0)
    cfg = TrainConfig(mode=args.mode, ber=args.ber, perturb_activations=args.perturb_activations,
                      unsigned_activations=args.unsigned_activations,
                      berry_warmup_updates=args.warmup_updates, policy=args.policy,
                      init_from=args.init_from, world=args.world, uav=args.uav,
                      steps=args.steps, seed=args.seed, weight_clip_std=clip or None)
    cfg = apply_overrides(cfg, args.set).validate()
    out = prepare_run_dir(args.out, args.force)
    print_json(train(cfg, out, progress=not args.no_progress))
    return 0


def apply_overrides(cfg: TrainConfig, items: list[str]) -> TrainConfig:
    """KEY=VALUE strings -> a config with those fields replaced, typed by the field."""
    fields = {f.name: str(f.type) for f in dataclasses.fields(cfg)}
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
    return dataclasses.replace(cfg, **changes)


LEARN_HELP = """\
On-device learning on a faulty chip. The UAV carries die --die of --chip at --vdd and starts
from the shipped offline BERRY policy (--from). While it flies, every inference reads the Q
and target weights through the die's persistent fault map and passes activations through the
faulty activation SRAM; every update is one Double-DQN TD pass on that same hardware, with
gradients taken straight-through the weights the faulty cells returned and applied to the
float master weights (kept, with Adam's state, in the protected nominal-voltage domain); the
new int8 codes are written back through the fault map, so stuck bits stay stuck. No random
bit errors are added: the chip's own faults are the perturbation.

At the end it evaluates, on the same die and the same missions, the on-device policy, the
offline BERRY policy at --vdd and the classical policy at nominal 1 V, and prints the paper's
on-device table. Ctrl-C saves a checkpoint; continue with --resume RUN_DIR.
"""


def register_learn(sub: argparse._SubParsersAction) -> None:
    d = LearnConfig()
    p = sub.add_parser("learn", help="on-device learning on a faulty chip (the main job)",
                       description=LEARN_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--chip", default=d.chip, help=f"chip name or profile YAML (default {d.chip})")
    add_vdd_argument(p)
    p.add_argument("--die", type=int, default=d.die, help="the die / fault map (default 0)")
    p.add_argument("--steps", type=int, default=d.steps,
                   help=f"on-device learning steps (default {d.steps})")
    p.add_argument("--episodes", type=int, default=d.eval_episodes,
                   help=f"evaluation missions per policy (default {d.eval_episodes})")
    p.add_argument("--from", dest="init_from", default=d.init_from,
                   help=f"warm start policy name or FILE.npz (default {d.init_from})")
    p.add_argument("--baseline", default=d.baseline,
                   help=f"policy of the nominal-voltage baseline row (default {d.baseline})")
    p.add_argument("--world", default=d.world, help=f"world name or YAML (default {d.world})")
    p.add_argument("--uav", default=d.uav, help=f"airframe name or YAML (default {d.uav})")
    p.add_argument("--seed", type=int, default=d.seed,
                   help="seeds exploration, replay sampling and the learning missions")
    p.add_argument("--out", help="run directory (default runs/learn-CHIP-VDD-dieD)")
    p.add_argument("--force", action="store_true", help="replace an existing run directory")
    p.add_argument("--resume", metavar="RUN_DIR",
                   help="continue an interrupted run with its saved config (other options "
                        "are ignored)")
    add_unsigned_argument(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_learn)


def _learn(args: argparse.Namespace) -> int:
    if args.resume:
        out = Path(args.resume)
        try:
            cfg = LearnConfig.from_dict(json.loads((out / "config.json").read_text()))
        except (OSError, ValueError) as exc:
            raise BerryError(f"{out}: not a learning run directory ({exc})") from None
        if (out / "report.json").is_file():
            raise BerryError(f"{out} has already finished (report.json is there)")
        if not (out / STATE_FILE).is_file():
            raise BerryError(f"{out} has no checkpoint yet: start it again with --force")
    else:
        vdd = Chip.load(args.chip).parse_vdd(args.vdd)
        cfg = LearnConfig(chip=args.chip, vdd_rel=vdd, die=args.die, steps=args.steps,
                          eval_episodes=args.episodes, init_from=args.init_from,
                          baseline=args.baseline, world=args.world, uav=args.uav, seed=args.seed,
                          unsigned_activations=args.unsigned_activations)
        check_inputs(cfg)
        out = prepare_run_dir(args.out or f"runs/learn-{Path(args.chip).stem}-{vdd:.2f}-die"
                              f"{args.die}", args.force)
    try:
        report = learn(cfg, out, resume=bool(args.resume), progress=not args.no_progress)
    except Interrupted:
        print(f"berry-edge: interrupted; state saved in {out / STATE_FILE}\n"
              f"resume with: berry-edge learn --resume {out}", file=sys.stderr)
        return 130
    except Diverged as exc:
        print(f"berry-edge: training diverged: {exc}", file=sys.stderr)
        return 3
    decoding = ", unsigned activation decoding" if cfg.unsigned_activations else ""
    print(f"on-device learning: {report['chip']} die {report['die']} at {cfg.vdd_rel:g} Vmin, "
          f"{report['uav']}{decoding}, {report['eval_missions']} missions per row (same die and "
          "missions)")
    print(format_table(report["rows"]))
    print(f"\nrun directory: {out} (report.json, table.txt, metrics.csv, learning.png)")
    return 0
