"""The paper's tables as declared experiments: what each one runs and how each paper number
is read from the runs.

A table `plan`s evaluation cases (each flown on maps 0..maps-1 by `run_task`) and on-device
learning runs (`experiments.ondevice.learn`, one per die), then `compare`s: one Comparison
per number of the paper's table (`berry_edge/reference/`), none left out. A case whose policy
is neither shipped nor given is not planned, and the numbers that need it are `not run` rows
naming the policy and the command that trains it.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from berry_edge.experiments.evaluate import Case, on_board
from berry_edge.experiments.reproduce.budget import PAPER_LEARN_STEPS, PAPER_MAPS, Budget
from berry_edge.experiments.reproduce.policies import TRAIN_COMMANDS, Policies
from berry_edge.experiments.reproduce.stats import (
    Z95,
    Comparison,
    Missions,
    Resampler,
    at_least_wilson,
    modelled,
    not_run,
    sampled,
)
from berry_edge.experiments.sweep import PROFILED_BERS, chip_cases
from berry_edge.hw.chip import Chip
from berry_edge.nav.actions import N_ACTIONS
from berry_edge.nav.flight import GRAVITY, Airframe
from berry_edge.nn.network import Network
from berry_edge.nn.policies import ARCHITECTURES
from berry_edge.reference import paper_table, sweep_points
from berry_edge.rl.config import LearnConfig

REFERENCE_CHIP = "chip1"
"""The paper's voltage-based tables use chip 1's V-BER curve."""
SWEEP_VDD = tuple(round(v, 4) for v, _ in sweep_points())
"""The paper's 13 sweep voltages in multiples of V_min (0.600 V .. 0.450 V over 0.70 V)."""
OPERATING_VDD = SWEEP_VDD[6]
"""0.77 Vmin (0.54 V): the paper's operating point of the UAVs and on-device tables."""
ON_DEVICE_VDD = {"0.77": OPERATING_VDD, "0.70": 0.70}
WITHIN_POINTS = 1.0
"""The paper's robust-voltage criterion: at most 1 point below the success rate at 1 V."""


def nominal() -> float:
    return Chip.load(REFERENCE_CHIP).nominal_rel


@dataclass(frozen=True)
class Plan:
    """What a table runs: cases by key, learning runs by key, and the policies it lacks."""

    cases: dict[str, Case] = field(default_factory=dict)
    learns: dict[str, LearnConfig] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)
    """Policy name -> the command that trains it."""


@dataclass
class Results:
    """A table's plan with what its runs produced."""

    budget: Budget
    plan: Plan
    missions: dict[str, Missions]
    learned: dict[str, dict[str, Any]]
    resampler: Resampler

    def estimate(self, fn: Callable[[np.ndarray], np.ndarray]) -> tuple[float, float, float]:
        return self.resampler.estimate(fn)

    def success_estimate(self, key: str) -> tuple[float, float, float]:
        """A case's success rate in %: the bootstrap interval over maps, widened to the
        Wilson interval over its missions where that is wider (a bootstrap of a sample that
        is all successes, or all failures, has no spread to resample)."""
        m = self.missions[key]
        return at_least_wilson(self.estimate(lambda idx: 100 * m.success_rate(idx)),
                               int(m.success.sum()), m.success.size)

    def missing_note(self, *names: str) -> str:
        """Which of `names` a `not run` row waits for (the report lists their commands)."""
        gone = [f"`{n}`" for n in names if n in self.plan.missing]
        return f"needs {' and '.join(gone)}, not shipped (training commands above)"


@dataclass(frozen=True)
class Table:
    """One of the paper's tables as an experiment."""

    name: str
    reproduces: str
    plan: Callable[[Budget, Policies], Plan]
    compare: Callable[[Results], list[Comparison]]
    notes: Callable[[Results], str] = lambda res: ""
    """Markdown after the comparison (e.g. the on-device table's die 0)."""


