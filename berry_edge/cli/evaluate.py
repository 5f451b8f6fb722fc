"""`berry-edge evaluate --policy P (--chip C --vdd V | --ber P) [--maps K] [--episodes E]`,
`berry-edge sweep robustness|chips|voltage|protection --policies P... --out DIR` and
`berry-edge tune-vdd --chip C --policy P [--die D | --dies K]`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from berry_edge.blas import available_cores
from berry_edge.cli.device import add_device_arguments, device_from_args
from berry_edge.cli.util import (
    command_line,
    emit,
    output_path,
    stop_exit_code,
    worker_count,
)
from berry_edge.constants import REFERENCE_CHIP, ROBUST_FRACTION
from berry_edge.errors import BerryError, ClusterError
from berry_edge.experiments.evaluate import (
    CASE_DEVICE_FIELDS,
    MAX_MAPS,
    Case,
    check_count,
    evaluate,
)
from berry_edge.hw.chip import Chip
from berry_edge.interrupts import Stopped
from berry_edge.runio import write_csv, write_text_atomic


def register(sub: argparse._SubParsersAction) -> None:
    register_evaluate(sub)
    register_sweep(sub)
    register_tune(sub)


SWEEP_DEVICE_FIELDS = ("unsigned_activations",)
"""The device options of a sweep (its grid sets the chips, voltages and protection)."""
TUNE_DEVICE_FIELDS = tuple(f for f in CASE_DEVICE_FIELDS
                           if f not in ("vdd_rel", "activation_faults"))
"""The device options of tune-vdd (it searches the vdd; its dies are its own option)."""


def _add_deployment_arguments(p: argparse.ArgumentParser) -> None:
    """Where the missions are flown and how many at once: shared by evaluate, sweep and
    tune-vdd."""
    p.add_argument("--world", default="medium",
                   help="world name (sim/worlds) or YAML (default %(default)s)")
    p.add_argument("--uav", default="crazyflie",
                   help="airframe name or YAML (default %(default)s)")
    p.add_argument("--workers", type=worker_count, default=available_cores(),
                   help="processes, >= 1 (default: all cores)")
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
    p.add_argument("--ber", type=float, help="random bit-error rate p in [0, 1] instead of a chip")
    p.add_argument("--maps", type=int, default=10, help="fault maps (dies) K (default 10)")
    p.add_argument("--episodes", type=int, default=10, help="missions per map E (default 10)")
    add_device_arguments(p, CASE_DEVICE_FIELDS)
    _add_deployment_arguments(p)
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--out", type=output_path, metavar="FILE.csv", help="write the per-episode rows")
    p.set_defaults(func=_evaluate)


def _evaluate(args: argparse.Namespace) -> int:
    if (args.chip is None) == (args.ber is None):
        raise BerryError("give either --chip CHIP --vdd V, or --ber P")
    if args.chip is not None and args.vdd_rel is None:
        raise BerryError("--chip needs --vdd")
    if args.chip is None and args.vdd_rel is not None:
        raise BerryError("--vdd goes with --chip (with --ber the voltage follows from p)")
    device = device_from_args(args, CASE_DEVICE_FIELDS)
    if args.out is not None and args.out.exists():
        raise BerryError(f"{args.out} already exists: not overwriting it")
    case = Case(policy=args.policy, device=device, ber=args.ber, world=args.world,
                uav=args.uav, episodes=args.episodes)
    try:
        rows, summary = evaluate(case, args.maps, workers=args.workers,
                                 scheduler=args.scheduler, progress=not args.json)
    except Stopped:
        print("berry-edge: interrupted; evaluate keeps nothing until every map is flown (for "
              f"a resumable run use sweep)\nstart again with: {command_line(args.argv)}",
              file=sys.stderr)
        return stop_exit_code()
    if args.out is not None:
        write_rows(args.out, rows)
        summary["rows_csv"] = str(args.out)
    emit({"summary": summary} if args.json else summary, args.json, "evaluation")
    if args.ber is not None and not args.json:
        print(ber_voltage_note(summary["ber"], summary["vdd_rel"]))
    return 0


def ber_voltage_note(ber: float, vdd_rel: float) -> str:
    """Why a --ber case reports a vdd_rel and savings: the voltage chip 1's curve maps p to."""
    where = ("nominal, as for p = 0" if ber == 0 else
             f"{vdd_rel:.6g} Vmin, where {REFERENCE_CHIP}'s BER curve reaches p = {ber:g}")
    return (f"note: with --ber the flight chain runs at {where} (the paper's mapping): the "
            f"vdd_rel above, and energy_savings_vs_nominal is {REFERENCE_CHIP}'s at it")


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
                    "two voltages; voltage: both chips across voltage; protection: both chips "
                    "from 0.77 down to 0.64 Vmin with each protection scheme (none, unsigned "
                    "decoding, ECC on weights / on weights and activations, write-verify, "
                    "combinations), the lowest robust voltage of each and the energy there. "
                    "One file per (case, map) task in DIR/tasks: re-running the same command "
                    "resumes.")
    p.add_argument("grid", choices=sorted(GRIDS))
    p.add_argument("--policies", nargs="+", required=True, help="policy names or files")
    p.add_argument("--maps", type=int, default=100, help="fault maps per point (default 100)")
    p.add_argument("--episodes", type=int, default=2, help="missions per map (default 2)")
    add_device_arguments(p, SWEEP_DEVICE_FIELDS)
    _add_deployment_arguments(p)
    p.add_argument("--out", type=output_path, required=True,
                   help="sweep directory (resumed if it exists)")
    p.add_argument("--force", action="store_true",
                   help="replace an --out that another command or another grid made")
    p.set_defaults(func=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    from berry_edge.experiments.sweep import (
        GRIDS,
        check_sweep,
        claim_sweep_dir,
        run_sweep,
        tasks_done,
    )
    from berry_edge.experiments.sweep_report import markdown, plot_protection

    base = Case(policy=args.policies[0], device=device_from_args(args, SWEEP_DEVICE_FIELDS),
                world=args.world, uav=args.uav, episodes=args.episodes)
    cases = GRIDS[args.grid](args.policies, base)
    check_sweep(cases, args.maps)
    claim_sweep_dir(args.out, args.grid, args.force)
    try:
        summaries = run_sweep(cases, args.maps, args.out, args.workers, args.scheduler)
    except Stopped:
        print(f"berry-edge: interrupted; {tasks_done(args.out)} of {len(cases) * args.maps} "
              f"tasks are saved in {args.out / 'tasks'}\ncontinue with the same command: "
              f"{command_line(args.argv)}", file=sys.stderr)
        return stop_exit_code()
    table = markdown(args.grid, summaries, cases)
    write_text_atomic(args.out / "table.md", table)
    if args.grid == "protection":
        plot_protection(summaries, cases, args.out / "success_vs_voltage.png")
    print(table)
    return 0


TUNE_HELP = f"""\
The lowest supply at which a policy still meets its target on one die (or each of K dies).
The target is a fraction of the policy's success rate on the same die at nominal supply
(--target, default {ROBUST_FRACTION:g}) or the paper's criterion, at most --within-points
percentage points below it. Each voltage is decided with --confidence: missions are flown in
batches (the same missions at every voltage) until the Wilson interval of the success rate
lies above or below the target, or --max-missions is reached (then the point estimate
decides and the result says "undecided"). A bisection over a 0.01 Vmin grid from the chip's
lowest profiled voltage to --high finds the voltage in about six decided steps, because a
die's faulty cells at a lower voltage include those at a higher one. Prints the voltage, its
success rate with the interval, the processing energy savings (protection overheads
included), the mission energy and the missions per battery there. With --scheduler and
--dies K, each die's search is one task on the Dask cluster (docs/cluster.md); the reports
are the same as here.
"""


def register_tune(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune-vdd", help="the lowest voltage at which a policy meets a target "
                       "on a die", description=TUNE_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="bundled policy name or FILE.npz")
    add_device_arguments(p, TUNE_DEVICE_FIELDS, required=("chip",))
    dies = p.add_mutually_exclusive_group()
    dies.add_argument("--die", type=int, help="the die (default 0)")  # None: argparse sees
    # a --die 0 given with --dies only if its default is not 0
    dies.add_argument("--dies", type=int, metavar="K", help="dies 0..K-1, each on its own")
    p.add_argument("--target", type=float, default=None,
                   help="fraction of the nominal success rate to keep (default "
                        f"{ROBUST_FRACTION:g})")
    p.add_argument("--within-points", type=float, default=None, metavar="X",
                   help="instead: at most X points below the nominal rate (the paper: 1)")
    p.add_argument("--confidence", type=float, default=0.95,
                   help="confidence of each decision (default 0.95)")
    p.add_argument("--max-missions", type=int, default=400,
                   help="mission budget per voltage (default 400)")
    p.add_argument("--batch", type=int, default=50, help="missions per batch (default 50)")
    p.add_argument("--high", default="1.0", help="top of the search grid in Vmin (default 1.0)")
    _add_deployment_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_tune)


