"""A sweep's summaries rendered: the Markdown table of each grid and the protection plot.

`experiments.sweep` runs the grids and writes DIR/summary.csv; this module only reads
summaries (one dict per case, `experiments.evaluate.summarize`'s), so a table can be
re-rendered from them without flying a mission.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from berry_edge.constants import ROBUST_FRACTION
from berry_edge.experiments.evaluate import Case
from berry_edge.experiments.sweep import scheme_of

UNSIGNED_LABEL = "decoded unsigned (bit 7 ignored)"


def robust_ber(rows: Sequence[dict[str, Any]]) -> float:
    """The highest p at which the policy keeps >= 85 % of its own error-free success rate
    (scanning up from p = 0 and stopping at the first p that falls below)."""
    rows = sorted(rows, key=lambda r: r["ber"])
    clean = rows[0]["success_rate"]
    best = 0.0
    for r in rows:
        if r["success_rate"] < ROBUST_FRACTION * clean:
            break
        best = r["ber"]
    return best


def robustness_markdown(summaries: Sequence[dict[str, Any]]) -> str:
    """Success rate (%) per policy and p, for weights + activations and weights only."""
    lines = []
    for act, label in ((True, "weights and activations"), (False, "weights only")):
        rows = [s for s in summaries if s["activation_faults"] == act]
        if not rows:
            continue
        bers = sorted({s["ber"] for s in rows})
        if rows[0].get("unsigned_activations"):
            label += f", non-negative activations {UNSIGNED_LABEL}"
        lines += [f"Faults in {label} (success rate %, mean over maps; robust BER = highest p "
                  f"keeping >= {ROBUST_FRACTION:.0%} of the error-free rate):", "",
                  "| policy | " + " | ".join(f"p={b:g}" for b in bers) + " | robust BER |",
                  "|---" * (len(bers) + 2) + "|"]
        for policy in dict.fromkeys(s["policy"] for s in rows):
            mine = [s for s in rows if s["policy"] == policy]
            by_ber = {s["ber"]: s for s in mine}
            cells = [f"{100 * by_ber[b]['success_rate']:.1f}" if b in by_ber else "" for b in bers]
            lines.append(f"| {Path(policy).stem} | " + " | ".join(cells)
                         + f" | {robust_ber(mine):g} |")
        lines.append("")
    return "\n".join(lines)


def _energy_cell(value: float) -> str:
    """A flight energy for a table: empty when no mission succeeded (NaN)."""
    return "" if math.isnan(value) else f"{value:.2f}"


def chips_markdown(summaries: Sequence[dict[str, Any]]) -> str:
    lines = []
    if any(s.get("unsigned_activations") for s in summaries):
        lines += [f"Non-negative activations {UNSIGNED_LABEL}.", ""]
    lines += ["| policy | chip | vdd (x Vmin) | BER % | success % | flight energy J | missions |"
              " savings x |", "|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        lines.append(f"| {Path(s['policy']).stem} | {s['chip']} | {s['vdd_rel']:.3f} | "
                     f"{100 * s['ber']:.3g} | {100 * s['success_rate']:.1f} | "
                     f"{_energy_cell(s['flight_energy_J'])} | {s['missions']:.2f} | "
                     f"{s['energy_savings_vs_nominal']:.2f} |")
    return "\n".join(lines) + "\n"


def lowest_robust_vdd(rows: Sequence[dict[str, Any]], clean: float) -> dict[str, Any] | None:
    """The lowest voltage whose success rate is >= 85 % of `clean` (the rate at nominal),
    scanning down and stopping at the first voltage below; None when even the highest grid
    voltage is below."""
    best = None
    for r in sorted(rows, key=lambda r: -r["vdd_rel"]):
        if r["success_rate"] < ROBUST_FRACTION * clean:
            break
        best = r
    return best


def _protection_groups(summaries: Sequence[dict[str, Any]], cases: Sequence[Case]
                       ) -> tuple[dict[tuple[str, str], float],
                                  dict[tuple[str, str, str], list[dict[str, Any]]]]:
    """The nominal success rate per (policy, chip), and the summaries per (policy, chip,
    scheme) across the grid."""
    nominal: dict[tuple[str, str], float] = {}
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for s, case in zip(summaries, cases, strict=True):
        key = (Path(s["policy"]).stem, s["chip"])
        if s["vdd_rel"] > 1:
            nominal[key] = s["success_rate"]
        else:
            groups.setdefault((*key, scheme_of(case)), []).append(s)
    return nominal, groups


def protection_markdown(summaries: Sequence[dict[str, Any]], cases: Sequence[Case]) -> str:
    """Per policy, chip and scheme: success across the grid, the lowest robust voltage, and
    there the processing energy savings (overheads charged), mission energy and missions."""
    nominal, groups = _protection_groups(summaries, cases)
    grid = sorted({s["vdd_rel"] for rows in groups.values() for s in rows}, reverse=True)
    lines = [f"Success rate % over dies (mean); robust vdd = lowest voltage keeping >= "
             f"{ROBUST_FRACTION:.0%} of the rate at nominal supply (unprotected, same dies and "
             "missions); savings x include the protection's energy overhead.", "",
             "| policy | chip | scheme | nominal | " + " | ".join(f"{v:g}" for v in grid)
             + " | robust vdd | savings x | flight J | missions |",
             "|---" * (len(grid) + 8) + "|"]
    for (policy, chip, scheme), rows in groups.items():
        clean = nominal[(policy, chip)]
        by_vdd = {r["vdd_rel"]: r for r in rows}
        cells = [f"{100 * by_vdd[v]['success_rate']:.1f}" if v in by_vdd else "" for v in grid]
        robust = lowest_robust_vdd(rows, clean)
        tail = (["-", "", "", ""] if robust is None else
                [f"{robust['vdd_rel']:g}", f"{robust['energy_savings_vs_nominal']:.2f}",
                 f"{robust['flight_energy_J']:.2f}", f"{robust['missions']:.2f}"])
        lines.append(f"| {policy} | {chip} | {scheme} | {100 * clean:.1f} | "
                     + " | ".join(cells + tail) + " |")
    return "\n".join(lines) + "\n"


def plot_protection(summaries: Sequence[dict[str, Any]], cases: Sequence[Case],
                    path: Path) -> Path:
    """Success rate vs voltage per scheme: one panel per (policy, chip), the 85 % threshold
    of the nominal rate dashed."""
    from matplotlib.figure import Figure

    nominal, groups = _protection_groups(summaries, cases)
    panels: dict[tuple[str, str], dict[str, list[dict[str, Any]]]] = {}
    for (policy, chip, scheme), rows in groups.items():
        panels.setdefault((policy, chip), {})[scheme] = rows
    fig = Figure(figsize=(11, 8), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True, sharey=True).ravel()
    for ax, (key, schemes) in zip(axes, sorted(panels.items()), strict=False):
        for scheme, rows in schemes.items():
            points = sorted((r["vdd_rel"], 100 * r["success_rate"]) for r in rows)
            v, sr = zip(*points, strict=True)
            ax.plot(v, sr, marker="o", ms=3, label=scheme)
        ax.axhline(100 * ROBUST_FRACTION * nominal[key], ls="--", c="k", lw=0.8)
        ax.set_title(f"{key[0]} on {key[1]} (dashed: {ROBUST_FRACTION:.0%} of nominal)")
        ax.set_xlabel("vdd (x Vmin)")
        ax.set_ylabel("success %")
        ax.invert_xaxis()
    axes[0].legend(fontsize=7)
    fig.savefig(path, dpi=110)
    return path


def markdown(grid: str, summaries: Sequence[dict[str, Any]],
             cases: Sequence[Case] = ()) -> str:
    if grid == "protection":
        return protection_markdown(summaries, cases)
    return robustness_markdown(summaries) if grid == "robustness" else chips_markdown(summaries)