def _planner(needed: list[str], budget: Budget, policies: Policies) -> tuple[Case, Plan]:
    base = Case(policy="", episodes=budget.episodes,
                unsigned_activations=budget.unsigned_activations)
    return base, Plan(missing={n: TRAIN_COMMANDS[n] for n in policies.missing(needed)})


SUCCESS_METHOD = "bootstrap over maps (at least Wilson over missions)"


# -- robustness ---------------------------------------------------------------------------

SCHEMES = {"classical_dqn": "c3f2-classical", "berry": "c3f2-berry"}
"""The robustness table's rows: the paper's scheme -> our policy."""


def _ber_of(column: str) -> float:
    """'error_free' -> 0, 'p_0.05pct' -> 5e-4."""
    if column == "error_free":
        return 0.0
    return float(re.fullmatch(r"p_([\d.]+)pct", column).group(1)) / 100


def robustness_bers() -> list[float]:
    return [_ber_of(c) for c in paper_table("success_rate_vs_ber")[0] if c != "scheme"]


def plan_robustness(budget: Budget, policies: Policies) -> Plan:
    base, plan = _planner(list(SCHEMES.values()), budget, policies)
    for scheme, name in SCHEMES.items():
        if name not in plan.missing:
            for p in robustness_bers():
                plan.cases[f"{scheme} p={p:g}"] = replace(base, policy=policies.find(name),
                                                          ber=p)
    return plan


def compare_robustness(res: Results) -> list[Comparison]:
    rows = []
    for ref in paper_table("success_rate_vs_ber"):
        scheme = ref["scheme"]
        for column, paper in ref.items():
            if column == "scheme":
                continue
            p = _ber_of(column)
            quantity = f"success rate % at p = {100 * p:g} %"
            key = f"{scheme} p={p:g}"
            if key not in res.missions:
                rows.append(not_run(scheme, quantity, paper,
                                    res.missing_note(SCHEMES[scheme])))
                continue
            rows.append(sampled(scheme, quantity, paper, res.success_estimate(key),
                                method=SUCCESS_METHOD))
    return rows


# -- profiled chips -----------------------------------------------------------------------

def plan_chips(budget: Budget, policies: Policies) -> Plan:
    base, plan = _planner(["c3f2-berry"], budget, policies)
    if not plan.missing:
        for case in chip_cases([policies.find("c3f2-berry")], base):
            plan.cases[f"{case.chip}@{case.vdd_rel:g}"] = case
    return plan


def compare_chips(res: Results) -> list[Comparison]:
    ref_chip = Chip.load(REFERENCE_CHIP)
    volts = [round(ref_chip.curve.vdd_at(p), 4) for p in PROFILED_BERS[REFERENCE_CHIP]]
    rows = []
    seen: dict[str, int] = {}
    for ref in paper_table("profiled_chips"):  # each chip's rows: the two voltages in order
        chip = Chip.load(ref["chip"])
        vdd = volts[seen.setdefault(ref["chip"], 0)]
        seen[ref["chip"]] += 1
        section = f"{ref['chip']} at {vdd:g} Vmin"
        ber_note = ("by construction: the voltage where chip 1's curve gives this BER"
                    if ref["chip"] == REFERENCE_CHIP else
                    "the chip's curve at the voltage where chip 1 shows the paper's BER")
        rows.append(modelled(section, "BER %", ref["ber_percent"], 100 * chip.ber(vdd), 0.10,
                             relative=True, note=ber_note))
        key = f"{ref['chip']}@{vdd:g}"
        if key not in res.missions:
            note = res.missing_note("c3f2-berry")
            rows += [not_run(section, "BERRY success rate %", ref["success_rate_percent"], note),
                     not_run(section, "BERRY flight energy J", ref["flight_energy_J"], note)]
            continue
        rows.append(sampled(section, "BERRY success rate %", ref["success_rate_percent"],
                            res.success_estimate(key), method=SUCCESS_METHOD))
        rows.append(sampled(section, "BERRY flight energy J", ref["flight_energy_J"],
                            res.estimate(res.missions[key].flight_energy)))
    return rows


