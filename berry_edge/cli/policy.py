"""`berry-edge policy show c3f2|c5f4|FILE.npz [--vdd V] [--chip CHIP] [--uav UAV] [--json]`."""

from __future__ import annotations

import argparse
from pathlib import Path

from berry_edge.cli.util import add_group, add_vdd_argument, emit
from berry_edge.errors import BerryError
from berry_edge.experiments.evaluate import on_board
from berry_edge.hw.chip import parse_vdd
from berry_edge.hw.systolic import ArrayConfig
from berry_edge.nav.flight import Airframe
from berry_edge.nn.summary import load_policy, policy_summary


def register(sub: argparse._SubParsersAction) -> None:
    policy_sub = add_group(sub, "policy", "policy networks: size, cost and energy")
    show = policy_sub.add_parser(
        "show", help="parameters, int8 bytes, MACs, cycles, SRAM accesses, energy, latency",
        description="Closed-form systolic accounting of one inference (batch 1) of a policy: "
                    "an architecture name (c3f2, c5f4: untrained), a bundled policy or a "
                    ".npz checkpoint.")
    show.add_argument("policy", help="c3f2, c5f4, a bundled policy name or FILE.npz")
    add_vdd_argument(show)
    show.add_argument("--chip", help="check --vdd against this chip profile and show its BER")
    show.add_argument("--uav", help="also the compute power and its share of the total power "
                                    "with this network on board this airframe (crazyflie, "
                                    "tello or a UAV YAML), at --vdd and at nominal")
    show.add_argument("--array", default="32x32", help="systolic array RxC (default 32x32)")
    show.add_argument("--dataflow", default="ws", choices=("ws", "is", "os"),
                      help="weight-, input- or output-stationary (default ws)")
    show.add_argument("--json", action="store_true", help="print one JSON object")
    show.set_defaults(func=_show)


def _array(text: str, dataflow: str) -> ArrayConfig:
    try:
        rows, cols = (int(v) for v in text.lower().split("x"))
        return ArrayConfig(rows, cols, dataflow)
    except ValueError as exc:
        raise BerryError(f"--array must look like 32x32 with positive sizes, got {text!r}") from exc


def _show(args: argparse.Namespace) -> int:
    array = _array(args.array, args.dataflow)
    row = policy_summary(args.policy, args.vdd, args.chip, array)
    if args.uav:
        airframe = Airframe.load(args.uav)
        compute = on_board(load_policy(args.policy), array)
        at = {"": airframe.chain(row["vdd_vmin"], compute=compute),
              "_nominal": airframe.chain(parse_vdd("nominal"), compute=compute)}
        row["uav"] = airframe.name
        for suffix, chain in at.items():
            row[f"compute_power{suffix}_W"] = chain.compute_power_W
            row[f"compute_share{suffix}"] = chain.compute_share
    given = Path(args.policy).stem if args.policy.endswith(".npz") else args.policy
    title = given if given == row["policy"] else f"{given} (architecture {row['policy']})"
    emit(row, args.json, f"policy {title}")
    return 0
