"""`reproduce ablation` (a table beyond the paper): what BERRY's 10x robustness claim rests on.

The paper's robustness table gives the classical DQN a robust bit-error rate (success at
least 85 % of its own error-free rate) of 0.05 % and BERRY 0.5 %: 10x on its grid. This
table measures the robust BER of both, log-interpolated on the robustness table's p grid
(`shapes.robust_ber`), and their ratio with a paired bootstrap interval over maps, for the
paper-faithful configuration and for each of its choices switched back, one at a time, to
what this project did before (each a named variant):

- the classical DQN trained quantization-aware through the int8 path (the paper's is a float
  DQN, post-training quantized);
- p read as a faulty-cell fraction: random maps of stuck cells at p, so bits read wrong at
  about p / 2 (the paper's p is the rate of wrong bits);
- BERRY trained with per-sample activation flips (deployment faults every sample of the
  persistent activation buffer alike, and BERRY now trains with one mask per update);
- BERRY after 7,500 classical warm-up updates (Algorithm 1 injects from the first update);
- BERRY's checkpoint picked on error-free selection maps alone (the project's rule is the
  mean of error-free and faulty selection success);
- and, all of BERRY's at once, the BERRY policy shipped before 2026-12-22 (warm-up,
  per-sample flips, the int8 clean pass, error-free selection, 70,000 steps).

Every configuration flies the same maps and missions (paired): cases that two configurations
share (e.g. the classical policy under flips) are flown once.

The table also checks the reading of p the paper's tables rest on: BERRY under random flips
at p against BERRY on chip 1's persistent stuck-at fault maps at the voltage where its curve
gives p (`voltage_of`): the paper's robustness and voltage tables agree at equal p, and so
must ours.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from berry_edge.constants import REFERENCE_CHIP, ROBUST_FRACTION
from berry_edge.experiments.reproduce.budget import Budget
from berry_edge.experiments.reproduce.policies import Policies
from berry_edge.experiments.reproduce.shapes import LEARNED, robust_ber, robust_ber_estimate
from berry_edge.experiments.reproduce.stats import (
    Comparison,
    by_factor,
    not_run,
    sampled,
    scaled_error,
)
from berry_edge.experiments.reproduce.tables import (
    SUCCESS_METHOD,
    Plan,
    Results,
    Table,
    _planner,
    robustness_bers,
)
from berry_edge.hw.chip import Chip
from berry_edge.reference import paper_table

REPORTED_BERS = (0.001, 0.005, 0.01)
"""The p at which each configuration's success rates are reported beside its robust BER."""


@dataclass(frozen=True)
class Configuration:
    """One row of the ablation: the two policies and how p is read."""

    name: str
    label: str
    classical: str
    berry: str
    ber_means: str = "bit_error_rate"


CONFIGURATIONS = (
    Configuration("faithful", "paper-faithful", "c3f2-classical", "c3f2-berry"),
    Configuration("quantization-aware", "classical DQN trained quantization-aware",
                  "c3f2-classical-qat", "c3f2-berry"),
    Configuration("faulty-cells", "p read as the faulty-cell fraction (stuck cells)",
                  "c3f2-classical", "c3f2-berry", "faulty_cell_fraction"),
    Configuration("per-sample", "BERRY trained with per-sample activation flips",
                  "c3f2-classical", "c3f2-berry-per-sample"),
    Configuration("warm-up", "BERRY after 7,500 classical warm-up updates",
                  "c3f2-classical", "c3f2-berry-warmup"),
    Configuration("error-free-selection", "BERRY's checkpoint picked error-free",
                  "c3f2-classical", "c3f2-berry-error-free-selection"),
    Configuration("previous-recipe", "BERRY of the previous recipe (warm-up, per-sample "
                  "flips, int8 clean pass, error-free selection at once)",
                  "c3f2-classical", "c3f2-berry-previous"),
)


def case_key(policy: str, ber_means: str, p: float) -> str:
    means = "" if ber_means == "bit_error_rate" else " stuck"
    return f"{policy}{means} p={p:g}"


def voltage_of(p: float) -> float:
    """The sweep-style voltage (4 decimals, multiples of V_min) where chip 1's BER is p."""
    return round(Chip.load(REFERENCE_CHIP).curve.vdd_at(p), 4)