# -- voltage sweep ------------------------------------------------------------------------

def grid_cases(base: Case, classical: str, berry: str, chip: str = REFERENCE_CHIP,
               world: str = "medium", uav: str = "crazyflie", prefix: str = ""
               ) -> dict[str, Case]:
    """The classical policy at nominal, BERRY at nominal and at the paper's 13 voltages."""
    case = replace(base, chip=chip, ber=None, world=world, uav=uav)
    top = Chip.load(chip).nominal_rel
    return {f"{prefix}classical@nominal": replace(case, policy=classical, vdd_rel=top),
            f"{prefix}berry@nominal": replace(case, policy=berry, vdd_rel=top),
            **{f"{prefix}berry@{v:g}": replace(case, policy=berry, vdd_rel=v)
               for v in SWEEP_VDD}}


def plan_voltage(budget: Budget, policies: Policies) -> Plan:
    base, plan = _planner(["c3f2-classical", "c3f2-berry"], budget, policies)
    if not plan.missing:
        classical, berry = policies.find("c3f2-classical"), policies.find("c3f2-berry")
        plan.cases.update(grid_cases(base, classical, berry))
        chip2 = grid_cases(base, classical, berry, chip="chip2", prefix="chip2 ")
        del chip2["chip2 classical@nominal"]
        plan.cases.update(chip2)
    return plan


VOLTAGE_COLUMNS = (("flight distance m", "flight_distance_m", "flight_distance"),
                   ("flight time s", "flight_time_s", "flight_time"),
                   ("flight energy J", "flight_energy_J", "flight_energy"),
                   ("missions per battery", "missions", "missions"))


def compare_voltage(res: Results) -> list[Comparison]:
    chip = Chip.load(REFERENCE_CHIP)
    refs = paper_table("voltage_sweep")
    rows = []
    base_key = "classical@nominal"
    for ref, vdd in zip(refs, (None, *SWEEP_VDD), strict=True):
        key = base_key if vdd is None else f"berry@{vdd:g}"
        v = chip.nominal_rel if vdd is None else vdd
        section = ("1 V (classical DQN)" if vdd is None else f"{v:.4g} Vmin (BERRY)")
        rows.append(modelled(section, "BER %", ref["ber_percent"], 100 * chip.ber(v), 0.10,
                             relative=True, note="chip 1's fitted V-BER curve"))
        rows.append(modelled(section, "processing energy savings x",
                             ref["processing_energy_savings_x"], chip.energy_savings(v), 0.01,
                             note="CV^2; the paper truncates to two decimals"))
        if key not in res.missions:
            note = res.missing_note("c3f2-classical", "c3f2-berry")
            rows += [not_run(section, q, ref[c], note) for q, c, _ in (
                ("success rate %", "success_rate_percent", None), *VOLTAGE_COLUMNS)]
            rows += [not_run(section, q, ref[c], note) for q, c in (
                ("flight energy change %", "flight_energy_change_percent"),
                ("missions change %", "missions_change_percent"))]
            continue
        m, b = res.missions[key], res.missions[base_key]
        rows.append(sampled(section, "success rate %", ref["success_rate_percent"],
                            res.success_estimate(key), method=SUCCESS_METHOD))
        for quantity, column, metric in VOLTAGE_COLUMNS:
            rows.append(sampled(section, quantity, ref[column],
                                res.estimate(getattr(m, metric))))
        for quantity, column, metric in (
                ("flight energy change %", "flight_energy_change_percent", "flight_energy"),
                ("missions change %", "missions_change_percent", "missions")):
            if vdd is None:
                rows.append(modelled(section, quantity, ref[column], 0.0, 0.0,
                                     method="by definition", note="the reference row"))
                continue
            ours, theirs = getattr(m, metric), getattr(b, metric)
            rows.append(sampled(section, quantity, ref[column], res.estimate(
                lambda idx, o=ours, t=theirs: 100 * (o(idx) / t(idx) - 1)),
                note="against the classical policy at 1 V, paired maps"))
    return rows


