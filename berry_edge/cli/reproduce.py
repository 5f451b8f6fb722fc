"""`berry-edge reproduce TABLE... | all [--maps 500] [--episodes E] [--out DIR] [--quick] ...`."""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import replace
from pathlib import Path

from berry_edge.blas import available_cores
from berry_edge.cli.device import add_device_arguments, device_argv, device_from_args
from berry_edge.cli.util import command_line, output_path
from berry_edge.experiments.reproduce import (
    TABLES,
    Budget,
    Policies,
    ReproduceStopped,
    reproduce,
)
from berry_edge.experiments.reproduce.policies import parse_policy_files
from berry_edge.experiments.reproduce.runner import TASKS_DIR
from berry_edge.interrupts import Stopped

HELP = """\
Regenerate the BERRY paper's tables and put every number side by side with the paper's:
our value with a 95 % interval (bootstrap over fault maps), the paper's, the difference and
a verdict (agrees / differs, with the reason). Each table is a grid of evaluation tasks over
fault maps (and, for on-device, one learning run per die of chip 2), stored one file per
task in DIR/tasks: kill it at any moment and re-run the same command to continue; the
numbers come out the same bit for bit. Tables that share a case share its tasks.

Writes DIR/TABLE/{report.md, comparison.csv, missions.csv, summary.csv, *.png} and, for
several tables, the index DIR/report.md. A table that needs a policy that is not shipped
marks those numbers `not run` and prints the `berry-edge train` command that makes it; put
the file in policies/NAME.npz (or pass --policy NAME=FILE) and re-run.

tables:
""" + "\n".join(f"  {name:<13} {t.reproduces}" for name, t in TABLES.items()) + """
  all           every table above

--scheduler tcp://host:8786 sends every task, the learning runs and the evaluation tasks
together, to an existing Dask cluster (the `dask` extra; docs/cluster.md): the outputs are
written here, as locally.
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="regenerate the paper's tables, each number against "
                       "the paper's (resumable)", description=HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("tables", nargs="+", metavar="TABLE", choices=[*TABLES, "all"],
                   help="one or more of: " + ", ".join(TABLES) + "; or all")
    p.add_argument("--maps", type=int, help="fault maps per case (default: the paper's 500; "
                                            "--quick: 4)")
    p.add_argument("--episodes", type=int, help="missions per map (default 2)")
    p.add_argument("--dies", type=int, help="on-device: dies of chip 2 (default 10; --quick: 2)")
    p.add_argument("--out", type=output_path, default=Path("results/paper"),
                   help="output directory, resumed if it exists (default results/paper)")
    p.add_argument("--force", action="store_true",
                   help="write into an --out of another budget (its tables and index are "
                        "rewritten, its task files reused) or replace one another command made")
    p.add_argument("--quick", action="store_true",
                   help="smoke budget (4 maps x 2 missions, 2 dies, a tenth of the learning "
                        "steps): the whole paper in minutes, marked as a smoke run everywhere")
    p.add_argument("--policy", action="append", default=[], metavar="NAME=FILE",
                   help="use FILE for the policy NAME (e.g. a freshly trained "
                        "c3f2-berry-sparse) instead of policies/NAME.npz (repeatable)")
    add_device_arguments(p, Budget.DEVICE_FIELDS)
    p.add_argument("--workers", type=int, default=available_cores(),
                   help="processes (default: all cores)")
    p.add_argument("--scheduler", help="Dask scheduler address (tcp://host:8786) for the "
                                       "tasks (docs/cluster.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_reproduce)


def _reproduce(args: argparse.Namespace) -> int:
    tables = list(TABLES) if "all" in args.tables else list(dict.fromkeys(args.tables))
    budget = Budget.smoke() if args.quick else Budget()
    given = {k: v for k, v in (("maps", args.maps), ("episodes", args.episodes),
                               ("dies", args.dies)) if v is not None}
    budget = replace(budget, device=device_from_args(args, Budget.DEVICE_FIELDS), **given)
    command = _command(args)
    budget.validate()  # bad input: its one line, not after the banner
    print(budget.label)
    try:
        outcomes = reproduce(tables, budget, args.out, workers=args.workers,
                             scheduler=args.scheduler,
                             policies=Policies(parse_policy_files(args.policy)),
                             progress=not args.no_progress, command=command,
                             force=args.force)
    except ReproduceStopped as exc:
        print(interrupted_message(exc, args.argv), file=sys.stderr)
        return exc.exit_code
    except Stopped as exc:  # while planning and checking the tables
        print(f"berry-edge: interrupted before any task ran; the task files already in "
              f"{args.out / TASKS_DIR} stay\ncontinue with the same command: "
              f"{command_line(args.argv)}", file=sys.stderr)
        return exc.exit_code
    for o in outcomes:
        pred = o.predicted
        print(f"{o.table}: {o.numbers} paper numbers, {sum(o.fitted.values())} fitted; of "
              f"{sum(pred.values())} predicted {pred['agrees']} agree, {pred['unresolved']} "
              f"unresolved, {pred['differs']} differ, {pred['not run']} not run ({o.report})")
    if len(outcomes) > 1:
        print(f"index: {args.out / 'report.md'}")
    return 0


def interrupted_message(exc: ReproduceStopped, argv: list[str]) -> str:
    """What an interrupted `reproduce` kept and the command that continues it."""
    learning = (f"; {exc.learning} learning run{'s' * (exc.learning != 1)} under way "
                f"keep{'s' * (exc.learning == 1)} {'its' if exc.learning == 1 else 'their'} "
                "checkpoint" if exc.learning else "")
    return (f"berry-edge: interrupted; {exc.kept} of {exc.total} tasks are kept in "
            f"{exc.store}{learning}\ncontinue with the same command: {command_line(argv)}")


def _command(args: argparse.Namespace) -> str:
    """The command line that re-runs (or resumes) this run, for its reports."""
    words = [*args.tables]
    for flag, value in (("--maps", args.maps), ("--episodes", args.episodes),
                        ("--dies", args.dies)):
        if value is not None:
            words += [flag, str(value)]
    words += ["--quick"] * args.quick
    words += device_argv(device_from_args(args, Budget.DEVICE_FIELDS), Budget.DEVICE_FIELDS)
    for item in args.policy:
        words += ["--policy", item]
    words += ["--out", str(args.out)]
    return "berry-edge reproduce " + shlex.join(words)