def chip_key(p: float) -> str:
    return f"c3f2-berry {REFERENCE_CHIP}@{voltage_of(p):g}"


def plan_ablation(budget: Budget, policies: Policies) -> Plan:
    names = sorted({n for c in CONFIGURATIONS for n in (c.classical, c.berry)})
    base, plan = _planner(names, budget, policies)
    for config in CONFIGURATIONS:
        for name in (config.classical, config.berry):
            if name in plan.missing:
                continue
            for p in robustness_bers():
                plan.cases[case_key(name, config.ber_means, p)] = replace(
                    base, policy=policies.find(name), ber=p, ber_means=config.ber_means)
    if "c3f2-berry" not in plan.missing:
        for p in robustness_bers()[1:]:
            plan.cases[chip_key(p)] = replace(
                base.with_device(chip=REFERENCE_CHIP, vdd_rel=voltage_of(p)),
                policy=policies.find("c3f2-berry"))
    return plan


def _curve(res: Results, policy: str, ber_means: str, idx: np.ndarray) -> np.ndarray:
    """(B, P) success rates in % of one policy on the p grid, for index sets `idx`."""
    return 100 * np.stack([res.missions[case_key(policy, ber_means, p)].success_rate(idx)
                           for p in robustness_bers()], axis=-1)


def _ready(res: Results, config: Configuration) -> bool:
    return all(case_key(n, config.ber_means, p) in res.missions
               for n in (config.classical, config.berry) for p in robustness_bers())


@dataclass(frozen=True)
class Row:
    """One configuration's measured robust BERs (in %), their ratio and success rates, each
    (point, low, high)."""

    config: Configuration
    classical: tuple[float, float, float]
    berry: tuple[float, float, float]
    ratio: tuple[float, float, float]
    success: dict[str, tuple[float, float, float]]


def _ratio(res: Results, config: Configuration, idx: np.ndarray) -> np.ndarray:
    """(B,) robust-BER ratios BERRY / classical for index sets `idx`."""
    grid = np.array(robustness_bers())
    return (robust_ber(grid, _curve(res, config.berry, config.ber_means, idx))
            / robust_ber(grid, _curve(res, config.classical, config.ber_means, idx)))


def measure(res: Results, config: Configuration) -> Row:
    grid = np.array(robustness_bers())
    point, boot = res.resampler.point, res.resampler.boot

    def robust(policy: str) -> tuple[float, float, float]:
        est = robust_ber_estimate(grid, _curve(res, policy, config.ber_means, point)[0],
                                  _curve(res, policy, config.ber_means, boot))
        return tuple(100 * v for v in est)

    ratio = res.estimate(lambda idx: _ratio(res, config, idx))
    success = {f"{role} at p = {100 * p:g} %": res.success_estimate(
        case_key(policy, config.ber_means, p))
        for p in REPORTED_BERS for role, policy in (("classical", config.classical),
                                                    ("BERRY", config.berry))}
    return Row(config, robust(config.classical), robust(config.berry), ratio, success)


def paper_ratio() -> float:
    """The paper's own robust-BER ratio, interpolated the same way on its table."""
    grid = np.array(robustness_bers())
    rates = {r["scheme"]: np.array([float(v) for k, v in r.items() if k != "scheme"])
             for r in paper_table("success_rate_vs_ber")}
    return float(robust_ber(grid, rates["berry"]) / robust_ber(grid, rates["classical_dqn"]))


def compare_ablation(res: Results) -> list[Comparison]:
    """Each configuration's robust-BER ratio beside the paper's (interpolated on its own
    table the same way)."""
    paper = f"{paper_ratio():.3g}"
    rows = []
    for config in CONFIGURATIONS:
        quantity = "robust BER ratio BERRY / classical x"
        if not _ready(res, config):
            rows.append(not_run(config.label, quantity, paper,
                                res.missing_note(config.classical, config.berry)))
            continue
        ratio = measure(res, config).ratio
        rows.append(sampled(config.label, quantity, paper, ratio, cause=LEARNED,
                            paper_error=scaled_error(ratio, res.missions_per_case),
                            resolution=by_factor(),
                            method="log-interpolated robust BERs, paired bootstrap over maps"))
    return rows