# -- environments -------------------------------------------------------------------------

WORLDS = ("sparse", "medium", "dense")


def world_policies(world: str) -> tuple[str, str]:
    """(classical, BERRY) policy names of a world: the shipped pair on medium."""
    if world == "medium":
        return "c3f2-classical", "c3f2-berry"
    return f"c3f2-classical-{world}", f"c3f2-berry-{world}"


def plan_environments(budget: Budget, policies: Policies) -> Plan:
    needed = [n for w in WORLDS for n in world_policies(w)]
    base, plan = _planner(needed, budget, policies)
    for world in WORLDS:
        classical, berry = world_policies(world)
        if classical not in plan.missing and berry not in plan.missing:
            plan.cases.update(grid_cases(base, policies.find(classical), policies.find(berry),
                                         world=world, prefix=f"{world} "))
    return plan


class RobustVoltage:
    """The paper's criterion on one world, per resampled map set: the lowest grid voltage,
    scanning down from the highest, whose BERRY success rate is within 1 point of BERRY's
    rate at 1 V (stopping at the first voltage that is not)."""

    def __init__(self, res: Results, prefix: str) -> None:
        self.res, self.prefix = res, prefix
        self.grid = np.array(SWEEP_VDD)
        self.berry = [res.missions[f"{prefix}berry@{v:g}"] for v in SWEEP_VDD]
        self.top = res.missions[f"{prefix}berry@nominal"]
        self.classical = res.missions[f"{prefix}classical@nominal"]

    def pick(self, idx: np.ndarray) -> np.ndarray:
        """Index into the grid per set (-1: not even the highest voltage qualifies)."""
        top = self.top.success_rate(idx)
        rates = np.stack([m.success_rate(idx) for m in self.berry])
        fails = rates < top - WITHIN_POINTS / 100 - 1e-12
        first = np.where(fails.any(axis=0), fails.argmax(axis=0), len(self.berry))
        return first - 1

    def at_pick(self, values: Callable[[Missions, np.ndarray], np.ndarray],
                idx: np.ndarray) -> np.ndarray:
        pick = self.pick(idx)
        stacked = np.stack([values(m, idx) for m in self.berry])
        chosen = stacked[np.maximum(pick, 0), np.arange(len(pick))]
        return np.where(pick >= 0, chosen, np.nan)

    def vdd(self, idx: np.ndarray) -> np.ndarray:
        pick = self.pick(idx)
        return np.where(pick >= 0, self.grid[np.maximum(pick, 0)], np.nan)

    def resolution_note(self) -> str:
        """Whether the missions resolve 1 point: the half-width of the 95 % interval of
        BERRY's success difference between the chosen voltage and 1 V (the bootstrap's, or
        the binomial one of two independent rates where that is wider)."""
        _, low, high = self.res.estimate(lambda idx: 100 * (
            self.at_pick(lambda m, i: m.success_rate(i), idx) - self.top.success_rate(idx)))
        rate, n = float(self.top.success.mean()), self.top.success.size
        binomial = 100 * Z95 * np.sqrt(2 * max(rate * (1 - rate), 1 / n) / n)
        half = max((high - low) / 2 if np.isfinite(low) else np.inf, binomial)
        if half <= WITHIN_POINTS:
            return f"the success difference is resolved to +-{half:.2g} points"
        return (f"the missions cannot resolve the 1-point criterion: the 95 % interval of a "
                f"success difference to 1 V is +-{half:.2g} points with {n} missions per case")


