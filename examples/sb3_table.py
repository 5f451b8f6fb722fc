"""Policies side by side under random bit errors and on chip 2, on the same report missions:
the table of docs/gymnasium.md ("Stock SB3 policies on the faulty accelerator").

    python examples/sb3_table.py --policies results/sb3/ppo.npz results/sb3/dqn.npz \\
        c3f2-classical c3f2-berry --reference c3f2-classical --out results/sb3

The cases are those of `berry-edge sweep robustness` (random bit errors at each p of its
grid, in weights and activations, then in weights only) and chip 2 at each `--vdd` (0.77 and
0.70 Vmin unless told), the case `berry-edge evaluate --policy P --chip chip2 --vdd V` runs,
all on `--maps` fault maps x `--episodes` report missions (the report missions of the
project: seeds REPORT_SEED_BASE + i). They run through the sweep machinery (`run_sweep`: one
file per (case, map) in WORK/tasks, so an interrupted run continues where it stopped, and a
`sweep robustness` of the same policies in WORK shares its files), so every number is the
one those commands print for the same case.

Writes to OUT: summary.csv (one row per case, the sweep's summary), missions.csv (one row per
mission: the case, the die, the seed, the outcome) and table.md: per policy and case the
success rate with its 95 % Wilson interval and, for each other policy, the paired difference
to the reference policy on the same missions (points, 95 % interval); the robust BER of each
policy (the highest p keeping >= 85 % of its own error-free rate, the sweep's criterion) and
its ratio to the reference's.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from berry_edge.constants import REPORT_SEED_BASE, ROBUST_FRACTION
from berry_edge.experiments.evaluate import Case
from berry_edge.experiments.ondevice import paired_difference
from berry_edge.experiments.sweep import robustness_cases, run_sweep, task_id
from berry_edge.experiments.sweep_report import robust_ber
from berry_edge.runio import write_csv, write_text_atomic
from berry_edge.stats import wilson

CHIP = "chip2"
VDDS = (0.77, 0.70)
FAULT_KINDS = {True: "weights + activations", False: "weights only"}


def label(policy: str) -> str:
    """A policy's column name: a file's stem, a bundled policy's name."""
    return Path(policy).stem if policy.endswith(".npz") else policy


def condition(case: Case) -> str:
    """A case's row name in the table."""
    if case.device.chip is not None:
        return f"{case.device.chip} at {case.device.vdd_rel:g} Vmin"
    return f"p = {100 * case.ber:g} %"


def table_cases(policies: Sequence[str], vdds: Sequence[float], episodes: int, world: str
                ) -> list[Case]:
    """The robustness grid's cases of every policy, then chip 2 at each vdd."""
    base = Case(policy=policies[0], world=world, episodes=episodes)
    return robustness_cases(policies, base) + [
        replace(base.with_device(chip=CHIP, vdd_rel=v), policy=pol)
        for pol in policies for v in vdds]


def _cell(successes: int, n: int) -> str:
    low, high = wilson(successes, n)
    return f"{100 * successes / n:.1f} [{100 * low:.1f}, {100 * high:.1f}]"


def _paired(rows: list[dict[str, Any]], ref: list[dict[str, Any]]) -> str:
    diff = paired_difference(rows, ref)
    return f"{diff['diff_points']:+.1f} +- {diff['ci95_points']:.1f}"


def markdown(cases: Sequence[Case], summaries: Sequence[dict[str, Any]],
             missions: dict[Case, list[dict[str, Any]]], reference: str, command: str) -> str:
    """table.md: success with Wilson intervals, paired differences to `reference`, the
    robust BER per fault kind and its ratio to the reference's."""
    policies = list(dict.fromkeys(c.policy for c in cases))
    others = [p for p in policies if p != reference]
    n = len(next(iter(missions.values())))
    maps = len({r["die"] for r in next(iter(missions.values()))})
    lines = [f"Made by `{command}`.", "",
             f"Success rate % on the same {n} report missions per row ({maps} fault maps x "
             f"{n // maps} missions, seeds {REPORT_SEED_BASE} + i), with its 95 % Wilson "
             f"interval; \"vs {label(reference)}\": the paired difference on those missions "
             "(points, 95 % interval).", ""]
    head = [label(p) for p in policies] + [f"{label(p)} vs {label(reference)}" for p in others]
    groups = [(f"Random bit errors in {kind}", [c for c in cases if c.device.chip is None
                                                 and c.device.activation_faults is act])
              for act, kind in FAULT_KINDS.items()]
    groups.append((f"{CHIP}, faults in weights and activations",
                   [c for c in cases if c.device.chip is not None]))
    for title, group in groups:
        lines += [f"**{title}**", "", "| | " + " | ".join(head) + " |",
                  "|---" * (len(head) + 1) + "|"]
        for row in dict.fromkeys(condition(c) for c in group):
            by_policy = {c.policy: missions[c] for c in group if condition(c) == row}
            cells = [_cell(sum(r["success"] for r in by_policy[p]), len(by_policy[p]))
                     for p in policies]
            cells += [_paired(by_policy[p], by_policy[reference]) for p in others]
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"**Robust BER** (the highest p keeping >= {ROBUST_FRACTION:.0%} of the policy's "
              f"own error-free rate; in brackets its ratio to {label(reference)}'s)", "",
              "| faults in | " + " | ".join(label(p) for p in policies) + " |",
              "|---" * (len(policies) + 1) + "|"]
    for act, kind in FAULT_KINDS.items():
        robust = {p: robust_ber([s for s in summaries if s["policy"] == p and not s["chip"]
                                 and s["activation_faults"] is act]) for p in policies}
        cells = [f"{100 * robust[p]:g} %" + (f" ({robust[p] / robust[reference]:.2g}x)"
                                             if robust[reference] else "") for p in policies]
        lines.append(f"| {kind} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policies", nargs="+", required=True, help="policy names or files")
    parser.add_argument("--reference", default="c3f2-classical",
                        help="the policy the others are paired against (one of --policies)")
    parser.add_argument("--vdd", type=float, nargs="+", default=list(VDDS),
                        help=f"{CHIP}'s supplies in multiples of Vmin")
    parser.add_argument("--maps", type=int, default=100, help="fault maps per case")
    parser.add_argument("--episodes", type=int, default=2, help="missions per map")
    parser.add_argument("--world", default="medium")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    parser.add_argument("--work", type=Path, default=Path("runs/sb3-table"),
                        help="the task files (resumed if they exist)")
    parser.add_argument("--out", type=Path, required=True, help="summary, missions, table")
    args = parser.parse_args(argv)
    if args.reference not in args.policies:
        parser.error(f"--reference {args.reference} is not one of --policies")
    cases = table_cases(args.policies, args.vdd, args.episodes, args.world)
    summaries = run_sweep(cases, args.maps, args.work, args.workers)
    per_case = {c: [r for k in range(args.maps) for r in json.loads(
        (args.work / "tasks" / f"{task_id(c, k)}.json").read_text())["rows"]] for c in cases}
    missions = [{"policy": label(c.policy), "case": condition(c),
                 "faults": FAULT_KINDS[c.device.activation_faults], **r}
                for c, rows in per_case.items() for r in rows]
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(args.out / "summary.csv", summaries)
    write_csv(args.out / "missions.csv", missions)
    command = "python examples/sb3_table.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    table = markdown(cases, summaries, per_case, args.reference, command)
    write_text_atomic(args.out / "table.md", table)
    print(table)


if __name__ == "__main__":
    main()
