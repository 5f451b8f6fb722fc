"""`berry-edge policy show c3f2|c5f4|FILE.npz [--vdd V] [--chip CHIP] [--uav UAV] [--json]`
and `berry-edge policy import MODEL --out P.npz [--layers SPEC] [--missions N] [--json]`."""

from __future__ import annotations

import argparse
from pathlib import Path

from berry_edge.cli.util import add_group, add_vdd_argument, emit
from berry_edge.errors import BerryError
from berry_edge.experiments import policy_import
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
    imp = policy_sub.add_parser(
        "import", help="a Stable-Baselines3 zip or a PyTorch state_dict as a policy file",
        description="Imports a Stable-Baselines3 DQN (its Q-network) or PPO / A2C (its actor's "
                    "logits; greedy action = argmax) trained on berry_edge/UavNav-v0, or a "
                    "PyTorch state_dict with --layers, as a .npz policy file that every command "
                    "takes. The network is derived from the file; it is deployed by the "
                    "accelerator's per-layer int8 quantization with rounding. The report "
                    "compares the float model and the int8 policy, error-free, on the same "
                    "report missions. Needs torch (and stable-baselines3 for a zip).")
    imp.add_argument("model", help="an SB3 .zip or a torch.save(model.state_dict()) file")
    imp.add_argument("--out", required=True, help="the policy file to write (.npz)")
    imp.add_argument("--name", help="the policy's architecture name (default: --out's stem)")
    imp.add_argument("--layers", help="state_dict only: the layers in order, e.g. "
                                      "conv2d:stride=4,relu,flatten,concat:key=goal,linear,"
                                      "relu,linear (sizes come from the tensors)")
    imp.add_argument("--outputs", default="q_values", choices=policy_import.OUTPUT_KINDS,
                     help="state_dict only: Q-values (default) or an actor's logits")
    imp.add_argument("--depth-scale", type=float, default=1.0,
                     help="state_dict only: what the network's input is per unit of depth in "
                          "[0, 1]: 1 (default) or 255 (raw uint8 codes)")
    imp.add_argument("--missions", type=int, default=policy_import.REPORT_MISSIONS,
                     help="report missions flown by the float and the int8 policy (default "
                          f"{policy_import.REPORT_MISSIONS}; 0: no flights)")
    imp.add_argument("--world", default="medium", help="world of the report missions")
    imp.add_argument("--uav", default="crazyflie", help="airframe of the report missions")
    imp.add_argument("--json", action="store_true", help="print one JSON object")
    imp.set_defaults(func=_import)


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


def _import(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix != ".npz":
        raise BerryError(f"--out must end in .npz: {out}")
    if args.missions < 0:
        raise BerryError(f"--missions must be 0 or more, got {args.missions}")
    imported = policy_import.import_policy(args.model, args.name or out.stem, args.layers,
                                           args.outputs, args.depth_scale)
    report = (policy_import.int8_vs_float(imported, args.missions, args.world, args.uav)
              if args.missions else None)
    policy_import.save_imported(imported, out, report)
    net = imported.network
    row = {"policy": str(out), "source": imported.source["format"],
           "outputs": net.outputs, "layers": len(net.layers), "params": net.n_params(),
           "max_abs_diff_float_vs_model": imported.source["max_abs_diff"], **(report or {})}
    emit(row, args.json, f"imported {args.model}")
    return 0