def compare_environments(res: Results) -> list[Comparison]:
    chip = Chip.load(REFERENCE_CHIP)
    savings = np.array([chip.energy_savings(v) for v in SWEEP_VDD])
    rows = []
    for ref in paper_table("environments"):
        world = ref["environment"].split("_")[0]
        section = ref["environment"]
        quantities = (("lowest robust vdd (x Vmin)", "lowest_robust_vdd_rel"),
                      ("processing energy savings x", "processing_energy_savings_x"),
                      ("flight energy reduction %", "flight_energy_reduction_percent"),
                      ("missions increase %", "missions_increase_percent"))
        if f"{world} berry@nominal" not in res.missions:
            note = res.missing_note(*world_policies(world))
            rows += [not_run(section, q, ref[c], note) for q, c in quantities]
            continue
        crit = RobustVoltage(res, f"{world} ")
        fns = (crit.vdd,
               lambda idx, c=crit: np.where(c.pick(idx) >= 0,
                                            savings[np.maximum(c.pick(idx), 0)], np.nan),
               lambda idx, c=crit: 100 * (1 - c.at_pick(Missions.flight_energy, idx)
                                          / c.classical.flight_energy(idx)),
               lambda idx, c=crit: 100 * (c.at_pick(Missions.missions, idx)
                                          / c.classical.missions(idx) - 1))
        notes = (crit.resolution_note(), "at our lowest robust voltage",
                 "BERRY at our lowest robust voltage against classical at 1 V, paired maps",
                 "BERRY at our lowest robust voltage against classical at 1 V, paired maps")
        for (quantity, column), fn, note in zip(quantities, fns, notes, strict=True):
            rows.append(sampled(section, quantity, ref[column], res.estimate(fn), note=note))
    return rows


# -- UAVs and models ----------------------------------------------------------------------

UAV_MODELS = {("crazyflie", "C3F2"): ("c3f2-classical", "c3f2-berry"),
              ("dji_tello", "C3F2"): ("c3f2-classical", "c3f2-berry"),
              ("dji_tello", "C5F4"): ("c5f4-classical", "c5f4-berry")}
UAV_FILES = {"crazyflie": "crazyflie", "dji_tello": "tello"}


def plan_uavs_models(budget: Budget, policies: Policies) -> Plan:
    base, plan = _planner(sorted({n for pair in UAV_MODELS.values() for n in pair}), budget,
                          policies)
    for (uav, model), (classical, berry) in UAV_MODELS.items():
        if classical in plan.missing or berry in plan.missing:
            continue
        case = replace(base, chip=REFERENCE_CHIP, ber=None, uav=UAV_FILES[uav])
        plan.cases[f"{uav} {model} classical@nominal"] = replace(
            case, policy=policies.find(classical), vdd_rel=nominal())
        plan.cases[f"{uav} {model} berry@{OPERATING_VDD:g}"] = replace(
            case, policy=policies.find(berry), vdd_rel=OPERATING_VDD)
    return plan


def compare_uavs_models(res: Results) -> list[Comparison]:
    rows = []
    for ref in paper_table("uavs_models"):
        uav, model = ref["uav"], ref["policy"]
        section = f"{uav} {model}"
        compute = on_board(Network(ARCHITECTURES[model.lower()](), seed=0))
        share = Airframe.load(UAV_FILES[uav]).chain(nominal(), compute=compute).compute_share
        note = (f"the flight chain at 1 V with the {model}: compute power from its systolic "
                "energy per inference")
        rows.append(modelled(section, "rotor power %", ref["rotor_power_percent"],
                             100 * (1 - share), 0.0, note=note))
        rows.append(modelled(section, "compute power %", ref["compute_power_percent"],
                             100 * share, 0.0, note=note))
        key = f"{uav} {model} berry@{OPERATING_VDD:g}"
        quantities = (("BERRY flight energy reduction %", "flight_energy_reduction_percent"),
                      ("BERRY missions increase %", "missions_increase_percent"))
        if key not in res.missions:
            note = res.missing_note(*UAV_MODELS[(uav, model)])
            rows += [not_run(section, q, ref[c], note) for q, c in quantities]
            continue
        b, c = res.missions[key], res.missions[f"{uav} {model} classical@nominal"]
        paired = f"BERRY at {OPERATING_VDD:g} Vmin against classical at 1 V, paired maps"
        rows.append(sampled(section, quantities[0][0], ref[quantities[0][1]], res.estimate(
            lambda idx, b=b, c=c: 100 * (1 - b.flight_energy(idx) / c.flight_energy(idx))),
            note=paired))
        rows.append(sampled(section, quantities[1][0], ref[quantities[1][1]], res.estimate(
            lambda idx, b=b, c=c: 100 * (b.missions(idx) / c.missions(idx) - 1)),
            note=paired))
    return rows


