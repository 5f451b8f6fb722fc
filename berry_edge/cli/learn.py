"""`berry-edge learn --chip CHIP --vdd V ...` and `berry-edge learn --resume RUN_DIR`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from berry_edge.cli.device import add_device_arguments, device_argv, device_from_args
from berry_edge.cli.train import apply_overrides
from berry_edge.cli.util import (
    command_line,
    output_text,
    stop_exit_code,
    warn_if_no_updates,
    worker_count,
)
from berry_edge.errors import BerryError, ClusterError
from berry_edge.experiments.learning import Diverged
from berry_edge.experiments.ondevice import (
    REPORT_FILE,
    TABLE_FILE,
    LearnJob,
    check_inputs,
    format_table,
    learn,
)
from berry_edge.experiments.ondevice_dies import (
    die_configs,
    die_dir,
    format_dies_table,
    learn_dies,
)
from berry_edge.interrupts import Stopped
from berry_edge.rl.config import LEARN_RUN, LearnConfig
from berry_edge.rl.ondevice import first_window_steps
from berry_edge.runio import STATE_FILE, Interrupted, RunDir, prepare_run_dir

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
on-device table. The device options (--weights-only to --remap-activations) hold while
learning and in the table: the faults and the decoding in every row, the protection in the
rows at --vdd (steering acts on the learner's write-backs only). Ctrl-C saves a checkpoint;
continue with --resume RUN_DIR.

--dies K learns on dies --die .. --die + K - 1, each its own UAV and run directory
(RUN_DIR/die-D), on --workers processes, and prints the table over the dies: per die the
offline and on-device success on that die's missions with their paired difference, and the
mean with the spread. --resume continues such a job die by die. With --scheduler
tcp://host:8786 each die is a task on that Dask cluster (docs/cluster.md): its run directory
comes back into RUN_DIR/die-D with the same files as a local run; a die cut short there
starts again when the job is resumed.
"""


def register(sub: argparse._SubParsersAction) -> None:
    d = LearnConfig()
    p = sub.add_parser("learn", help="on-device learning on a faulty chip (the main job)",
                       description=LEARN_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_device_arguments(p, LearnConfig.DEVICE_FIELDS, d.device)
    p.add_argument("--dies", type=int, default=d.dies,
                   help="learn on this many dies from --die on, side by side (default 1)")
    p.add_argument("--guard-window", type=int, default=d.guard_window,
                   help="missions per window of the self-judging learner: weights frozen per "
                        "window, the best kept by a one-sided test on the UAV's own "
                        f"missions, rollback when worse (default {d.guard_window}; 0: off)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any other learning config field, e.g. --set lr=3e-5")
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
                   help="seeds exploration, replay sampling and the learning missions "
                        "(default %(default)s)")
    p.add_argument("--out", type=output_text,
                   help="run directory (default runs/learn-CHIP-VDD-dieD)")
    p.add_argument("--force", action="store_true", help="replace an existing run directory")
    p.add_argument("--resume", metavar="RUN_DIR",
                   help="continue an interrupted run with its saved config (other options "
                        "but --workers, --scheduler, --no-progress and --no-keep-checkpoint "
                        "are ignored)")
    p.add_argument("--keep-checkpoint", action=argparse.BooleanOptionalAction, default=True,
                   help=f"keep the resume checkpoint ({STATE_FILE}) of a finished run; "
                        "--no-keep-checkpoint deletes it once report.json and table.txt are "
                        "written (default: keep)")
    p.add_argument("--workers", type=worker_count, default=None,
                   help="processes for the dies of --dies and for the final evaluation, also "
                        "with --resume (default: all cores)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="with --dies: run each die as a task on this Dask scheduler "
                        "(tcp://host:8786) instead of --workers processes, also with --resume")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_learn)


def _learn(args: argparse.Namespace) -> int:
    if args.resume:
        out = Path(args.resume)
        cfg = RunDir(out, LEARN_RUN).config()
    else:
        for flag, value in (("--steps", args.steps), ("--episodes", args.episodes)):
            if value < 1:
                raise BerryError(f"{flag} must be >= 1, got {value}")
        device = device_from_args(args, LearnConfig.DEVICE_FIELDS, LearnConfig().device)
        cfg = LearnConfig(device=device, steps=args.steps, eval_episodes=args.episodes,
                          init_from=args.init_from, baseline=args.baseline, world=args.world,
                          uav=args.uav, seed=args.seed, dies=args.dies,
                          guard_window=args.guard_window)
        cfg = apply_overrides(cfg, args.set)
    if args.scheduler is not None and cfg.dies < 2:
        raise BerryError("--scheduler runs the dies of --dies K (K >= 2) on a Dask cluster; "
                         "one die runs here")
    job = check_inputs(cfg)  # the one check of the job's inputs, before anything is written
    if not args.resume:
        out = Path(args.out or default_out(cfg))
        out = prepare_run_dir(out, args.force, command_line(["learn", "--resume", str(out)]))
        if not warn_if_no_updates(cfg.steps, cfg.learning_starts, "learn"):
            warn_if_no_window_closes(cfg)
    try:
        if cfg.dies > 1:
            return _learn_dies(job, out, args)
        report = learn(job, out, resume=bool(args.resume), progress=not args.no_progress,
                       workers=args.workers)
        dropped = drop_checkpoints(out, cfg) if not args.keep_checkpoint else []
    except (Interrupted, Stopped):
        print(interrupted_message(args.argv, out, cfg, args.scheduler), file=sys.stderr)
        return stop_exit_code()
    except Diverged as exc:
        print(f"berry-edge: training diverged: {exc}", file=sys.stderr)
        return 3
    print(f"on-device learning: {report['chip']} die {report['die']} at "
          f"{cfg.device.vdd_rel:g} Vmin, {report['uav']}{device_options(cfg)}, "
          f"{report['eval_missions']} missions per row (same die and missions)")
    print(format_table(report["rows"]))
    print(f"\nrun directory: {out} (report.json, table.txt, metrics.csv, learning.png)")
    if dropped:
        print(f"checkpoint deleted ({STATE_FILE}, --no-keep-checkpoint)")
    return 0


