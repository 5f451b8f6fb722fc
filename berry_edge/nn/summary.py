"""What `berry-edge policy show` reports: size, systolic counts, energy and latency."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from berry_edge.constants import REFERENCE_CHIP
from berry_edge.errors import BerryError
from berry_edge.filecache import cached_load
from berry_edge.hw import energy
from berry_edge.hw.chip import Chip
from berry_edge.hw.systolic import DEFAULT_ARRAY, ArrayConfig, network_cost
from berry_edge.nn.checkpoint import load_checkpoint
from berry_edge.nn.network import Network
from berry_edge.nn.policies import ARCHITECTURES
from berry_edge.resources import resolve


def load_policy(name_or_path: str | Path, seed: int = 0, *, copy: bool = True) -> Network:
    """'c3f2' / 'c5f4' (untrained, seeded init), a bundled policy name, or a `.npz` file.

    A policy file is parsed once per version of the file; `copy=False` hands out that
    parsed network itself, shared and read-only by contract (a deployment that never
    trains it: cloning C3F2 costs about 10 ms, as much as a mission's flight here)."""
    text = str(name_or_path)
    if text in ARCHITECTURES:
        return Network(ARCHITECTURES[text](), seed=seed)
    try:
        path = resolve("policies", text, ".npz", "policy")
    except BerryError as exc:
        if text.endswith(".npz"):
            raise
        raise BerryError(f"{exc}; architectures: {', '.join(ARCHITECTURES)}") from exc
    network = cached_load(load_checkpoint, path).network
    if copy:
        return network.clone()  # callers train their copy
    for value in network.params().values():
        value.flags.writeable = False  # the shared one: a write raises instead of leaking
    return network


def policy_summary(name_or_path: str | Path, vdd: str | float = "0.70",
                   chip: str | Path | None = None,
                   array: ArrayConfig = DEFAULT_ARRAY) -> dict[str, Any]:
    """Parameters, int8 bytes and the per-inference (batch 1) systolic counts, energy and
    latency of a policy at `vdd` (multiples of V_min, '0.49V' or 'nominal') and at nominal.

    int8 bytes count the weight codes one network keeps in the weight SRAM (biases stay in
    the protected domain). vdd is checked against the profile of `chip` (default: the
    reference chip 1); with `chip` its BER is shown.
    """
    net = load_policy(name_or_path)
    # without a chip, vdd is held to the reference chip's profiled range, as `chip show` does
    profile = Chip.load(chip if chip is not None else REFERENCE_CHIP)
    vdd_rel = profile.parse_vdd(vdd)
    vmin, nominal = profile.vmin_volts, profile.nominal_volts
    volts = vdd_rel * vmin
    gemms = net.gemm_shapes(batch=1)
    cost = network_cost(gemms, array)
    row: dict[str, Any] = {
        "policy": net.name,
        "params": net.n_params(),
        "int8_bytes": int(sum(g.k * g.n for g in gemms)),
        "macs": cost.macs,
        "cycles": cost.cycles,
        "sram_weight_reads": cost.total("weight_reads"),
        "sram_input_reads": cost.total("input_reads"),
        "sram_accesses": cost.sram_accesses,
        "array": f"{array.rows}x{array.cols} {array.dataflow}",
        "vdd_vmin": vdd_rel,
        "vdd_volts": volts,
        "energy_per_inference_J": cost.energy_j(volts, nominal),
        "energy_per_inference_nominal_J": cost.energy_j(nominal, nominal),
        "energy_savings": energy.energy_savings(volts, nominal),
        "latency_s": cost.latency_s(volts),
        "latency_nominal_s": cost.latency_s(nominal),
    }
    if chip is not None:
        row["chip"] = profile.name
        row["ber"] = profile.ber(vdd_rel)
    return row