# -- on-device ----------------------------------------------------------------------------

ON_DEVICE_COLUMNS = (("learning energy J", "learning_energy_J", "learning_compute_J"),
                     ("processing energy savings x", "processing_energy_savings_x",
                      "processing_energy_savings_x"),
                     ("success rate %", "success_rate_percent", "success_rate_percent"),
                     ("flight energy J", "flight_energy_J", "flight_energy_J"),
                     ("missions per battery", "missions", "missions"))
"""(quantity, the paper's column, the column of `learn`'s report rows)."""


def learn_key(paper_steps: int, vdd: str, die: int) -> str:
    return f"{paper_steps} steps @{vdd} die {die}"


def plan_on_device(budget: Budget, policies: Policies) -> Plan:
    _, plan = _planner(["c3f2-classical", "c3f2-berry"], budget, policies)
    if plan.missing:
        return plan
    for paper_steps, steps in zip(PAPER_LEARN_STEPS, budget.learn_steps, strict=True):
        for label, vdd in ON_DEVICE_VDD.items():
            for die in range(budget.dies):
                plan.learns[learn_key(paper_steps, label, die)] = LearnConfig(
                    chip="chip2", vdd_rel=vdd, die=die, steps=steps, uav="tello",
                    world="medium", eval_episodes=budget.learn_episodes,
                    learning_starts=budget.learning_starts,
                    init_from=policies.find("c3f2-berry"),
                    baseline=policies.find("c3f2-classical"),
                    unsigned_activations=budget.unsigned_activations)
    return plan


def on_device_values(res: Results, ref: dict[str, str], column: str) -> np.ndarray:
    """The per-die values of one paper cell: on-device rows from the run with its steps and
    vdd; the offline and baseline rows (the same die and missions in every run of a die)
    from the longest run at its vdd (the baseline: at 0.77 Vmin)."""
    mode = ref["mode"]
    steps = int(ref["learning_steps"]) if mode == "on_device_berry" else PAPER_LEARN_STEPS[-1]
    vdd = ref["vdd_rel"] if mode != "baseline" else "0.77"
    values = []
    for die in range(res.budget.dies):
        report = res.learned[learn_key(steps, vdd, die)]["report"]
        row = next(r for r in report["rows"] if r["mode"] == mode)
        values.append(np.nan if row[column] is None else float(row[column]))
    return np.array(values)


def _on_device_cells(res: Results):
    for ref in paper_table("on_device"):
        section = f"{ref['mode']} {ref['learning_steps']} steps @{ref['vdd_rel']}"
        for quantity, column, ours in ON_DEVICE_COLUMNS:
            if ref[column]:
                yield ref, section, quantity, column, ours