def _tune(args: argparse.Namespace) -> int:
    from berry_edge.experiments.backends import KEPT
    from berry_edge.experiments.tune import Target, tune_dies

    if args.target is not None and args.within_points is not None:
        raise BerryError("give --target or --within-points, not both")
    target = (Target(fraction=None, within_points=args.within_points)
              if args.within_points is not None
              else Target(fraction=ROBUST_FRACTION if args.target is None else args.target))
    chip = Chip.load(args.chip)
    case = Case(policy=args.policy, device=device_from_args(args, TUNE_DEVICE_FIELDS),
                world=args.world, uav=args.uav)
    if args.dies is not None:
        check_count("--dies", args.dies, MAX_MAPS)
    dies = range(args.dies) if args.dies is not None else [args.die or 0]
    high, found = chip.parse_vdd(args.high, "--high"), {}
    try:
        for i, report in tune_dies(case, dies, target, high=high, confidence=args.confidence,
                                   batch=args.batch, max_missions=args.max_missions,
                                   workers=args.workers, scheduler=args.scheduler):
            found[i] = report
    except Stopped:
        print(f"berry-edge: interrupted; {nothing_kept(len(found), len(dies))}\nstart again "
              f"with: {command_line(args.argv)}", file=sys.stderr)
        return stop_exit_code()
    except ClusterError as exc:  # a lost cluster's "tasks ... are kept" is not true here
        if not str(exc).endswith(KEPT):
            raise
        raise ClusterError(f"{str(exc).removesuffix(KEPT)}; "
                           f"{nothing_kept(len(found), len(dies))}") from None
    reports = [found[i] for i in range(len(dies))]
    if args.json:
        emit({"dies": reports} if len(reports) > 1 else reports[0], True, "")
        return 0
    for r in reports:
        print(format_tune(r))
    if len(reports) > 1:
        print(format_dies_summary(reports))
    return 0