def default_out(cfg: LearnConfig) -> str:
    """The run directory of a run not given --out: runs/learn-CHIP-VDD-dieD (-diesA-B)."""
    die = cfg.device.die
    dies = f"dies{die}-{die + cfg.dies - 1}" if cfg.dies > 1 else f"die{die}"
    return f"runs/learn-{Path(cfg.device.chip).stem}-{cfg.device.vdd_rel:.2f}-{dies}"


def device_options(cfg: LearnConfig) -> str:
    """The device options a finished run had beyond the chip, vdd and die (", " and their
    flags, as --unsigned-activations), or nothing."""
    options = [f for f in LearnConfig.DEVICE_FIELDS if f not in ("chip", "vdd_rel", "die")]
    given = device_argv(cfg.device, options, LearnConfig().device)
    return f", {' '.join(given)}" if given else ""


def drop_checkpoints(out: Path, cfg: LearnConfig) -> list[Path]:
    """Deletes the resume checkpoint of a finished run (each die's with --dies), only where
    the run's report.json is written, and returns the files deleted."""
    dirs = ([die_dir(out, c.device.die) for c in die_configs(cfg)] if cfg.dies > 1 else [out])
    dropped = []
    for run_dir in dirs:
        state = run_dir / STATE_FILE
        if (run_dir / REPORT_FILE).is_file() and (run_dir / TABLE_FILE).is_file() \
                and state.is_file():
            state.unlink()
            dropped.append(state)
    return dropped


def warn_if_no_window_closes(cfg: LearnConfig) -> None:
    """With the guard, no update runs before its first window closes: a run too short for
    that window, if its missions reach their goal, is said on stderr before it starts."""
    needed = first_window_steps(cfg)
    if cfg.steps < needed:
        print(f"berry-edge: warning: with the guard, updates wait until a window of "
              f"{cfg.guard_window} missions closes, and a mission that reaches its goal takes "
              f"at least {needed // cfg.guard_window} legs in world {cfg.world}, so the first "
              f"window needs at least {needed} steps and --steps {cfg.steps} ends before: the run "
              "likely takes no update and deploys its warm start; give learn more --steps or "
              "a smaller --guard-window (0: off)", file=sys.stderr)


def resume_command(out: Path, scheduler: str | None = None) -> str:
    """The command that continues the run in `out` (on the same cluster, if one ran it)."""
    return command_line(["learn", "--resume", str(out),
                         *(["--scheduler", scheduler] if scheduler else [])])


def interrupted_message(argv: list[str], out: Path, cfg: LearnConfig,
                        scheduler: str | None = None) -> str:
    """What an interrupted `learn` saved and the command that continues it."""
    resume = f"resume with: {resume_command(out, scheduler)}"
    if cfg.dies > 1 and scheduler:
        return (f"berry-edge: interrupted; the finished dies are kept in {out / 'die-D'} "
                f"(those cut short on the cluster start again)\n{resume}")
    if cfg.dies > 1:
        return (f"berry-edge: interrupted; each die's run keeps its last checkpoint in "
                f"{out / 'die-D' / STATE_FILE}\n{resume}")
    state = RunDir(out, LEARN_RUN).last_checkpoint()
    progress = json.loads(str(state["progress"])) if state and "progress" in state else None
    if progress is None:
        return ("berry-edge: interrupted before the first checkpoint; nothing to resume\n"
                f"start again with: {command_line(argv, '--force')}")
    done = int(progress["env_step"])
    phase = ("after learning (in the final evaluation or the report); {} holds the finished "
             "learning" if done >= cfg.steps
             else f"while learning; {{}} holds step {done} of {cfg.steps} (episode "
                  f"{int(progress['episode'])})")
    return (f"berry-edge: interrupted {phase.format(out / STATE_FILE)}\n"
            f"{resume}")


def _learn_dies(job: LearnJob, out: Path, args: argparse.Namespace) -> int:
    cfg = job.cfg
    try:
        report = learn_dies(job, out, resume=bool(args.resume), workers=args.workers,
                            progress=not args.no_progress, scheduler=args.scheduler)
    except ClusterError as exc:  # the finished dies are kept: --resume continues the job
        exc.resume = resume_command(out, args.scheduler)
        raise
    dropped = drop_checkpoints(out, cfg) if not args.keep_checkpoint else []
    print(f"on-device learning on {cfg.dies} dies of {report['chip']} at "
          f"{cfg.device.vdd_rel:g} Vmin, {report['uav']}{device_options(cfg)}, "
          f"{report['eval_missions']} missions per die and policy (each die's rows on its own "
          "missions)")
    print(format_dies_table(report))
    print(f"\nrun directory: {out} (report.json, table.txt, learning.png; die-D/: each die's "
          "run)")
    if dropped:
        print(f"checkpoints deleted ({len(dropped)} x die-D/{STATE_FILE}, --no-keep-checkpoint)")
    return 0