def _cell(est: tuple[float, float, float], digits: str = ".3g") -> str:
    point, low, high = est
    return f"{point:{digits}} ({low:{digits}} to {high:{digits}})"


def notes_equal_p(res: Results) -> list[str]:
    """BERRY under random flips at p against BERRY on chip 1 where p(V) = p."""
    grid = robustness_bers()[1:]
    keys = [(case_key("c3f2-berry", "bit_error_rate", p), chip_key(p)) for p in grid]
    if not all(k in res.missions for pair in keys for k in pair):
        return []
    chip = Chip.load(REFERENCE_CHIP)
    lines = ["## Random p and the chip's p(V) agree at equal p", "",
             "BERRY's success % under random bit flips at p (the robustness table's maps) and "
             f"on {REFERENCE_CHIP}'s persistent stuck-at fault maps (dies) at the voltage "
             "where its curve gives p (the voltage table's kind of case): the paper's two "
             "tables agree at equal p, which is what reading p(V) as the bit error rate "
             "gives. The difference's interval is a bootstrap over map indices.", "",
             "| p | vdd (x Vmin), its p(V) | random flips | chip 1 | chip - random |",
             "|---|---|---|---|---|"]
    for p, (random_key, chip_case) in zip(grid, keys, strict=True):
        v = voltage_of(p)
        a, b = res.missions[random_key], res.missions[chip_case]
        diff = res.estimate(lambda idx, a=a, b=b: 100 * (b.success_rate(idx)
                                                         - a.success_rate(idx)))
        lines.append(f"| {100 * p:g} % | {v:g}, {100 * chip.ber(v):.3g} % | "
                     f"{_cell(res.success_estimate(random_key), '.1f')} | "
                     f"{_cell(res.success_estimate(chip_case), '.1f')} | "
                     f"{_cell(diff, '+.1f')} |")
    return [*lines, ""]


def notes_ablation(res: Results) -> str:
    """The configurations side by side: robust BERs, ratio, success at 0.1 / 0.5 / 1 %; what
    each choice moves; random p against the chip's p(V)."""
    ready = [c for c in CONFIGURATIONS if _ready(res, c)]
    if not ready:
        return "\n".join(notes_equal_p(res))
    rows = [measure(res, c) for c in ready]
    heads = list(rows[0].success)
    lines = ["## The configurations side by side", "",
             f"Robust: success >= {ROBUST_FRACTION:.0%} of the policy's own error-free rate, "
             "log-interpolated between grid points; censored at the grid's ends "
             f"({100 * robustness_bers()[1]:g} % and {100 * robustness_bers()[-1]:g} %). "
             f"Success rates in % ({SUCCESS_METHOD}). The paper: classical 0.05 %, BERRY "
             f"0.5 % on its grid, ratio {paper_ratio():.3g} interpolated the same way.", "",
             "| configuration | classical robust BER % | BERRY robust BER % | ratio x | "
             + " | ".join(heads) + " |", "|---" * (4 + len(heads)) + "|"]
    for r in rows:
        lines.append(f"| {r.config.label} | {_cell(r.classical)} | {_cell(r.berry)} | "
                     f"{_cell(r.ratio)} | "
                     + " | ".join(_cell(r.success[h], ".1f") for h in heads) + " |")
    lines += ["", "## What each choice moves", "",
              "Each variant's ratio over the paper-faithful one, paired (the same maps and "
              "missions in both, one bootstrap): an interval that excludes 1 says the choice "
              "moves the claim.", "", "| switched back | ratio / faithful ratio |", "|---|---|"]
    faithful = CONFIGURATIONS[0]
    for config in ready[1:] if ready and ready[0] is faithful else []:
        moved = res.estimate(lambda idx, c=config: _ratio(res, c, idx)
                             / _ratio(res, faithful, idx))
        lines.append(f"| {config.label} | {_cell(moved)} |")
    return "\n".join([*lines, "", *notes_equal_p(res)]) + "\n"


MAPS = 300
"""Fault maps per case (x the budget's missions): the ablation's own size, enough for the
ratio's interval (the paper's tables fly 500)."""

TABLE = Table("ablation", "beyond the paper: the robust-BER ratio BERRY / classical for the "
              "paper-faithful configuration and each choice switched back",
              plan_ablation, compare_ablation, notes_ablation, max_maps=MAPS)