def nothing_kept(searched: int, dies: int) -> str:
    """What a tune-vdd stopped before its end keeps: nothing, whatever it had searched."""
    count = f" ({searched} of {dies} dies searched)" if dies > 1 else ""
    return f"tune-vdd writes no file, so nothing is kept{count}"


def format_dies_summary(reports: list[dict]) -> str:
    """The closing line of tune-vdd --dies K: the range of the dies' lowest voltages and on
    how many dies no voltage of the grid meets the target."""
    found = [r["lowest_vdd_rel"] for r in reports if r["lowest_vdd_rel"] is not None]
    n, missing = len(reports), len(reports) - len(found)
    if not found:
        return f"over {n} dies: no voltage of the grid meets the target on any die"
    where = ("every die meets the target somewhere on the grid" if missing == 0 else
             f"no voltage of the grid meets the target on {missing} of the {n} dies")
    return f"over {n} dies: lowest voltage {min(found):g} to {max(found):g} Vmin ({where})"


UNDECIDED = " (undecided)"
"""How tune's verdict marks a voltage the mission budget left undecided."""


def verdict_text(verdict: str) -> str:
    """A voltage's verdict for the text output: an undecided one says what decided it."""
    if verdict.endswith(UNDECIDED):
        return (f"{verdict.removesuffix(UNDECIDED)} on the point estimate, undecided at "
                "--max-missions")
    return verdict


def searched_text(r: dict) -> str:
    """How many voltages the search flew and how many of them it decided."""
    undecided = sum(p["verdict"].endswith(UNDECIDED) for p in r["probes"])
    if not undecided:
        return f"{r['evaluations']} voltages decided, {r['missions_flown']} missions flown"
    return (f"{r['evaluations']} voltages searched ({r['evaluations'] - undecided} decided, "
            f"{undecided} undecided at --max-missions), {r['missions_flown']} missions flown")


def format_tune(r: dict) -> str:
    head = (f"{r['policy']} on {r['chip']} die {r['die']}: target {r['target']} "
            f"({100 * r['threshold']:.1f} %; nominal {100 * r['reference_success_rate']:.1f} %, "
            f"95 % CI {100 * r['reference_ci'][0]:.1f}-{100 * r['reference_ci'][1]:.1f})")
    if r["lowest_vdd_rel"] is None:
        return head + f"\n  meets the target at no voltage of the grid\n  {searched_text(r)}"
    lo, hi = r["success_ci"]
    below = r["next_lower_vdd_rel"]
    return "\n".join([
        head,
        f"  lowest voltage {r['lowest_vdd_rel']:g} Vmin ({verdict_text(r['verdict'])}; success "
        f"{100 * r['success_rate']:.1f} %, {100 * r['confidence']:.0f} % CI {100 * lo:.1f}-"
        f"{100 * hi:.1f}; faulty cells {100 * r['ber']:.3g} %)"
        + (f"; {below:g} Vmin misses" if below is not None else ""),
        f"  processing energy savings {r['energy_savings_vs_nominal']:.2f}x, mission "
        f"{r['flight_energy_J']:.2f} J, {r['missions_per_battery']:.1f} missions per battery",
        f"  {searched_text(r)}"])
