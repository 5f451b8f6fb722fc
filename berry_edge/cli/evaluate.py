"""`berry-edge evaluate --policy P (--chip C --vdd V | --ber P) [--maps K] [--episodes E]`
and `berry-edge sweep robustness|chips|voltage --policies P... --out DIR`."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from berry_edge.cli.util import add_unsigned_argument, add_vdd_argument, emit
from berry_edge.errors import BerryError
from berry_edge.experiments.evaluate import Case, evaluate
from berry_edge.hw.chip import Chip
from berry_edge.runio import write_csv


def register(sub: argparse._SubParsersAction) -> None:
    register_evaluate(sub)
    register_sweep(sub)


def _add_deployment_arguments(p: argparse.ArgumentParser) -> None:
    """Where the missions are flown and on what: shared by evaluate and sweep."""
    p.add_argument("--world", default="medium")
    p.add_argument("--uav", default="crazyflie")
    add_unsigned_argument(p)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="processes (default: all cores)")
    p.add_argument("--scheduler", help="Dask scheduler address (tcp://host:8786) instead of "
                                       "local processes")


def register_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate", help="deploy a policy on faulty hardware and fly seeded missions",
        description="Load the policy into the emulated accelerator on dies 0..K-1 of a chip at "
                    "--vdd (each die's persistent fault map corrupts every weight and "
                    "activation read), or on K random bit-error maps at rate --ber, and fly E "
                    "missions per map. Maps and missions depend only on their index, so two "
                    "policies are compared on the same ones.")
    p.add_argument("--policy", required=True, help="bundled policy name or FILE.npz")
    p.add_argument("--chip", help="bundled chip name or profile YAML")
    add_vdd_argument(p, default=None, extra="with --chip: ")
    p.add_argument("--ber", type=float, help="random bit-error rate p in [0, 1] instead of a chip")
    p.add_argument("--maps", type=int, default=10, help="fault maps (dies) K (default 10)")
    p.add_argument("--episodes", type=int, default=10, help="missions per map E (default 10)")
    p.add_argument("--weights-only", action="store_true",
                   help="fault the weights only (default: weights and activations)")
    _add_deployment_arguments(p)
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--out", type=Path, metavar="FILE.csv", help="write the per-episode rows")
    p.set_defaults(func=_evaluate)


def _evaluate(args: argparse.Namespace) -> int:
    if (args.chip is None) == (args.ber is None):
        raise BerryError("give either --chip CHIP --vdd V, or --ber P")
    vdd = None
    if args.chip is not None:
        if args.vdd is None:
            raise BerryError("--chip needs --vdd")
        vdd = Chip.load(args.chip).parse_vdd(args.vdd)
    elif args.vdd is not None:
        raise BerryError("--vdd goes with --chip (with --ber the voltage follows from p)")
    if args.out is not None and args.out.exists():
        raise BerryError(f"{args.out} already exists: not overwriting it")
    case = Case(policy=args.policy, chip=args.chip, vdd_rel=vdd, ber=args.ber, world=args.world,
                uav=args.uav, episodes=args.episodes, activation_faults=not args.weights_only,
                unsigned_activations=args.unsigned_activations)
    rows, summary = evaluate(case, args.maps, workers=args.workers, scheduler=args.scheduler,
                             progress=not args.json)
    if args.out is not None:
        write_rows(args.out, rows)
        summary["rows_csv"] = str(args.out)
    emit({"summary": summary} if args.json else summary, args.json, "evaluation")
    return 0


def write_rows(path: Path, rows: list[dict]) -> None:
    """Per-episode rows as CSV, written atomically."""
    try:
        write_csv(path, rows)
    except OSError as exc:
        raise BerryError(f"cannot write {path}: {exc.strerror}") from None


def register_sweep(sub: argparse._SubParsersAction) -> None:
    from berry_edge.experiments.sweep import GRIDS

    p = sub.add_parser(
        "sweep", help="the paper's tables as grids of evaluation tasks (resumable)",
        description="robustness: success rate at random BER p in {0 .. 10%}, weights + "
                    "activations and weights only; chips: both profiled chips at the paper's "
                    "two voltages; voltage: both chips across voltage. One file per (case, map) "
                    "task in DIR/tasks: re-running the same command resumes.")
    p.add_argument("grid", choices=sorted(GRIDS))
    p.add_argument("--policies", nargs="+", required=True, help="policy names or files")
    p.add_argument("--maps", type=int, default=100, help="fault maps per point (default 100)")
    p.add_argument("--episodes", type=int, default=2, help="missions per map (default 2)")
    _add_deployment_arguments(p)
    p.add_argument("--out", type=Path, required=True, help="sweep directory (resumed if it exists)")
    p.set_defaults(func=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    from berry_edge.experiments.sweep import GRIDS, markdown, run_sweep

    base = Case(policy=args.policies[0], world=args.world, uav=args.uav,
                episodes=args.episodes, unsigned_activations=args.unsigned_activations)
    cases = GRIDS[args.grid](args.policies, base)
    summaries = run_sweep(cases, args.maps, args.out, args.workers, args.scheduler)
    table = markdown(args.grid, summaries)
    (args.out / "table.md").write_text(table)
    print(table)
    return 0
