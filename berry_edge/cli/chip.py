"""`berry-edge chip list` and `berry-edge chip show CHIP [--vdd V] [--die D] [--json] [--plot]`."""

from __future__ import annotations

import argparse
from pathlib import Path

from berry_edge.cli.util import add_group, add_vdd_argument, emit
from berry_edge.hw.chip import Chip
from berry_edge.hw.report import chip_report, plot_chip
from berry_edge.reference import sweep_points
from berry_edge.resources import bundled_names


def register(sub: argparse._SubParsersAction) -> None:
    chip_sub = add_group(sub, "chip", "profiled chips: list them, show one at a voltage")
    lst = chip_sub.add_parser("list", help="the bundled chip profiles")
    lst.set_defaults(func=_list)
    show = chip_sub.add_parser(
        "show", help="BER, observed flip rate and energy savings of one die at a voltage",
        description="Generate the die's persistent fault map at --vdd on an SRAM spanning the "
                    "chip's geometry and report what it holds.")
    show.add_argument("chip", help="bundled name (chip1, chip2) or path to a profile YAML")
    add_vdd_argument(show)
    show.add_argument("--die", type=int, default=0, help="fault map (die) index (default 0)")
    show.add_argument("--json", action="store_true", help="print one JSON object")
    show.add_argument("--plot", type=Path, metavar="FILE.png",
                      help="draw the BER curve and a section of the fault map")
    show.set_defaults(func=_show)
    ecc = chip_sub.add_parser(
        "ecc", help="where SECDED ECC holds on the chip: measured vs the binomial model",
        description="Write random words into ECC SRAMs on dies 0..K-1 at each voltage and "
                    "count the words the decoder corrected, flagged, or returned wrong, "
                    "against the independent-bit binomial prediction.")
    ecc.add_argument("chip", help="bundled name (chip1, chip2) or path to a profile YAML")
    ecc.add_argument("--vdd", nargs="+", default=["0.77", "0.73", "0.70", "0.68", "0.66"],
                     help="voltages (default 0.77 0.73 0.70 0.68 0.66)")
    ecc.add_argument("--dies", type=int, default=5, help="dies per voltage (default 5)")
    ecc.add_argument("--words", type=int, default=20_000,
                     help="64-bit words per die (default 20000)")
    ecc.add_argument("--json", action="store_true", help="print one JSON object")
    ecc.set_defaults(func=_ecc)


def _list(args: argparse.Namespace) -> int:
    for name in bundled_names("chips", ".yaml"):
        chip = Chip.load(name)
        print(f"{name:8s} {chip.pattern:15s} p(stuck-at-1)={chip.p_stuck_at_1:.2f}  "
              f"BER at 0.70 Vmin = {chip.ber(0.70):.3%}")
    return 0


def _show(args: argparse.Namespace) -> int:
    chip = Chip.load(args.chip)
    vdd = chip.parse_vdd(args.vdd)
    report = chip_report(chip, vdd, die=args.die)
    if args.plot:
        plot_chip(chip, vdd, args.plot, die=args.die, reference=sweep_points())
        report["plot"] = str(args.plot)
    emit(report, args.json, f"chip {chip.name}: {chip.description}")
    return 0


def _ecc(args: argparse.Namespace) -> int:
    from berry_edge.experiments.ecc_range import ecc_range, ecc_range_markdown
    from berry_edge.experiments.evaluate import MAX_MAPS, check_count

    chip = Chip.load(args.chip)
    check_count("--dies", args.dies, MAX_MAPS)
    check_count("--words", args.words, 10_000_000)
    rows = ecc_range(chip, [chip.parse_vdd(v) for v in args.vdd], args.dies, args.words)
    if args.json:
        emit({"chip": chip.name, "rows": rows}, True, "")
    else:
        print(ecc_range_markdown(chip, rows), end="")
    return 0