def compare_on_device(res: Results) -> list[Comparison]:
    rows = []
    resampler = Resampler(res.budget.dies)
    for ref, section, quantity, column, ours in _on_device_cells(res):
        if not res.learned:
            rows.append(not_run(section, quantity, ref[column],
                                res.missing_note("c3f2-classical", "c3f2-berry")))
            continue
        values = on_device_values(res, ref, ours)
        defined = values[np.isfinite(values)]
        spread = (f"over {len(defined)} dies: sd {np.std(defined, ddof=1):.3g}, "
                  f"{defined.min():.4g} to {defined.max():.4g}" if len(defined) > 1
                  else f"{len(defined)} die{'s' * (len(defined) != 1)}")
        note = spread
        if column == "processing_energy_savings_x":
            rows.append(modelled(section, quantity, ref[column], float(values.mean()), 0.01,
                                 note="CV^2; the paper truncates to two decimals"))
            continue
        if column == "learning_energy_J":  # steps x energy per step at vdd: no sampling
            steps = res.learned[learn_key(int(ref["learning_steps"]), ref["vdd_rel"], 0)][
                "report"]["rows"][0]["learning_steps"]
            rows.append(modelled(section, quantity, ref[column], float(values.mean()), 0.02,
                                 relative=True, note=f"{steps} steps learned; the processor's "
                                 "energy for the learning steps at vdd (not the flight)"))
            continue
        method = "bootstrap over dies"
        if column != "flight_energy_J":
            estimate = resampler.estimate(lambda idx, v=values: v[idx].mean(axis=1))
        else:
            # the mean over the successful missions of all dies (as over maps): each die
            # weighted by its successes, so a die without one (no flight energy) counts 0
            weight = on_device_values(res, ref, "success_rate_percent")
            v = np.where(np.isfinite(values), values, 0.0)
            estimate = resampler.estimate(
                lambda idx, w=weight, v=v: (w[idx] * v[idx]).sum(axis=1) / w[idx].sum(axis=1))
            note += "; the mean over the successful missions of all dies"
            if len(defined) < len(values):
                note += f" ({len(values) - len(defined)} without one)"
        if column == "success_rate_percent":
            missions = res.budget.learn_episodes  # per die: pooled for the Wilson floor
            estimate = at_least_wilson(estimate, round(float(values.sum()) * missions / 100),
                                       missions * len(values))
            method += " (at least Wilson over missions)"
        rows.append(sampled(section, quantity, ref[column], estimate, method=method,
                            note=note))
    return rows


def notes_on_device(res: Results) -> str:
    """Die 0 on its own: the same cells, no interval (one die, one set of missions)."""
    if not res.learned:
        return ""
    lines = ["## Die 0 on its own", "",
             "The main job's die (`berry-edge learn` defaults to die 0): one die, "
             f"{res.budget.learn_episodes} missions per row, no interval over dies.", "",
             "| row | quantity | paper | die 0 | difference |", "|---|---|---|---|---|"]
    for ref, section, quantity, column, ours in _on_device_cells(res):
        value = on_device_values(res, ref, ours)[0]
        lines.append(f"| {section} | {quantity} | {ref[column]} | {value:.4g} | "
                     f"{value - float(ref[column]):+.3g} |")
    return "\n".join(lines) + "\n"


# -- the flight chain ---------------------------------------------------------------------

def compare_flight_chain(res: Results) -> list[Comparison]:
    chips = Chip.load(REFERENCE_CHIP)
    frames = {uav: Airframe.load(uav) for uav in ("crazyflie", "tello")}
    top = {uav: a.chain(nominal()) for uav, a in frames.items()}
    c3f2, c5f4 = (Network(ARCHITECTURES[n](), seed=0).n_params() for n in ("c3f2", "c5f4"))
    rows = []
    for ref in paper_table("platforms"):
        key, paper = ref["key"], ref["value"]
        uav = key.split("_")[0]
        if uav in frames:
            rows.append(_platform_row(key, paper, ref["source"], frames[uav], top[uav]))
        elif key == "action_space_size":
            rows.append(modelled("policy", key, paper, N_ACTIONS, 0.0))
        elif key == "c3f2_params_MB":
            rows.append(modelled("policy", key, paper, c3f2 / 1e6, 0.0,
                                 note="int8 bytes of the C3F2 network"))
        elif key == "c5f4_params_ratio_vs_c3f2":
            rows.append(modelled("policy", key, paper, c5f4 / c3f2, 0.0,
                                 note="the paper gives no C5F4 layer list; the layers are the "
                                      "project's choice (berry_edge/nn/policies.py)"))
        elif key == "fault_maps_per_case":
            rows.append(modelled("budget", key, paper, res.budget.maps, 0.0,
                                 method="this run's budget",
                                 note="" if res.budget.maps == PAPER_MAPS else
                                 "a smaller budget than the paper's"))
        elif key == "operating_energy_reduction_1.28_to_0.79vmin_x":
            ratio = chips.energy_savings(0.55 / 0.70) / chips.energy_savings(0.90 / 0.70)
            rows.append(modelled("processor", key, paper, ratio, 0.01,
                                 note="CV^2 between 0.9 V and 0.55 V; the paper truncates"))
        else:
            match = re.fullmatch(r"(\w+?)_at_([\d.]+)vmin", key)
            quantity, vdd = match.group(1), float(match.group(2))
            chain = frames["crazyflie"].chain(vdd)
            ours = {"heatsink_g": chain.heatsink_g, "acceleration_mps2": chain.a_max_mps2,
                    "safe_velocity_mps": chain.v_safe_mps}[quantity]
            rows.append(modelled("crazyflie", key, paper, ours, 0.0,
                                 note="calibrated to this number (sim/uavs/crazyflie.yaml)"))
    return rows


def _platform_row(key: str, paper: str, source: str, frame: Airframe, top) -> Comparison:
    uav = key.split("_")[0]
    if key.endswith("takeoff_mass_g"):
        return modelled(uav, key, paper, top.mass_g, 0.0, method="by construction",
                        note="frame + the C3F2's heatsink at 1 V; the frame is the stated "
                             "take-off mass less that heatsink")
    if key.endswith("max_payload_g"):
        return modelled(uav, key, paper, frame.max_thrust_N / GRAVITY * 1e3 - top.mass_g, 0.0,
                        note="thrust / g minus the 1 V mass; the thrust is fitted to the "
                             "acceleration pair, not to the payload")
    if key.endswith("battery_mAh"):
        volts = float(re.search(r"([\d.]+) V", source).group(1))
        return modelled(uav, key, paper, frame.battery_J / (3.6 * volts), 0.0,
                        method="by construction", note=f"battery J / ({volts} V x 3.6)")
    return modelled(uav, key, paper, frame.battery_J / top.total_power_W / 60, 0.0,
                    note="battery over the rotor + compute power at 1 V (hover)")


TABLES: dict[str, Table] = {t.name: t for t in (
    Table("robustness", "success rate under random bit errors p = 0 .. 1 % "
          "(classical DQN vs BERRY, weights and activations)",
          plan_robustness, compare_robustness),
    Table("chips", "BERRY on the two profiled chips at the voltages where chip 1 shows "
          "0.16 % and 0.74 % (success rate, flight energy)", plan_chips, compare_chips),
    Table("voltage", "the voltage sweep 0.86 .. 0.64 Vmin: BER, processing energy savings, "
          "success, flight distance / time / energy, missions (chip 1; chip 2 in the figure)",
          plan_voltage, compare_voltage),
    Table("environments", "sparse / medium / dense worlds: lowest robust voltage and there "
          "the energy savings, flight energy reduction and missions increase",
          plan_environments, compare_environments),
    Table("uavs-models", "Crazyflie C3F2, Tello C3F2, Tello C5F4 at 0.77 Vmin: power shares, "
          "flight energy reduction, missions increase", plan_uavs_models, compare_uavs_models),
    Table("on-device", "on-device learning on chip 2 (Tello): 4,000 and 6,000 steps at 0.77 "
          "and 0.70 Vmin over dies, against offline BERRY and the 1 V baseline",
          plan_on_device, compare_on_device, notes_on_device),
    Table("flight-chain", "the cyber-physical chain's stated numbers: heatsink, acceleration, "
          "safe velocity, airframe facts, the policy sizes",
          lambda budget, policies: Plan(), compare_flight_chain),
)}
